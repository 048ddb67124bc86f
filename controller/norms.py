"""System norms of continuous-time state-space models, independent of any LMI solver.

`hinf_norm` uses the Bruinsma–Steinbuch two-step algorithm (lower bound from frequency
evaluations, upper bound certified by a Hamiltonian without imaginary-axis eigenvalues);
`h2_norm` uses the controllability Gramian.

References
----------
N. A. Bruinsma and M. Steinbuch, "A fast algorithm to compute the H-infinity norm of a transfer
function matrix", Systems & Control Letters 14 (1990) 287-293.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from controller._validation import Matrix, as_matrix, check_shape, check_square

__all__ = ["h2_norm", "hinf_norm", "is_hurwitz", "max_real_pole", "sigma_max"]


def _ss(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None):
    A_ = as_matrix(A, "A")
    n = check_square(A_, "A")
    B_ = as_matrix(B, "B")
    check_shape(B_, "B", n, None)
    C_ = as_matrix(C, "C")
    check_shape(C_, "C", None, n)
    if D is None:
        D_ = np.zeros((C_.shape[0], B_.shape[1]))
    else:
        D_ = as_matrix(D, "D")
        check_shape(D_, "D", C_.shape[0], B_.shape[1])
    return A_, B_, C_, D_


def max_real_pole(A: ArrayLike) -> float:
    """Largest real part of the eigenvalues of `A` (rad/s)."""
    A_ = as_matrix(A, "A")
    check_square(A_, "A")
    return float(np.max(np.linalg.eigvals(A_).real))


def is_hurwitz(A: ArrayLike, margin: float = 0.0) -> bool:
    """True when every eigenvalue of `A` has real part < -`margin` (rad/s)."""
    return max_real_pole(A) < -margin


def sigma_max(A: Matrix, B: Matrix, C: Matrix, D: Matrix, omega: float) -> float:
    """Largest singular value of G(j omega) = C (j omega I - A)^-1 B + D.

    Parameters
    ----------
    A, B, C, D : ndarray
        State-space matrices (already validated).
    omega : float
        Frequency (rad/s).
    """
    return float(_sigma_max_at(A, B, C, D, np.array([omega], dtype=float))[0])


def _sigma_max_at(A: Matrix, B: Matrix, C: Matrix, D: Matrix, omegas: np.ndarray) -> np.ndarray:
    """`sigma_max` at every frequency of `omegas` (rad/s), in one batched solve and SVD."""
    n = A.shape[0]
    M = 1j * omegas[:, None, None] * np.eye(n) - A
    G = C @ np.linalg.solve(M, np.broadcast_to(B.astype(complex), (omegas.size, *B.shape))) + D
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def _initial_frequencies(A: Matrix) -> list[float]:
    """Test frequencies for the first lower bound: 0 and the pole chosen by Bruinsma–Steinbuch."""
    poles = np.linalg.eigvals(A)
    freqs = [0.0]
    complex_poles = poles[np.abs(poles.imag) > 1e-12 * np.maximum(1.0, np.abs(poles))]
    if complex_poles.size:
        ratio = np.abs(complex_poles.imag / complex_poles.real) / np.abs(complex_poles)
        freqs.append(float(np.abs(complex_poles[np.argmax(ratio)])))
        # Lightly damped resonances: also try every resonant frequency (cheap, n evaluations).
        freqs.extend(float(w) for w in np.abs(complex_poles.imag))
    elif poles.size:
        freqs.append(float(np.min(np.abs(poles))))
    return freqs


def _imaginary_axis_frequencies(
    A: Matrix, B: Matrix, C: Matrix, D: Matrix, gamma: float
) -> np.ndarray:
    """Frequencies omega >= 0 where gamma is a singular value of G(j omega) (Hamiltonian test)."""
    p = B.shape[1]
    R = gamma**2 * np.eye(p) - D.T @ D
    Rinv_Bt = np.linalg.solve(R, B.T)
    Rinv_DtC = np.linalg.solve(R, D.T @ C)
    Af = A + B @ Rinv_DtC
    H = np.block(
        [
            [Af, B @ Rinv_Bt],
            [-C.T @ (np.eye(C.shape[0]) + D @ np.linalg.solve(R, D.T)) @ C, -Af.T],
        ]
    )
    eig = sla.eigvals(H)
    scale = max(1.0, float(np.linalg.norm(H, 1)))
    on_axis = np.abs(eig.real) <= 1e-7 * scale
    return np.sort(np.abs(eig[on_axis].imag))


def hinf_norm(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    D: ArrayLike | None = None,
    *,
    rtol: float = 1e-8,
    max_iter: int = 100,
) -> float:
    """H-infinity norm of the stable continuous-time system (A, B, C, D).

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix (1/s).
    B : array_like, shape (n, p)
        Input matrix.
    C : array_like, shape (q, n)
        Output matrix.
    D : array_like, shape (q, p), optional
        Feedthrough matrix; zero when omitted.
    rtol : float, optional
        Relative accuracy of the returned value (default 1e-8).
    max_iter : int, optional
        Iteration cap of the two-step algorithm.

    Returns
    -------
    float
        sup over omega of sigma_max(G(j omega)), in the units of output per input; ``math.inf``
        when `A` has an eigenvalue with real part >= 0 (the H-infinity norm is then unbounded).

    Raises
    ------
    ValueError
        If the matrices are not finite or their shapes do not agree.

    Examples
    --------
    >>> round(hinf_norm([[-1.0]], [[1.0]], [[1.0]]), 6)
    1.0
    """
    A_, B_, C_, D_ = _ss(A, B, C, D)
    if max_real_pole(A_) >= 0.0:
        return math.inf
    if B_.shape[1] == 0 or C_.shape[0] == 0:
        return 0.0
    d_norm = float(np.linalg.norm(D_, 2)) if D_.size else 0.0
    omegas = np.asarray(_initial_frequencies(A_), dtype=float)
    lower = max(d_norm, float(np.max(_sigma_max_at(A_, B_, C_, D_, omegas))))
    if lower == 0.0:
        return 0.0
    for _ in range(max_iter):
        gamma = (1.0 + 2.0 * rtol) * lower
        freqs = _imaginary_axis_frequencies(A_, B_, C_, D_, gamma)
        if freqs.size == 0:
            return float((lower + gamma) / 2.0)
        points = np.concatenate([freqs, (freqs[:-1] + freqs[1:]) / 2.0])
        new_lower = float(np.max(_sigma_max_at(A_, B_, C_, D_, points)))
        if new_lower <= lower:
            # Eigenvalues flagged on the axis by rounding only: no frequency beats the bound.
            return float((lower + gamma) / 2.0)
        lower = new_lower
    return float(lower)


def h2_norm(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike | None = None) -> float:
    """H2 norm of the continuous-time system (A, B, C, D) from its controllability Gramian.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix (1/s).
    B : array_like, shape (n, p)
        Input matrix.
    C : array_like, shape (q, n)
        Output matrix.
    D : array_like, shape (q, p), optional
        Feedthrough matrix; zero when omitted.

    Returns
    -------
    float
        sqrt(trace(C P C^T)) with A P + P A^T + B B^T = 0; ``math.inf`` when `A` is not Hurwitz
        or `D` is non-zero (the H2 norm is then unbounded).

    Raises
    ------
    ValueError
        If the matrices are not finite or their shapes do not agree.

    Examples
    --------
    >>> round(h2_norm([[-1.0]], [[1.0]], [[1.0]]), 6)  # sqrt(1/2)
    0.707107
    """
    A_, B_, C_, D_ = _ss(A, B, C, D)
    if max_real_pole(A_) >= 0.0:
        return math.inf
    if D_.size and np.any(D_ != 0.0):
        return math.inf
    P = sla.solve_continuous_lyapunov(A_, -B_ @ B_.T)
    return float(math.sqrt(max(float(np.trace(C_ @ P @ C_.T)), 0.0)))
