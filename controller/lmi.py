"""LMI building blocks of the state-feedback designs (used by `controller.synthesis`).

Each block adds constraints on the common variables X (symmetric, X > 0) and W = K X of one
`LmiProblem`; strict inequalities get a margin ``<= -eps I`` scaled to the data, and every
"must be negative" matrix is remembered so that `check_lmis` can re-evaluate it at the
returned point.  `solve_lmis` maps solver statuses to the exceptions of
`controller.exceptions`.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from controller._validation import Matrix
from controller.exceptions import InfeasibleError, SolverInaccurateError

#: Relative margin of the strict LMIs (times a data scale).
LMI_MARGIN = 1e-8


@dataclass(frozen=True)
class Channel:
    """One performance channel w -> z at one vertex."""

    Bw: Matrix
    Cz: Matrix
    Dzw: Matrix
    Dzu: Matrix


@dataclass(frozen=True)
class Vertex:
    A: Matrix
    B2: Matrix
    hinf: Channel | None
    h2: Channel | None


def _sym(expr: cp.Expression) -> cp.Expression:
    return (expr + expr.T) / 2


@dataclass
class LmiProblem:
    """LMIs accumulated for one design, each kept as an expression that must be < 0."""

    n: int
    m: int
    eps: float
    X: cp.Variable
    W: cp.Variable
    constraints: list[cp.Constraint] = field(default_factory=list)
    negative: list[tuple[str, cp.Expression]] = field(default_factory=list)

    def strictly_negative(self, name: str, expr: cp.Expression) -> None:
        expr = _sym(expr)
        self.negative.append((name, expr))
        self.constraints.append(expr << -self.eps * np.eye(expr.shape[0]))

    def nonnegative(self, name: str, expr: cp.Expression) -> None:
        expr = _sym(expr)
        self.negative.append((name, -expr))
        self.constraints.append(expr >> 0)


def _data_scale(vertices: list[Vertex]) -> float:
    """A magnitude of the LMI entries, used to scale the strict-inequality margin."""
    scale = 1.0
    for v in vertices:
        for ch in (v.hinf, v.h2):
            if ch is not None:
                scale = max(scale, float(np.linalg.norm(ch.Bw, 2)) ** 2)
    return scale


def new_problem(vertices: list[Vertex]) -> LmiProblem:
    n, m = vertices[0].B2.shape
    X = cp.Variable((n, n), symmetric=True, name="X")
    W = cp.Variable((m, n), name="W")
    prob = LmiProblem(n=n, m=m, eps=LMI_MARGIN * _data_scale(vertices), X=X, W=W)
    prob.constraints.append(X >> prob.eps * np.eye(n))
    return prob


def add_bounded_real(
    prob: LmiProblem,
    v: Vertex,
    gamma: cp.Expression | float,
    tag: str,
    scaling: float | None,
) -> None:
    """Bounded real lemma, blocks -gamma I and -gamma I (``scaling`` None), or, for the mixed
    design, blocks -scaling I and -(gamma / scaling) I with `gamma` then standing for gamma^2.
    With scaling 1, X also bounds the controllability Gramian of Bw."""
    ch = v.hinf
    assert ch is not None
    X, W = prob.X, prob.W
    M = v.A @ X + v.B2 @ W
    CX = ch.Cz @ X + ch.Dzu @ W
    nw, nz = ch.Bw.shape[1], ch.Cz.shape[0]
    lmi = cp.bmat(
        [
            [M + M.T, ch.Bw, CX.T],
            [ch.Bw.T, -(gamma if scaling is None else scaling) * np.eye(nw), ch.Dzw.T],
            [CX, ch.Dzw, -(gamma if scaling is None else gamma / scaling) * np.eye(nz)],
        ]
    )
    prob.strictly_negative(f"bounded-real LMI ({tag})", lmi)


def add_h2(prob: LmiProblem, v: Vertex, Z: cp.Variable, tag: str) -> None:
    ch = v.h2
    assert ch is not None
    X, W = prob.X, prob.W
    M = v.A @ X + v.B2 @ W
    nw = ch.Bw.shape[1]
    prob.strictly_negative(
        f"H2 Lyapunov LMI ({tag})", cp.bmat([[M + M.T, ch.Bw], [ch.Bw.T, -np.eye(nw)]])
    )
    CX = ch.Cz @ X + ch.Dzu @ W
    prob.nonnegative(f"H2 output LMI ({tag})", cp.bmat([[Z, CX], [CX.T, X]]))


def add_pole_region(
    prob: LmiProblem, v: Vertex, alpha: float | None, cone_deg: float | None, tag: str
) -> None:
    X, W = prob.X, prob.W
    M = v.A @ X + v.B2 @ W
    if alpha is not None:
        prob.strictly_negative(f"alpha-stability LMI ({tag})", M + M.T + 2.0 * alpha * X)
    if cone_deg is not None:
        t = math.radians(cone_deg)
        s, c = math.sin(t), math.cos(t)
        prob.strictly_negative(
            f"damping-cone LMI ({tag})",
            cp.bmat([[s * (M + M.T), c * (M - M.T)], [c * (M.T - M), s * (M + M.T)]]),
        )


def add_control_size(prob: LmiProblem, gain_bound: float | None) -> cp.Variable:
    """Add [[X, W^T], [W, m I]] >= 0 (K X K^T <= m I) and, with a bound, X >= s I, m <= k^2 s.

    m bounds the control over the Lyapunov ellipsoid {x : x^T X^-1 x <= 1}; minimising it with
    a fixed level picks, among the feasible gains, one with small control effort.
    """
    msq = cp.Variable(nonneg=True, name="m")
    prob.nonnegative(
        "control-size LMI", cp.bmat([[prob.X, prob.W.T], [prob.W, msq * np.eye(prob.m)]])
    )
    if gain_bound is not None:
        s = cp.Variable(nonneg=True, name="s")
        prob.constraints.append(prob.X >> s * np.eye(prob.n))
        prob.constraints.append(msq <= gain_bound**2 * s)
    return msq


def solve_lmis(
    prob: LmiProblem,
    objective: cp.Expression | None,
    solver: str,
    context: str,
    *,
    level: tuple[str, float] | None = None,
    diagnose: Callable[[], float | None] | None = None,
    unconstrained: Callable[[], float | None] | None = None,
) -> tuple[str, float, float]:
    """Solve; map infeasible/failed statuses to exceptions; return (status, wall s, solver s).

    For a fixed level (``level = (name, value)``) an infeasible or failed solve is diagnosed by
    `diagnose`, which minimises the level under the same constraints: the message then says
    whether the requested value is below the achievable one.  When a level minimisation fails,
    `unconstrained` (the same problem without pole region and gain bound) hints at the cause.
    """
    problem = cp.Problem(cp.Minimize(objective if objective is not None else 0), prob.constraints)
    start = time.perf_counter()
    failure: str | None = None
    try:
        with warnings.catch_warnings():
            # "Solution may be inaccurate": the status is kept and the point is checked below.
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver)
    except cp.error.SolverError as exc:
        failure = f"solver {solver} failed ({exc})"
    elapsed = time.perf_counter() - start
    status = str(problem.status) if failure is None else "solver_error"
    infeasible = status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)
    if failure is None and not infeasible and status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        failure = f"solver {solver} returned status {status!r}"
    if infeasible or failure is not None:
        what = f"the LMIs are infeasible (solver status {status!r})" if infeasible else failure
        if level is None or diagnose is None:
            if infeasible:
                raise InfeasibleError(
                    f"{context}: {what}; the constraints cannot be met even at the best level"
                )
            hint = ""
            if unconstrained is not None:
                free = unconstrained()
                if free is not None:
                    hint = (
                        f"; without the pole region and gain bound the LMIs solve (optimal "
                        f"level {free:.6g}), so these constraints are probably too tight"
                    )
            raise SolverInaccurateError(f"{context}: {what}{hint}")
        name, value = level
        best = diagnose()
        if best is None:
            raise InfeasibleError(f"{context}: {what}; the constraints cannot be met at any {name}")
        if best >= value * (1.0 - 1e-6):
            raise InfeasibleError(
                f"{context}: {what}: {name}={value:.6g} is below the smallest level achievable "
                f"with these constraints, {best:.6g} (LMI optimum); increase {name}"
            )
        raise SolverInaccurateError(
            f"{context}: {what}, although {name}={value:.6g} is above the LMI optimum "
            f"{best:.6g}; try a slightly larger {name}"
        )
    if prob.X.value is None or prob.W.value is None:
        raise SolverInaccurateError(f"{context}: solver {solver} returned no solution")
    solver_time = problem.solver_stats.solve_time if problem.solver_stats else None
    return status, elapsed, float(solver_time) if solver_time is not None else elapsed


def minimal_level(
    build: Callable[[], tuple[LmiProblem, cp.Expression]], solver: str
) -> float | None:
    """Solve a level-minimisation problem; its optimal value, or None if it fails."""
    prob, level = build()
    problem = cp.Problem(cp.Minimize(level), prob.constraints)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver)
    except cp.error.SolverError:
        return None
    if str(problem.status) not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or level.value is None:
        return None
    return float(level.value)


def check_lmis(prob: LmiProblem, context: str) -> None:
    """Re-evaluate every LMI at the returned point; they must hold (strictly where required)."""
    X = prob.X.value
    lam_x = np.linalg.eigvalsh((X + X.T) / 2.0)
    if lam_x[0] <= 0.0:
        raise SolverInaccurateError(
            f"{context}: returned X is not positive definite (min eigenvalue {lam_x[0]:.3e})"
        )
    for name, expr in prob.negative:
        val = np.asarray(expr.value, dtype=float)
        top = float(np.max(np.linalg.eigvalsh((val + val.T) / 2.0)))
        scale = max(1.0, float(np.max(np.abs(val))))
        if top > 1e-7 * scale:
            raise SolverInaccurateError(
                f"{context}: the {name} is violated at the returned point "
                f"(largest eigenvalue {top:.3e}, should be <= 0)"
            )


def hinf_lmis(
    vertices: list[Vertex],
    gamma: float | None,
    alpha: float | None,
    cone_deg: float | None,
    gain_bound: float | None,
    with_h2: bool = False,
    scaling: float = 1.0,
) -> tuple[LmiProblem, cp.Expression | None, cp.Expression | float, cp.Variable | None]:
    """LMIs of the H-infinity (and, with `with_h2`, mixed) design.

    Returns (problem, objective, level expression, Z).  With gamma None the objective is the
    level; with a fixed gamma it is m of the control-size LMI (or trace Z for the mixed design).
    The level expression is gamma for the H-infinity design and gamma^2 for the mixed design,
    whose bounded real lemma is written in the Gramian form (blocks -I and -gamma^2 I).
    """
    prob = new_problem(vertices)
    g: cp.Expression | float
    objective: cp.Expression | None
    if gamma is None:
        g = cp.Variable(nonneg=True, name="gamma_sq" if with_h2 else "gamma")
        objective = g
    else:
        g, objective = (float(gamma) ** 2 if with_h2 else float(gamma)), None
    Z = None
    if with_h2:
        nz = vertices[0].h2.Cz.shape[0]  # type: ignore[union-attr]
        Z = cp.Variable((nz, nz), symmetric=True, name="Z")
    for i, v in enumerate(vertices):
        add_bounded_real(prob, v, g, f"vertex {i}", scaling if with_h2 else None)
        if Z is not None:
            add_h2(prob, v, Z, f"vertex {i}")
        add_pole_region(prob, v, alpha, cone_deg, f"vertex {i}")
    if gamma is not None or gain_bound is not None:
        msq = add_control_size(prob, gain_bound)
        if gamma is not None:
            objective = cp.trace(Z) if Z is not None else msq
    return prob, objective, g, Z


def h2_lmis(
    vertices: list[Vertex],
    gamma2: float | None,
    alpha: float | None,
    cone_deg: float | None,
    gain_bound: float | None,
) -> tuple[LmiProblem, cp.Expression, cp.Variable]:
    """LMIs of the H2 design: returns (problem, objective, Z)."""
    prob = new_problem(vertices)
    nz = vertices[0].h2.Cz.shape[0]  # type: ignore[union-attr]
    Z = cp.Variable((nz, nz), symmetric=True, name="Z")
    for i, v in enumerate(vertices):
        add_h2(prob, v, Z, f"vertex {i}")
        add_pole_region(prob, v, alpha, cone_deg, f"vertex {i}")
    objective: cp.Expression = cp.trace(Z)
    if gamma2 is not None or gain_bound is not None:
        msq = add_control_size(prob, gain_bound)
        if gamma2 is not None:
            objective = msq
            prob.constraints.append(cp.trace(Z) <= gamma2**2)
    return prob, objective, Z
