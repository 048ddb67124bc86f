"""Files written whole or not at all: a temporary file beside the target, flushed to disk, then
renamed over it, so a crash or a signal leaves the old file or the whole new one, never half.

The one implementation for every gains file, summary, stats file and table the commands write
(``controller.design``, ``hil``, ``ground_station`` import it from here). Standard library only:
the processes write their stats while their kernels are still loading, and ``plant/__init__.py``
imports nothing heavier than :mod:`plant._jit`.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_file", "write_json_atomic"]

_UMASK = os.umask(0o022)  # read once (setting it is the only way), then put back
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file beside ``path`` (``.NAME.*.tmp``) and rename it over ``path`` once
    written and fsynced; an exception inside the block leaves ``path`` as it was and removes the
    temporary file.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write; its folder must exist.
    mode : str
        A writing mode of :func:`open` (``"w"``, ``"wb"``); ``kwargs`` go to :func:`os.fdopen`
        (``newline=""`` for CSV, ``encoding``).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file 0600; the result gets the mode open() would give it
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def write_json_atomic(path: str | os.PathLike, doc: Any) -> None:
    """Write ``doc`` as JSON (indented) through :func:`atomic_file`, making the folder if
    missing. numpy arrays and scalars are written as lists and numbers, complex arrays as
    ``{"real": [...], "imag": [...]}``; anything else JSON cannot hold raises TypeError."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as fh:
        json.dump(doc, fh, indent=2, default=_jsonable)


def _jsonable(value: Any) -> Any:
    # numpy by duck typing: this module must not import it
    dtype = getattr(value, "dtype", None)
    if getattr(dtype, "kind", None) == "c":
        return {"real": value.real.tolist(), "imag": value.imag.tolist()}
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")
