"""LMI state-feedback synthesis: H-infinity, H2, mixed H2/H-infinity, robust (polytopic).

Plant, all states measured, static state feedback ``u = K x``::

    dx/dt = A x + Bw w + B2 u
    z     = Cz x + Dzw w + Dzu u

Each design searches a Lyapunov matrix X > 0 and W = K X, so that every condition is an LMI,
and returns K = W X^-1 (paper eq. 31).  The conditions used (paper §IV.C, eq. 28-31):

* H-infinity, bounded real lemma: ||T_zw||_inf < gamma if
  ``[[He(A X + B2 W), Bw, (Cz X + Dzu W)^T], [Bw^T, -gamma I, Dzw^T],
  [Cz X + Dzu W, Dzw, -gamma I]] < 0``.
  The mixed design uses the form with blocks -beta I and -(gamma^2 / beta) I (default beta = 1,
  in which X also bounds the Gramian; beta = gamma is the paper's form, see `mixed_h2_hinf`).
* H2: ||T_zw||_2 < gamma2 if ``[[He(A X + B2 W), Bw], [Bw^T, -I]] < 0`` (the Schur form of
  ``A X + B2 W + (.)^T + Bw Bw^T < 0``, affine in the data so it extends to a polytope),
  ``[[Z, Cz X + Dzu W], [(.)^T, X]] >= 0`` and ``trace(Z) < gamma2^2`` (needs Dzw = 0).
* Robust (polytopic): every matrix argument may be a list with one matrix per vertex of an
  uncertainty polytope (or one matrix shared by all vertices).  One common X is used for all
  vertices (quadratic stability), and because every LMI is affine in the plant data the
  guarantees hold on the whole convex hull of the vertices, not just at the vertices.  For an
  uncertainty box the vertices are its corners (`box_corners`) provided the plant matrices are
  affine in the uncertain parameters (use e.g. 1/J rather than J as the parameter).
* Pole region (Chilali & Gahinet 1996), on the same common X, with M = A X + B2 W:
  alpha-stability ``M + M^T + 2 alpha X < 0`` puts every closed-loop pole in Re(s) < -alpha;
  the cone ``[[sin t (M + M^T), cos t (M - M^T)], [cos t (M^T - M), sin t (M + M^T)]] < 0``
  puts them in the sector of half-angle t about the negative real axis (damping >= cos t).
* Gain bound: ``[[X, W^T], [W, m I]] >= 0``, ``X >= s I``, ``m <= k_max^2 s`` imply
  K X K^T <= m I and X >= s I, hence ||K||_2 <= sqrt(m / s) <= k_max.

Strict inequalities are imposed with a margin ``<= -eps I`` scaled to the data.  After solving,
every result is checked independently of the LMIs: the LMIs are re-evaluated at the returned
point, the closed loop of every vertex is tested for stability, its H-infinity norm
(`controller.norms.hinf_norm`, Hamiltonian based) and H2 norm (Gramian) are compared with the
guaranteed bounds, and the pole region and gain bound are verified.  Any failure raises a
subclass of `SynthesisError`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike

from controller import lmi
from controller._validation import (
    Matrix,
    as_vertices,
    check_positive,
    check_shape,
    check_square,
)
from controller.exceptions import (
    BoundViolatedError,
    InfeasibleError,
    NotStabilizingError,
    SolverInaccurateError,
    SynthesisError,
)
from controller.norms import h2_norm, hinf_norm

__all__ = [
    "BoundViolatedError",
    "InfeasibleError",
    "NotStabilizingError",
    "SolverInaccurateError",
    "SynthesisError",
    "SynthesisResult",
    "box_corners",
    "h2_state_feedback",
    "hinf_state_feedback",
    "mixed_h2_hinf",
]

MatrixOrVertices = ArrayLike | Sequence[ArrayLike]

#: Default relative tolerance of the a-posteriori checks (true norm vs bound, pole region, gain).
CHECK_RTOL = 1e-4


@dataclass(frozen=True)
class SynthesisResult:
    """Outcome of a state-feedback synthesis (all norms in output units per disturbance unit).

    Attributes
    ----------
    K : ndarray, shape (m, n)
        State-feedback gain, u = K x.
    X : ndarray, shape (n, n)
        Common Lyapunov matrix of the LMIs (X > 0), K = W X^-1.
    kind : str
        ``"hinf"``, ``"h2"`` or ``"mixed"``.
    gamma_inf_bound : float or None
        Guaranteed bound on the H-infinity norm of the H-infinity channel, valid on every vertex
        and the whole polytope; None for a pure H2 design.
    gamma2_bound : float or None
        Guaranteed bound sqrt(trace Z) on the H2 norm of the H2 channel (all vertices and the
        polytope); None for a pure H-infinity design.
    hinf_norm : float
        True closed-loop H-infinity norm of the H-infinity channel (for `h2_state_feedback`: of
        its only channel), worst over the vertices; computed without the LMIs.
    h2_norm : float
        True closed-loop H2 norm of the H2 channel (for `hinf_state_feedback`: of its only
        channel, ``inf`` if D11 != 0), worst over the vertices.
    poles : ndarray of complex, shape (n,)
        Closed-loop poles of the first (nominal) vertex (rad/s).
    gain_norm : float
        Spectral norm ||K||_2 (input units per state unit).
    vertex_hinf_norms, vertex_h2_norms : tuple of float
        True norms at each vertex (one entry for a single plant).
    vertex_max_real_pole : tuple of float
        Largest closed-loop real part at each vertex (rad/s).
    solver : str
        Name of the conic solver.
    status : str
        cvxpy status of the solve (``"optimal"`` or ``"optimal_inaccurate"``; the a-posteriori
        checks passed in either case).
    solve_time : float
        Wall-clock time of the solve including cvxpy's compilation (s).
    solver_time : float
        Time spent in the conic solver itself, as reported by it (s).
    gamma_inf_lmi_optimum : float or None
        For `hinf_state_feedback` with ``gamma=None``: the optimal LMI level (= gamma_inf_bound).
    hinf_scaling : float or None
        For `mixed_h2_hinf`: the bounded-real-lemma scaling beta used.
    """

    K: Matrix
    X: Matrix
    kind: str
    gamma_inf_bound: float | None
    gamma2_bound: float | None
    hinf_norm: float
    h2_norm: float
    poles: np.ndarray
    gain_norm: float
    vertex_hinf_norms: tuple[float, ...]
    vertex_h2_norms: tuple[float, ...]
    vertex_max_real_pole: tuple[float, ...]
    solver: str
    status: str
    solve_time: float
    solver_time: float
    gamma_inf_lmi_optimum: float | None = field(default=None)
    hinf_scaling: float | None = field(default=None)

    @property
    def n_vertices(self) -> int:
        """Number of plant vertices the design covers."""
        return len(self.vertex_max_real_pole)


# --------------------------------------------------------------------------------------------
# Plant data
# --------------------------------------------------------------------------------------------


def _broadcast(named: dict[str, list[Matrix]]) -> int:
    """Number of vertices implied by per-argument vertex lists; raise on a mismatch."""
    counts = {name: len(v) for name, v in named.items()}
    n_vertices = max(counts.values())
    bad = {name: c for name, c in counts.items() if c not in (1, n_vertices)}
    if bad:
        raise ValueError(
            f"vertex lists have inconsistent lengths: {bad} vs {n_vertices} vertices "
            "(give one matrix per vertex, or a single matrix shared by all)"
        )
    return n_vertices


def _pick(mats: list[Matrix], i: int) -> Matrix:
    return mats[i] if len(mats) > 1 else mats[0]


def _build_vertices(
    A: MatrixOrVertices,
    B2: MatrixOrVertices,
    hinf_args: dict[str, MatrixOrVertices] | None,
    h2_args: dict[str, MatrixOrVertices] | None,
) -> list[lmi.Vertex]:
    """Validate all matrices (shapes, finiteness) and return the list of vertices."""
    named: dict[str, list[Matrix]] = {"A": as_vertices(A, "A"), "B2": as_vertices(B2, "B2")}
    n = check_square(named["A"][0], "A")
    check_shape(named["B2"][0], "B2", n, None)
    m = named["B2"][0].shape[1]
    if m == 0:
        raise ValueError("B2 has no columns: there is no control input")

    def channel(args: dict[str, MatrixOrVertices], role: str) -> tuple[str, str, str, str]:
        bw, cz, dzw, dzu = args  # names in order
        for key in (bw, cz, dzu):
            named[key] = as_vertices(args[key], key)
        check_shape(named[bw][0], bw, n, None)
        check_shape(named[cz][0], cz, None, n)
        nz, nw = named[cz][0].shape[0], named[bw][0].shape[1]
        check_shape(named[dzu][0], dzu, nz, m)
        if args[dzw] is None:
            named[dzw] = [np.zeros((nz, nw))]
        else:
            named[dzw] = as_vertices(args[dzw], dzw)
            check_shape(named[dzw][0], dzw, nz, nw)
            if role == "h2" and any(np.any(d != 0.0) for d in named[dzw]):
                raise ValueError(
                    f"{dzw} must be zero: with a direct feedthrough from w to z the H2 norm of "
                    "the channel is infinite"
                )
        return bw, cz, dzw, dzu

    keys_inf = channel(hinf_args, "hinf") if hinf_args is not None else None
    keys_h2 = channel(h2_args, "h2") if h2_args is not None else None
    n_vertices = _broadcast(named)

    def make(keys: tuple[str, str, str, str] | None, i: int) -> lmi.Channel | None:
        if keys is None:
            return None
        return lmi.Channel(*(_pick(named[k], i) for k in keys))

    return [
        lmi.Vertex(_pick(named["A"], i), _pick(named["B2"], i), make(keys_inf, i), make(keys_h2, i))
        for i in range(n_vertices)
    ]


def box_corners(bounds: Mapping[str, tuple[float, float]]) -> list[dict[str, float]]:
    """Corners of an uncertainty box, one parameter dictionary per corner.

    Parameters
    ----------
    bounds : mapping of str to (float, float)
        Lower and upper value of each uncertain parameter (its own units), e.g.
        ``{"inv_Jxx": (1/(1.2*Jxx), 1/(0.8*Jxx)), "inv_m": (1/(1.1*m), 1/(0.9*m))}``.

    Returns
    -------
    list of dict
        ``2**len(bounds)`` dictionaries; build one plant per dictionary and pass the resulting
        matrices as vertex lists.  The polytopic guarantee covers the whole box when the plant
        matrices are affine in these parameters.

    Raises
    ------
    ValueError
        If a bound is not a finite pair with lower <= upper.

    Examples
    --------
    >>> box_corners({"a": (0.0, 1.0), "b": (2.0, 3.0)})[1]
    {'a': 0.0, 'b': 3.0}
    """
    names = list(bounds)
    pairs = []
    for name in names:
        try:
            lo, hi = (float(v) for v in bounds[name])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"bounds[{name!r}] must be a (lower, upper) pair") from exc
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"bounds[{name!r}] = ({lo}, {hi}) must be finite with lower <= upper")
        pairs.append((lo, hi))
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*pairs)]


# --------------------------------------------------------------------------------------------
# LMI construction
# --------------------------------------------------------------------------------------------


def _check_options(alpha: float | None, cone_deg: float | None, gain_bound: float | None) -> None:
    check_positive(alpha, "alpha", allow_zero=True)
    check_positive(gain_bound, "gain_bound")
    if cone_deg is not None:
        check_positive(cone_deg, "cone_deg")
        if not cone_deg < 90.0:
            raise ValueError(f"cone_deg must be in (0, 90) degrees; got {cone_deg!r}")


def _constraints_text(alpha, cone_deg, gain_bound, n_vertices) -> str:
    parts = [f"{n_vertices} vertex plant(s)" if n_vertices > 1 else "a single plant"]
    if alpha is not None:
        parts.append(f"alpha={alpha:g} 1/s")
    if cone_deg is not None:
        parts.append(f"cone half-angle {cone_deg:g} deg")
    if gain_bound is not None:
        parts.append(f"||K|| <= {gain_bound:g}")
    return ", ".join(parts)


# --------------------------------------------------------------------------------------------
# Solving and checking
# --------------------------------------------------------------------------------------------


def _closed_loop(
    v: lmi.Vertex, K: Matrix, ch: lmi.Channel
) -> tuple[Matrix, Matrix, Matrix, Matrix]:
    return v.A + v.B2 @ K, ch.Bw, ch.Cz + ch.Dzu @ K, ch.Dzw


def _finish(
    prob: lmi.LmiProblem,
    vertices: list[lmi.Vertex],
    *,
    kind: str,
    gamma_inf_bound: float | None,
    gamma2_bound: float | None,
    alpha: float | None,
    cone_deg: float | None,
    gain_bound: float | None,
    solver: str,
    status: str,
    solve_time: float,
    solver_time: float,
    check_rtol: float,
    context: str,
    gamma_inf_lmi_optimum: float | None = None,
    hinf_scaling: float | None = None,
) -> SynthesisResult:
    """Form K = W X^-1 and check it independently of the LMIs; build the result."""
    lmi.check_lmis(prob, context)
    X = np.array(prob.X.value, dtype=float)
    X = (X + X.T) / 2.0
    K = np.linalg.solve(X, np.array(prob.W.value, dtype=float).T).T
    if not np.all(np.isfinite(K)):
        raise SolverInaccurateError(f"{context}: K = W X^-1 is not finite (X is singular)")

    hinf_v: list[float] = []
    h2_v: list[float] = []
    maxre_v: list[float] = []
    for i, v in enumerate(vertices):
        Acl = v.A + v.B2 @ K
        poles = np.linalg.eigvals(Acl)
        maxre = float(np.max(poles.real))
        maxre_v.append(maxre)
        where = f"vertex {i}" if len(vertices) > 1 else "the plant"
        if maxre >= 0.0:
            raise NotStabilizingError(
                f"{context}: K does not stabilize {where}: closed-loop pole with real part "
                f"{maxre:.6g} >= 0"
            )
        if alpha is not None and maxre > -alpha * (1.0 - check_rtol):
            raise BoundViolatedError(
                f"{context}: pole region violated at {where}: max real part {maxre:.6g} > "
                f"-alpha = {-alpha:.6g}"
            )
        if cone_deg is not None:
            ratio = float(np.max(np.abs(poles.imag) / np.abs(poles.real)))
            limit = math.tan(math.radians(cone_deg))
            if ratio > limit * (1.0 + check_rtol) + 1e-9:
                raise BoundViolatedError(
                    f"{context}: damping cone violated at {where}: max |Im|/|Re| = {ratio:.6g} "
                    f"> tan({cone_deg:g} deg) = {limit:.6g}"
                )
        inf_ch = v.hinf if v.hinf is not None else v.h2
        h2_ch = v.h2 if v.h2 is not None else v.hinf
        assert inf_ch is not None and h2_ch is not None
        hinf_v.append(hinf_norm(*_closed_loop(v, K, inf_ch)))
        h2_v.append(h2_norm(*_closed_loop(v, K, h2_ch)))
        if gamma_inf_bound is not None and hinf_v[-1] > gamma_inf_bound * (1.0 + check_rtol):
            raise BoundViolatedError(
                f"{context}: true H-infinity norm {hinf_v[-1]:.8g} at {where} exceeds the "
                f"guaranteed bound {gamma_inf_bound:.8g} by "
                f"{100.0 * (hinf_v[-1] / gamma_inf_bound - 1.0):.3g} %"
            )
        if gamma2_bound is not None and h2_v[-1] > gamma2_bound * (1.0 + check_rtol):
            raise BoundViolatedError(
                f"{context}: true H2 norm {h2_v[-1]:.8g} at {where} exceeds the guaranteed "
                f"bound {gamma2_bound:.8g} by {100.0 * (h2_v[-1] / gamma2_bound - 1.0):.3g} %"
            )
    gain = float(np.linalg.norm(K, 2))
    if gain_bound is not None and gain > gain_bound * (1.0 + check_rtol):
        raise BoundViolatedError(
            f"{context}: ||K||_2 = {gain:.6g} exceeds gain_bound = {gain_bound:.6g}"
        )
    K.setflags(write=False)
    X.setflags(write=False)
    poles0 = np.linalg.eigvals(vertices[0].A + vertices[0].B2 @ K)
    poles0 = poles0[np.argsort(poles0.real)]
    poles0.setflags(write=False)
    return SynthesisResult(
        K=K,
        X=X,
        kind=kind,
        gamma_inf_bound=gamma_inf_bound,
        gamma2_bound=gamma2_bound,
        hinf_norm=max(hinf_v),
        h2_norm=max(h2_v),
        poles=poles0,
        gain_norm=gain,
        vertex_hinf_norms=tuple(hinf_v),
        vertex_h2_norms=tuple(h2_v),
        vertex_max_real_pole=tuple(maxre_v),
        solver=solver,
        status=status,
        solve_time=solve_time,
        solver_time=solver_time,
        gamma_inf_lmi_optimum=gamma_inf_lmi_optimum,
        hinf_scaling=hinf_scaling,
    )


def _search_scaling(
    attempt: Callable[[float], SynthesisResult], gamma_inf: float, iterations: int = 8
) -> SynthesisResult:
    """Golden-section search on log(beta) for the mixed design; the best result found.

    The returned result's `solve_time` is the wall time of the whole search (s).
    """
    start = time.perf_counter()
    tried: dict[float, SynthesisResult | SynthesisError] = {}

    def cost(t: float) -> float:
        if t not in tried:
            try:
                tried[t] = attempt(math.exp(t))
            except (InfeasibleError, SolverInaccurateError) as exc:
                tried[t] = exc
        res = tried[t]
        return res.gamma2_bound if isinstance(res, SynthesisResult) else math.inf  # type: ignore[return-value]

    lg = math.log(gamma_inf)
    lo, hi = min(0.0, lg) - 1.0, max(0.0, lg) + 1.0
    for t in (0.0, lg):
        cost(t)
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    for _ in range(iterations):
        if cost(a) <= cost(b):
            hi, b = b, a
            a = hi - ratio * (hi - lo)
        else:
            lo, a = a, b
            b = lo + ratio * (hi - lo)
    results = [r for r in tried.values() if isinstance(r, SynthesisResult)]
    if not results:
        raise tried[0.0]  # type: ignore[misc]
    best = min(results, key=lambda r: r.gamma2_bound)  # type: ignore[arg-type, return-value]
    return dataclasses.replace(best, solve_time=time.perf_counter() - start)


def _check_solver(solver: str) -> str:
    if not isinstance(solver, str) or not solver:
        raise ValueError(f"solver must be a cvxpy solver name such as 'CLARABEL'; got {solver!r}")
    name = solver.upper()
    if name not in cp.installed_solvers():
        raise ValueError(
            f"solver {solver!r} is not installed; installed: {', '.join(cp.installed_solvers())}"
        )
    return name


# --------------------------------------------------------------------------------------------
# Public designs
# --------------------------------------------------------------------------------------------


def hinf_state_feedback(
    A: MatrixOrVertices,
    B1: MatrixOrVertices,
    B2: MatrixOrVertices,
    C1: MatrixOrVertices,
    D11: MatrixOrVertices | None,
    D12: MatrixOrVertices,
    gamma: float | None = None,
    *,
    alpha: float | None = None,
    cone_deg: float | None = None,
    gain_bound: float | None = None,
    solver: str = "CLARABEL",
    check_rtol: float = CHECK_RTOL,
) -> SynthesisResult:
    """H-infinity state feedback by the bounded real lemma (robust if given vertex lists).

    Finds u = K x with ||T_zw||_inf < gamma for dx/dt = A x + B1 w + B2 u,
    z = C1 x + D11 w + D12 u, on every vertex (and the convex hull) of the given plants.

    Parameters
    ----------
    A : array_like (n, n), or sequence of them (one per vertex)
        State matrix (1/s).
    B1 : array_like (n, nw), or sequence
        Disturbance input matrix.
    B2 : array_like (n, m), or sequence
        Control input matrix.
    C1 : array_like (nz, n), or sequence
        Performance output matrix.
    D11 : array_like (nz, nw), sequence, or None
        Disturbance feedthrough; None means zero.
    D12 : array_like (nz, m), or sequence
        Control-to-performance matrix.
    gamma : float, optional
        Required level.  None (default) minimises gamma and reports the LMI optimum.  Near the
        optimum the gains grow without bound; for a flyable gain fix gamma slightly above the
        optimum (e.g. 1.05 times) and, if needed, set `gain_bound`.  With gamma given, the
        feasible K returned is the one minimising m in K X K^T <= m I, i.e. the bound
        sqrt(m gamma) on the peak |u| for a unit-energy disturbance (smallest control effort).
    alpha : float, optional
        Closed-loop poles in Re(s) < -alpha (1/s).
    cone_deg : float, optional
        Closed-loop poles within this half-angle (deg, 0..90) of the negative real axis.
    gain_bound : float, optional
        Upper bound on ||K||_2 (input units per state unit), imposed by a sufficient LMI.
    solver : str, optional
        cvxpy conic solver (default ``"CLARABEL"``; SCS is not accurate enough for bounds).
    check_rtol : float, optional
        Relative tolerance of the a-posteriori checks (default 1e-4).

    Returns
    -------
    SynthesisResult
        With `gamma_inf_bound` the guaranteed level (the given gamma, or the LMI optimum) and
        `hinf_norm` the true worst-vertex norm, checked to be <= gamma_inf_bound.

    Raises
    ------
    ValueError
        On bad shapes, non-finite entries or options (the message names the argument).
    InfeasibleError
        If no K meets gamma (e.g. gamma below the optimum) with the requested constraints.
    NotStabilizingError
        If the returned gain leaves some vertex unstable.
    BoundViolatedError
        If a true norm, the pole region or the gain bound is violated beyond `check_rtol`.
    SolverInaccurateError
        If the solver fails or its point does not satisfy the LMIs.

    Examples
    --------
    >>> res = hinf_state_feedback([[-1.0]], [[1.0]], [[1.0]], [[1.0], [0.0]], None,
    ...                           [[0.0], [1.0]])
    >>> round(res.gamma_inf_bound, 4), round(float(res.K[0, 0]), 2)
    (0.7071, -1.0)
    """
    check_positive(gamma, "gamma")
    check_positive(check_rtol, "check_rtol")
    _check_options(alpha, cone_deg, gain_bound)
    solver = _check_solver(solver)
    vertices = _build_vertices(A, B2, {"B1": B1, "C1": C1, "D11": D11, "D12": D12}, None)
    prob, objective, g, _ = lmi.hinf_lmis(vertices, gamma, alpha, cone_deg, gain_bound)
    level = "minimal gamma" if gamma is None else f"gamma={gamma:.6g}"
    context = (
        f"H-infinity state feedback ({level}; "
        + _constraints_text(alpha, cone_deg, gain_bound, len(vertices))
        + ")"
    )

    def diagnose() -> float | None:
        return lmi.minimal_level(
            lambda: lmi.hinf_lmis(vertices, None, alpha, cone_deg, gain_bound)[::2], solver
        )

    def unconstrained() -> float | None:
        return lmi.minimal_level(
            lambda: lmi.hinf_lmis(vertices, None, None, None, None)[::2], solver
        )

    options = (alpha, cone_deg, gain_bound) != (None, None, None)

    status, elapsed, solver_time = lmi.solve_lmis(
        prob,
        objective,
        solver,
        context,
        level=None if gamma is None else ("gamma", float(gamma)),
        diagnose=diagnose,
        unconstrained=unconstrained if options else None,
    )
    bound = float(g.value) if gamma is None else float(gamma)
    return _finish(
        prob,
        vertices,
        kind="hinf",
        gamma_inf_bound=bound,
        gamma2_bound=None,
        alpha=alpha,
        cone_deg=cone_deg,
        gain_bound=gain_bound,
        solver=solver,
        status=status,
        solve_time=elapsed,
        solver_time=solver_time,
        check_rtol=check_rtol,
        context=context,
        gamma_inf_lmi_optimum=bound if gamma is None else None,
    )


def h2_state_feedback(
    A: MatrixOrVertices,
    B1: MatrixOrVertices,
    B2: MatrixOrVertices,
    C1: MatrixOrVertices,
    D12: MatrixOrVertices,
    gamma2: float | None = None,
    *,
    alpha: float | None = None,
    cone_deg: float | None = None,
    gain_bound: float | None = None,
    solver: str = "CLARABEL",
    check_rtol: float = CHECK_RTOL,
) -> SynthesisResult:
    """H2 state feedback: minimise trace(Z) (robust if given vertex lists).

    Finds u = K x minimising the guaranteed ||T_zw||_2 for dx/dt = A x + B1 w + B2 u,
    z = C1 x + D12 u over every vertex (and the convex hull), with the paper's LMIs
    (eq. 30, second group) written in Schur form.

    Parameters
    ----------
    A, B1, B2, C1, D12 : array_like, or sequences of them (one per vertex)
        Plant matrices as in `hinf_state_feedback` (no D11: it must be zero for a finite H2
        norm).
    gamma2 : float, optional
        If given, find the K with guaranteed ||T_zw||_2 < gamma2 that minimises the
        control-size bound m (K X K^T <= m I), useful with `gain_bound`; by default minimise
        the H2 bound.
    alpha, cone_deg, gain_bound, solver, check_rtol
        As in `hinf_state_feedback`.

    Returns
    -------
    SynthesisResult
        `gamma2_bound` = sqrt(trace Z) (or the given gamma2); `h2_norm` the true worst-vertex
        H2 norm, checked to be <= gamma2_bound; `hinf_norm` the true H-infinity norm of the
        same channel (information only).

    Raises
    ------
    ValueError, InfeasibleError, NotStabilizingError, BoundViolatedError, SolverInaccurateError
        As in `hinf_state_feedback`.

    Examples
    --------
    Double integrator with z = (x1, u): the optimum is the LQR cost 2**0.25.

    >>> res = h2_state_feedback([[0, 1], [0, 0]], [[0], [1]], [[0], [1]], [[1, 0], [0, 0]],
    ...                         [[0], [1]])
    >>> round(res.gamma2_bound, 4)
    1.1892
    """
    check_positive(gamma2, "gamma2")
    check_positive(check_rtol, "check_rtol")
    _check_options(alpha, cone_deg, gain_bound)
    solver = _check_solver(solver)
    vertices = _build_vertices(A, B2, None, {"B1": B1, "C1": C1, "D11": None, "D12": D12})
    prob, objective, Z = lmi.h2_lmis(vertices, gamma2, alpha, cone_deg, gain_bound)
    level = "minimal gamma2" if gamma2 is None else f"gamma2={gamma2:.6g}"
    context = (
        f"H2 state feedback ({level}; "
        + _constraints_text(alpha, cone_deg, gain_bound, len(vertices))
        + ")"
    )

    def diagnose() -> float | None:
        def build() -> tuple[lmi.LmiProblem, cp.Expression]:
            p, _, z = lmi.h2_lmis(vertices, None, alpha, cone_deg, gain_bound)
            return p, cp.trace(z)

        best = lmi.minimal_level(build, solver)
        return None if best is None else math.sqrt(max(best, 0.0))

    def unconstrained() -> float | None:
        def build() -> tuple[lmi.LmiProblem, cp.Expression]:
            p, _, z = lmi.h2_lmis(vertices, None, None, None, None)
            return p, cp.trace(z)

        best = lmi.minimal_level(build, solver)
        return None if best is None else math.sqrt(max(best, 0.0))

    options = (alpha, cone_deg, gain_bound) != (None, None, None)

    status, elapsed, solver_time = lmi.solve_lmis(
        prob,
        objective,
        solver,
        context,
        level=None if gamma2 is None else ("gamma2", float(gamma2)),
        diagnose=diagnose,
        unconstrained=unconstrained if options else None,
    )
    bound = math.sqrt(max(float(np.trace(Z.value)), 0.0)) if gamma2 is None else float(gamma2)
    return _finish(
        prob,
        vertices,
        kind="h2",
        gamma_inf_bound=None,
        gamma2_bound=bound,
        alpha=alpha,
        cone_deg=cone_deg,
        gain_bound=gain_bound,
        solver=solver,
        status=status,
        solve_time=elapsed,
        solver_time=solver_time,
        check_rtol=check_rtol,
        context=context,
    )


def mixed_h2_hinf(
    A: MatrixOrVertices,
    B2: MatrixOrVertices,
    *,
    Bw_inf: MatrixOrVertices,
    Cz_inf: MatrixOrVertices,
    Dzu_inf: MatrixOrVertices,
    Bw_h2: MatrixOrVertices,
    Cz_h2: MatrixOrVertices,
    Dzu_h2: MatrixOrVertices,
    gamma_inf: float,
    Dzw_inf: MatrixOrVertices | None = None,
    Dzw_h2: MatrixOrVertices | None = None,
    hinf_scaling: float | str = 1.0,
    alpha: float | None = None,
    cone_deg: float | None = None,
    gain_bound: float | None = None,
    solver: str = "CLARABEL",
    check_rtol: float = CHECK_RTOL,
) -> SynthesisResult:
    """Mixed H2/H-infinity state feedback (paper eq. 28-31): min gamma2 s.t. H-inf < gamma_inf.

    Plant with two performance channels and one common Lyapunov matrix X::

        dx/dt  = A x + Bw_inf w_inf + Bw_h2 w_h2 + B2 u
        z_inf  = Cz_inf x + Dzw_inf w_inf + Dzu_inf u      (H-infinity channel)
        z_h2   = Cz_h2 x + Dzw_h2 w_h2 + Dzu_h2 u          (H2 channel, Dzw_h2 = 0)

    Minimises the guaranteed ||T_{z_h2 w_h2}||_2 subject to ||T_{z_inf w_inf}||_inf < gamma_inf,
    with K = W X^-1.

    Mapping to the paper: its eq. 29 states the H-infinity bound on (w0 -> z0) and the H2 bound
    on (w1 -> z1), but its LMIs (eq. 30) put the bounded real lemma on B1, C1, D11, D12 and the
    H2 conditions on B0, C0, D02.  This function follows the LMIs, eq. 30:
    ``Bw_inf = B1, Cz_inf = C1, Dzw_inf = D11, Dzu_inf = D12`` (channel w1 -> z1) and
    ``Bw_h2 = B0, Cz_h2 = C0, Dzw_h2 = D01 (must be 0), Dzu_h2 = D02`` (channel w0 -> z0).

    Normalisation: with one common X the result depends on how the bounded real lemma is
    scaled.  This function writes it with blocks ``-beta I`` and ``-(gamma_inf^2 / beta) I``,
    ``beta = hinf_scaling``; every beta gives a sufficient condition for the H-infinity bound,
    but the H2 bound obtained with the shared X differs.  The default beta = 1 (Khargonekar &
    Rotea 1991) makes every X of the bounded real lemma a bound on the Gramian of Bw_inf, so
    the design is feasible for every gamma_inf above the H-infinity optimum when both channels
    share their disturbance input.  beta = gamma_inf reproduces the paper's eq. 30 (-gamma1 I in
    both blocks); that form can be much more conservative when gamma_inf >> 1 (on a 5-state
    test plant with gamma_opt = 7.35 its smallest feasible gamma_inf was 27.5) but is slightly
    better for gamma_inf near 1 (12-state hover plant, gamma_inf = 1.17: H2 bound 11.7 against
    12.7 with beta = 1).

    Parameters
    ----------
    A, B2 : array_like, or sequences (one per vertex)
        State matrix (1/s) and control input matrix.
    Bw_inf, Cz_inf, Dzu_inf, Dzw_inf : array_like, or sequences
        H-infinity channel; `Dzw_inf` None means zero.
    Bw_h2, Cz_h2, Dzu_h2, Dzw_h2 : array_like, or sequences
        H2 channel; `Dzw_h2` must be None or zero.
    gamma_inf : float
        Required H-infinity level of the H-infinity channel (> 0).
    hinf_scaling : float or "search", optional
        beta of the bounded-real-lemma normalisation (> 0, default 1); ``gamma_inf`` gives the
        paper's eq. 30 form.  ``"search"`` runs a golden-section search on log(beta) between
        1 and gamma_inf (widened by a factor e each side), about 10 solves, and returns the
        design with the smallest H2 bound found (a heuristic: beta is one scalar of freedom
        of the shared X; every returned bound is still guaranteed).
    alpha, cone_deg, gain_bound, solver, check_rtol
        As in `hinf_state_feedback`.

    Returns
    -------
    SynthesisResult
        `gamma_inf_bound` = gamma_inf, `gamma2_bound` = sqrt(trace Z); `hinf_norm` is the true
        norm of the H-infinity channel and `h2_norm` that of the H2 channel (worst vertex).

    Raises
    ------
    ValueError, InfeasibleError, NotStabilizingError, BoundViolatedError, SolverInaccurateError
        As in `hinf_state_feedback` (InfeasibleError when gamma_inf is not achievable).
    """
    if gamma_inf is None:
        raise ValueError("gamma_inf is required")
    check_positive(gamma_inf, "gamma_inf")
    if hinf_scaling != "search":
        check_positive(hinf_scaling, "hinf_scaling")
    check_positive(check_rtol, "check_rtol")
    _check_options(alpha, cone_deg, gain_bound)
    solver = _check_solver(solver)
    vertices = _build_vertices(
        A,
        B2,
        {"Bw_inf": Bw_inf, "Cz_inf": Cz_inf, "Dzw_inf": Dzw_inf, "Dzu_inf": Dzu_inf},
        {"Bw_h2": Bw_h2, "Cz_h2": Cz_h2, "Dzw_h2": Dzw_h2, "Dzu_h2": Dzu_h2},
    )

    def attempt(beta: float) -> SynthesisResult:
        prob, objective, _, Z = lmi.hinf_lmis(
            vertices, float(gamma_inf), alpha, cone_deg, gain_bound, True, beta
        )
        context = (
            f"mixed H2/H-infinity state feedback (gamma_inf={gamma_inf:.6g}, "
            f"hinf_scaling={beta:.6g}; "
        ) + (_constraints_text(alpha, cone_deg, gain_bound, len(vertices)) + ")")

        def diagnose() -> float | None:
            best = lmi.minimal_level(
                lambda: lmi.hinf_lmis(vertices, None, alpha, cone_deg, gain_bound, True, beta)[::2],
                solver,
            )
            return None if best is None else math.sqrt(max(best, 0.0))

        status, elapsed, solver_time = lmi.solve_lmis(
            prob,
            objective,
            solver,
            context,
            level=("gamma_inf", float(gamma_inf)),
            diagnose=diagnose,
        )
        return _finish(
            prob,
            vertices,
            kind="mixed",
            gamma_inf_bound=float(gamma_inf),
            gamma2_bound=math.sqrt(max(float(np.trace(Z.value)), 0.0)),
            alpha=alpha,
            cone_deg=cone_deg,
            gain_bound=gain_bound,
            solver=solver,
            status=status,
            solve_time=elapsed,
            solver_time=solver_time,
            check_rtol=check_rtol,
            context=context,
            hinf_scaling=beta,
        )

    if hinf_scaling != "search":
        return attempt(float(hinf_scaling))
    return _search_scaling(attempt, float(gamma_inf))
