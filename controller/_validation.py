"""Input validation shared by the synthesis, norm and reference modules (private)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

Matrix = NDArray[np.float64]


def as_matrix(value: ArrayLike, name: str) -> Matrix:
    """Return `value` as a finite 2-D float array, or raise ValueError naming `name`.

    A scalar is accepted as a 1x1 matrix; 1-D arrays are rejected because their orientation
    (row or column) would be a guess.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real matrix; got {type(value).__name__}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(
            f"{name} must be a 2-D matrix (a scalar is read as 1x1); got an array of shape "
            f"{arr.shape}"
        )
    if arr.size and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite entries (NaN or inf)")
    return arr


def as_vertices(value: ArrayLike | Sequence[ArrayLike], name: str) -> list[Matrix]:
    """Return `value` as a list of per-vertex matrices.

    A 2-D matrix (or scalar) is one matrix shared by every vertex and comes back as a one-item
    list; a sequence of 2-D matrices (or a 3-D array) is one matrix per vertex.
    """
    if isinstance(value, list | tuple) and value and all(np.ndim(v) == 2 for v in value):
        mats = [as_matrix(v, f"{name}[{i}]") for i, v in enumerate(value)]
    else:
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"{name} must be a real matrix or a sequence of matrices (one per vertex); "
                f"got {type(value).__name__}"
            ) from exc
        if arr.ndim == 3:
            mats = [as_matrix(arr[i], f"{name}[{i}]") for i in range(arr.shape[0])]
        else:
            mats = [as_matrix(arr, name)]
    if not mats:
        raise ValueError(f"{name} is an empty sequence of vertex matrices")
    shapes = {m.shape for m in mats}
    if len(shapes) != 1:
        raise ValueError(f"{name}: vertex matrices have different shapes {sorted(shapes)}")
    return mats


def check_shape(mat: Matrix, name: str, rows: int | None, cols: int | None) -> None:
    """Raise ValueError naming `name` unless `mat` has the given rows/cols (None: any)."""
    r, c = mat.shape
    want_r = "any" if rows is None else str(rows)
    want_c = "any" if cols is None else str(cols)
    if (rows is not None and r != rows) or (cols is not None and c != cols):
        raise ValueError(f"{name} has shape {mat.shape}; expected ({want_r}, {want_c})")


def check_square(mat: Matrix, name: str) -> int:
    """Raise ValueError unless `mat` is square and non-empty; return its size."""
    r, c = mat.shape
    if r != c or r == 0:
        raise ValueError(f"{name} must be a non-empty square matrix; got shape {mat.shape}")
    return r


def check_positive(value: float | None, name: str, *, allow_zero: bool = False) -> None:
    """Raise ValueError unless `value` is None or a finite positive (or >= 0) number."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a real number; got {type(value).__name__}")
    ok = np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}; got {value!r}")
