"""Exact (Riccati) references for state-feedback H-infinity and H2 design, independent of cvxpy.

Plant (state feedback, u = K x, all states measured)::

    dx/dt = A x + B1 w + B2 u
    z     = C1 x + D12 u          (D11 = 0)

with D12 of full column rank.  The cross term D12^T C1 and a non-identity D12^T D12 are removed
by the standard change of variables  u = R^-1/2 (v - D12^T C1 x),  R = D12^T D12,  so any D12 of
full column rank is handled.

* H2: the optimum over stabilizing state feedback is the LQR cost,
  min ||T_zw||_2 = sqrt(trace(B1^T P B1)) with P from the control ARE.
* H-infinity: gamma is achievable (some static K gives ||T_zw||_inf < gamma) iff the ARE

      Ar^T X + X Ar + X (B1 B1^T / gamma^2 - B2 R^-1 B2^T) X + C1^T (I - D12 R^-1 D12^T) C1 = 0,
      Ar = A - B2 R^-1 D12^T C1,

  has a stabilizing solution X >= 0 (Doyle, Glover, Khargonekar, Francis 1989; Zhou, Doyle,
  Glover, *Robust and Optimal Control*, 1996, ch. 16).  The optimal level is found by bisection
  on gamma.  Assumptions: (A, B2) stabilizable and [[A - jwI, B2], [C1, D12]] of full column rank
  for every w.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from controller._validation import Matrix, as_matrix, check_positive, check_shape, check_square
from controller.exceptions import InfeasibleError
from controller.norms import hinf_norm, max_real_pole

__all__ = ["h2_optimal_cost", "hinf_optimal_level", "hinf_riccati_gain", "lqr_h2_gain"]


def _plant(A, B1, B2, C1, D12) -> tuple[Matrix, Matrix, Matrix, Matrix, Matrix]:
    A_ = as_matrix(A, "A")
    n = check_square(A_, "A")
    B1_ = as_matrix(B1, "B1")
    check_shape(B1_, "B1", n, None)
    B2_ = as_matrix(B2, "B2")
    check_shape(B2_, "B2", n, None)
    C1_ = as_matrix(C1, "C1")
    check_shape(C1_, "C1", None, n)
    D12_ = as_matrix(D12, "D12")
    check_shape(D12_, "D12", C1_.shape[0], B2_.shape[1])
    if np.linalg.matrix_rank(D12_) < B2_.shape[1]:
        raise ValueError(
            f"D12 must have full column rank ({B2_.shape[1]}) so that every input is penalised; "
            f"rank is {np.linalg.matrix_rank(D12_)}"
        )
    return A_, B1_, B2_, C1_, D12_


def _normalised(A, B2, C1, D12) -> tuple[Matrix, Matrix, Matrix, Matrix, Matrix]:
    """Return (Ar, B2n, Ct, R, F0): the plant after u = R^-1/2 v - R^-1 D12^T C1 x.

    In the new variables z^T z = x^T Ct^T Ct x + v^T v, dx/dt = Ar x + B2n v + B1 w, and a gain
    Kv for v maps back to K = R^-1/2 Kv + F0.
    """
    R = D12.T @ D12
    R_inv_half = np.linalg.inv(sla.sqrtm(R).real)
    F0 = -np.linalg.solve(R, D12.T @ C1)
    Ar = A + B2 @ F0
    proj = np.eye(C1.shape[0]) - D12 @ np.linalg.solve(R, D12.T)
    Ct_sq = C1.T @ proj @ C1
    Ct_sq = (Ct_sq + Ct_sq.T) / 2.0
    return Ar, B2 @ R_inv_half, Ct_sq, R_inv_half, F0


def lqr_h2_gain(
    A: ArrayLike, B1: ArrayLike, B2: ArrayLike, C1: ArrayLike, D12: ArrayLike
) -> tuple[Matrix, float]:
    """Optimal H2 state-feedback gain and cost from the control Riccati equation (LQR).

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix (1/s).
    B1 : array_like, shape (n, nw)
        Disturbance input matrix.
    B2 : array_like, shape (n, m)
        Control input matrix.
    C1 : array_like, shape (nz, n)
        Performance output matrix.
    D12 : array_like, shape (nz, m)
        Control-to-performance matrix, full column rank.

    Returns
    -------
    K : ndarray, shape (m, n)
        Optimal gain, u = K x.
    cost : float
        min ||T_zw||_2 = sqrt(trace(B1^T P B1)).

    Raises
    ------
    ValueError
        On bad shapes, non-finite entries, or rank-deficient D12.
    """
    A_, B1_, B2_, C1_, D12_ = _plant(A, B1, B2, C1, D12)
    Q = C1_.T @ C1_
    R = D12_.T @ D12_
    S = C1_.T @ D12_
    P = sla.solve_continuous_are(A_, B2_, Q, R, s=S)
    K = -np.linalg.solve(R, B2_.T @ P + S.T)
    cost = math.sqrt(max(float(np.trace(B1_.T @ P @ B1_)), 0.0))
    return K, cost


def h2_optimal_cost(
    A: ArrayLike, B1: ArrayLike, B2: ArrayLike, C1: ArrayLike, D12: ArrayLike
) -> float:
    """Optimal closed-loop H2 norm over stabilizing state feedback (LQR cost).

    Parameters and exceptions as in `lqr_h2_gain`.

    Returns
    -------
    float
        min over stabilizing K of ||T_zw||_2.
    """
    return lqr_h2_gain(A, B1, B2, C1, D12)[1]


def _riccati_solution(
    Ar: Matrix, B1: Matrix, B2n: Matrix, Ct_sq: Matrix, gamma: float
) -> Matrix | None:
    """Stabilizing solution X >= 0 of the H-infinity ARE at level gamma, or None if none."""
    n = Ar.shape[0]
    quad = B1 @ B1.T / gamma**2 - B2n @ B2n.T
    H = np.block([[Ar, quad], [-Ct_sq, -Ar.T]])
    scale = max(1.0, float(np.linalg.norm(H, 1)))
    eig = sla.eigvals(H)
    if np.any(np.abs(eig.real) <= 1e-9 * scale):
        return None
    T, Z, sdim = sla.schur(H, output="real", sort="lhp")
    if sdim != n:
        return None
    X1, X2 = Z[:n, :n], Z[n:, :n]
    if np.linalg.cond(X1) > 1e12:
        return None
    X = np.linalg.solve(X1.T, X2.T).T
    X = (X + X.T) / 2.0
    lam = np.linalg.eigvalsh(X)
    if lam[0] < -1e-8 * max(1.0, abs(lam[-1])):
        return None
    if max_real_pole(Ar + quad @ X) >= 0.0:
        return None
    return X


def hinf_riccati_gain(
    A: ArrayLike,
    B1: ArrayLike,
    B2: ArrayLike,
    C1: ArrayLike,
    D12: ArrayLike,
    gamma: float,
) -> Matrix:
    """Central H-infinity state-feedback gain at level `gamma` from the Riccati equation.

    Parameters
    ----------
    A, B1, B2, C1, D12 : array_like
        Plant as in `lqr_h2_gain` (D11 = 0).
    gamma : float
        Required level, > 0 (output units per disturbance unit).

    Returns
    -------
    ndarray, shape (m, n)
        K = -R^-1 (B2^T X + D12^T C1), which gives ||T_zw||_inf < gamma.

    Raises
    ------
    InfeasibleError
        If the ARE has no stabilizing solution X >= 0 (gamma is not achievable).
    ValueError
        On bad inputs.
    """
    check_positive(gamma, "gamma")
    A_, B1_, B2_, C1_, D12_ = _plant(A, B1, B2, C1, D12)
    Ar, B2n, Ct_sq, R_inv_half, F0 = _normalised(A_, B2_, C1_, D12_)
    X = _riccati_solution(Ar, B1_, B2n, Ct_sq, float(gamma))
    if X is None:
        raise InfeasibleError(
            f"gamma={gamma:.6g}: the H-infinity Riccati equation has no stabilizing solution "
            "X >= 0, so this level is not achievable by state feedback"
        )
    return R_inv_half @ (-B2n.T @ X) + F0


def hinf_optimal_level(
    A: ArrayLike,
    B1: ArrayLike,
    B2: ArrayLike,
    C1: ArrayLike,
    D12: ArrayLike,
    *,
    rtol: float = 1e-7,
) -> float:
    """Optimal (infimal) state-feedback H-infinity level by bisection on the Riccati equation.

    Parameters
    ----------
    A, B1, B2, C1, D12 : array_like
        Plant as in `lqr_h2_gain` (D11 = 0, D12 of full column rank).
    rtol : float, optional
        Relative width of the final bisection bracket (default 1e-7).

    Returns
    -------
    float
        gamma_opt = inf over stabilizing static K of ||T_zw||_inf (the upper end of the final
        bracket, which is achievable).

    Raises
    ------
    ValueError
        On bad inputs, or if (A, B2) is not stabilizable.

    Examples
    --------
    Stable scalar plant dx/dt = -x + w + u, z = (x, u): the optimum is 1/sqrt(2) at K = -1.

    >>> round(hinf_optimal_level([[-1.0]], [[1.0]], [[1.0]], [[1.0], [0.0]], [[0.0], [1.0]]), 6)
    0.707107
    """
    check_positive(rtol, "rtol")
    A_, B1_, B2_, C1_, D12_ = _plant(A, B1, B2, C1, D12)
    if not np.any(B1_):
        return 0.0
    Ar, B2n, Ct_sq, _, _ = _normalised(A_, B2_, C1_, D12_)
    try:
        K_lqr, _ = lqr_h2_gain(A_, B1_, B2_, C1_, D12_)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"(A, B2) is not stabilizable or the plant is degenerate: {exc}") from exc
    hi = hinf_norm(A_ + B2_ @ K_lqr, B1_, C1_ + D12_ @ K_lqr) * (1.0 + 1e-6)
    if not math.isfinite(hi):
        raise ValueError("the LQR gain does not stabilize (A, B2): check stabilizability")
    while _riccati_solution(Ar, B1_, B2n, Ct_sq, hi) is None:
        hi *= 2.0  # guard: the LQR closed-loop norm is achievable in theory
        if hi > 1e12:
            raise ValueError("no achievable H-infinity level found below 1e12")
    lo, floor = 0.0, hi * 1e-12
    while hi - lo > rtol * hi and hi > floor:
        mid = hi / 2.0 if lo < 1e-3 * hi else math.sqrt(lo * hi)
        if _riccati_solution(Ar, B1_, B2n, Ct_sq, mid) is None:
            lo = mid
        else:
            hi = mid
    return float(hi)
