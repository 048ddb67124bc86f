"""LMI problems assembled straight into Clarabel's conic form (used by `controller.synthesis`).

An `LmiProblem` holds matrix variables (symmetric, full, scalar) in one vector y and affine
matrix expressions `Affine` of them; ``negative(F)`` asks F <= -eps I (a strict LMI with a
margin scaled to the data), ``psd(F)`` asks F >= 0.  `solve` hands Clarabel

    minimise c^T y   subject to   b - A y in K,  K = product of PSD triangle and >= 0 cones,

with every PSD block in Clarabel's vectorisation (upper triangle by columns, off-diagonals
times sqrt 2).  The matrices are built with sparse Kronecker products in NumPy/SciPy, so a
problem of the saucer's size (8 vertices, 9 states) is assembled in milliseconds: there is no
modelling-layer compilation, and a search over a level or a slack scale re-assembles and
re-solves in the same time as the first solve.  Every constraint is kept so that
`check_lmis` can re-evaluate it at the returned point, independently of the solver.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import clarabel
import numpy as np
import scipy.sparse as sp

from controller._validation import Matrix
from controller.exceptions import InfeasibleError, SolverInaccurateError

#: Margin of the LMIs, F <= -margin I (strict) and F >= margin I, relative to the largest
#: constant entry of F (at least 1).
LMI_MARGIN = 1e-7

#: Clarabel statuses mapped to the names cvxpy uses for them (what results and reports show).
STATUS_NAMES = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
    "NumericalError": "solver_error",
    "InsufficientProgress": "solver_error",
}
OPTIMAL, OPTIMAL_INACCURATE = "optimal", "optimal_inaccurate"

#: Clarabel settings of every solve (its defaults otherwise).  One thread: the machines this
#: runs on are shared, and the KKT systems here are too small to gain from more.  Without
#: dynamic regularisation: with it the saucer's mixed design stalled at a dual residual of
#: 1e-7 (status AlmostSolved); the static regularisation stays on.  Without iterative
#: refinement of the KKT solves: with the dense blocks of the PSD cones each refinement step
#: costs a product with the whole KKT matrix, a third of every iteration on the saucer's
#: 8-vertex design, and it changed neither the iterations nor the optimum there (10 digits).
#: Some problems whose optimum is not attained (minimal gamma with unbounded gains) need
#: dynamic regularisation and refinement: `FALLBACK_SETTINGS`, Clarabel's defaults.
SOLVER_SETTINGS: dict[str, object] = {"max_threads": 1, "dynamic_regularization_enable": False,
                                      "iterative_refinement_enable": False}
#: The second try when the first does not end optimal with every LMI holding.
FALLBACK_SETTINGS: dict[str, object] = {"max_threads": 1}
INFEASIBLE = ("infeasible", "infeasible_inaccurate")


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


# --------------------------------------------------------------------------------------------
# Affine matrix expressions
# --------------------------------------------------------------------------------------------


class Affine:
    """A matrix expression ``C + sum_b T_b . y_b`` of shape (rows, cols).

    ``terms`` maps a variable block (its index in the problem) to a dense coefficient tensor
    of shape (rows, cols, size of the block); ``const`` is the constant matrix.  Every block is
    small (one Lyapunov matrix, the gain, a scalar), so products with constant matrices are
    dense `einsum` calls on small tensors.
    """

    __slots__ = ("terms", "const")
    __array_ufunc__ = None  # ndarray @ Affine and ndarray + Affine defer to Affine

    def __init__(self, terms: dict[int, np.ndarray], const: np.ndarray) -> None:
        self.terms, self.const = terms, const

    @property
    def shape(self) -> tuple[int, int]:
        return self.const.shape  # type: ignore[return-value]

    @staticmethod
    def constant(value: np.ndarray | float) -> Affine:
        return Affine({}, np.atleast_2d(np.asarray(value, dtype=float)).copy())

    def __add__(self, other: Affine | np.ndarray | float) -> Affine:
        if not isinstance(other, Affine):
            other = Affine.constant(np.broadcast_to(np.asarray(other, float), self.shape))
        if other.shape != self.shape:
            raise ValueError(f"shape mismatch {self.shape} + {other.shape}")
        terms = dict(self.terms)
        for k, t in other.terms.items():
            terms[k] = terms[k] + t if k in terms else t
        return Affine(terms, self.const + other.const)

    __radd__ = __add__

    def __neg__(self) -> Affine:
        return Affine({k: -t for k, t in self.terms.items()}, -self.const)

    def __sub__(self, other: Affine | np.ndarray | float) -> Affine:
        return self + (-other if isinstance(other, Affine) else -np.asarray(other, float))

    def __rsub__(self, other: np.ndarray | float) -> Affine:
        return (-self) + other

    def __mul__(self, k: float) -> Affine:
        k = float(k)
        return Affine({b: k * t for b, t in self.terms.items()}, k * self.const)

    __rmul__ = __mul__

    def __rmatmul__(self, M: np.ndarray) -> Affine:
        """Constant M (p, rows) times the expression."""
        M = np.atleast_2d(np.asarray(M, dtype=float))
        return Affine({b: np.einsum("pr,rck->pck", M, t) for b, t in self.terms.items()},
                      M @ self.const)

    def __matmul__(self, M: np.ndarray) -> Affine:
        """The expression times a constant M (cols, q)."""
        M = np.atleast_2d(np.asarray(M, dtype=float))
        return Affine({b: np.einsum("rck,cq->rqk", t, M) for b, t in self.terms.items()},
                      self.const @ M)

    @property
    def T(self) -> Affine:
        return Affine({b: t.transpose(1, 0, 2) for b, t in self.terms.items()},
                      self.const.T.copy())

    def he(self) -> Affine:
        """self + self^T."""
        return self + self.T

    def times_identity(self, k: int) -> Affine:
        """A 1 x 1 expression times the k x k identity."""
        if self.shape != (1, 1):
            raise ValueError("times_identity needs a scalar expression")
        eye = np.eye(k)[:, :, None]
        return Affine({b: eye * t[0, 0][None, None, :] for b, t in self.terms.items()},
                      self.const[0, 0] * np.eye(k))

    def trace(self) -> Affine:
        return Affine({b: np.trace(t)[None, None, :] for b, t in self.terms.items()},
                      np.array([[np.trace(self.const)]]))

    def value(self, y: np.ndarray, blocks: list[np.ndarray]) -> np.ndarray:
        out = self.const.copy()
        for b, t in self.terms.items():
            out += t @ y[blocks[b]]
        return out


def bmat(blocks: list[list[Affine | np.ndarray | float | None]]) -> Affine:
    """Block matrix of affine expressions and constants (None or 0: a zero block)."""
    heights: list[int | None] = [None] * len(blocks)
    widths: list[int | None] = [None] * len(blocks[0])
    for i, row in enumerate(blocks):
        for j, b in enumerate(row):
            if isinstance(b, Affine) or (isinstance(b, np.ndarray) and b.ndim == 2):
                heights[i], widths[j] = b.shape
    if None in heights or None in widths:
        raise ValueError("every block row and column needs one block of known shape")
    r0 = np.cumsum([0, *heights])
    c0 = np.cumsum([0, *widths])
    const = np.zeros((int(r0[-1]), int(c0[-1])))
    sizes: dict[int, int] = {}
    for row in blocks:
        for b in row:
            if isinstance(b, Affine):
                for k, t in b.terms.items():
                    sizes[k] = t.shape[2]
    terms = {k: np.zeros((const.shape[0], const.shape[1], n)) for k, n in sizes.items()}
    for i, row in enumerate(blocks):
        for j, b in enumerate(row):
            if b is None or (not isinstance(b, Affine | np.ndarray) and b == 0):
                continue
            rs, cs = slice(r0[i], r0[i + 1]), slice(c0[j], c0[j + 1])
            shape = (heights[i], widths[j])
            if b.shape != shape:  # type: ignore[union-attr]
                raise ValueError(f"block ({i}, {j}) has shape {b.shape}, expected {shape}")
            if isinstance(b, Affine):
                const[rs, cs] += b.const
                for k, t in b.terms.items():
                    terms[k][rs, cs] += t
            else:
                const[rs, cs] += b
    return Affine(terms, const)


def _svec_index(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j) with i <= j in Clarabel's order (upper triangle by columns) and the weights."""
    i, j = np.triu_indices(n)
    order = np.lexsort((i, j))
    i, j = i[order], j[order]
    return i, j, np.where(i == j, 1.0, math.sqrt(2.0))


# --------------------------------------------------------------------------------------------
# The problem
# --------------------------------------------------------------------------------------------


@dataclass
class Solution:
    """What Clarabel returned, in the problem's terms."""

    status: str
    raw_status: str
    y: np.ndarray
    objective: float
    wall_time: float
    solver_time: float
    iterations: int


@dataclass
class LmiProblem:
    """Variables and LMIs of one design; `solve` assembles and calls Clarabel."""

    eps: float = LMI_MARGIN
    nvar: int = 0
    blocks: list[np.ndarray] = field(default_factory=list)
    names: dict[str, Affine] = field(default_factory=dict)
    negative: list[tuple[str, Affine]] = field(default_factory=list)
    positive: list[tuple[str, Affine]] = field(default_factory=list)
    nonneg: list[tuple[str, Affine]] = field(default_factory=list)

    def _new(self, count: int) -> int:
        self.blocks.append(np.arange(self.nvar, self.nvar + count))
        self.nvar += count
        return len(self.blocks) - 1

    def sym(self, n: int, name: str) -> Affine:
        """A symmetric n x n matrix variable."""
        iu = np.triu_indices(n)
        k = self._new(iu[0].size)
        t = np.zeros((n, n, iu[0].size))
        t[iu[0], iu[1], np.arange(iu[0].size)] = 1.0
        t[iu[1], iu[0], np.arange(iu[0].size)] = 1.0
        out = Affine({k: t}, np.zeros((n, n)))
        self.names[name] = out
        return out

    def full(self, r: int, c: int, name: str) -> Affine:
        """A full r x c matrix variable."""
        k = self._new(r * c)
        out = Affine({k: np.eye(r * c).reshape(r, c, r * c)}, np.zeros((r, c)))
        self.names[name] = out
        return out

    def scalar(self, name: str, nonneg: bool = True) -> Affine:
        """A scalar variable (a 1 x 1 expression), by default constrained >= 0."""
        out = self.full(1, 1, name)
        if nonneg:
            self.nonneg.append((f"{name} >= 0", out))
        return out

    def bmat(self, blocks: list[list[Affine | np.ndarray | float | None]]) -> Affine:
        return bmat(blocks)

    def strictly_negative(self, name: str, F: Affine) -> None:
        """F < 0, imposed as F <= -eps I."""
        self.negative.append((name, F))

    def psd(self, name: str, F: Affine) -> None:
        """F >= 0, imposed as F >= eps I (so that the a-posteriori check holds exactly)."""
        self.positive.append((name, F))

    def at_most(self, name: str, lhs: Affine, rhs: Affine | float) -> None:
        """Scalar lhs <= rhs (imposed with the margin eps)."""
        self.nonneg.append((name, (rhs - lhs) if isinstance(rhs, Affine) else (-lhs + rhs)))

    def value(self, expr: Affine | str, y: np.ndarray) -> np.ndarray:
        e = self.names[expr] if isinstance(expr, str) else expr
        return e.value(y, self.blocks)

    # ----------------------------------------------------------------------------------------

    def _rows(self, F: Affine, row0: int, weights_i, weights_j, w, rows, cols, vals):
        """Scatter the svec of F's linear part into COO lists; return its constant svec."""
        for b, t in F.terms.items():
            coef = 0.5 * w[:, None] * (t[weights_i, weights_j] + t[weights_j, weights_i])
            r, c = np.nonzero(coef)
            rows.append(row0 + r)
            cols.append(self.blocks[b][c])
            vals.append(coef[r, c])
        return 0.5 * w * (F.const[weights_i, weights_j] + F.const[weights_j, weights_i])

    def assemble(self, objective: Affine | None) -> tuple:
        """Clarabel's (P, q, A, b, cones) for minimising `objective`: b - A y in K."""
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        bs: list[np.ndarray] = []
        cones = []
        row0 = 0
        if self.nonneg:
            one = np.array([0]), np.array([0]), np.array([1.0])
            for _, e in self.nonneg:  # e >= 0:  b - A y = e  ->  A = -L, b = c
                lr, lc, lv = [], [], []
                c = self._rows(e, row0, *one, lr, lc, lv)
                rows += lr
                cols += lc
                vals += [-v for v in lv]
                bs.append(c - self.eps)
                row0 += 1
            cones.append(clarabel.NonnegativeConeT(len(self.nonneg)))
        for sign, group in ((-1.0, self.negative), (1.0, self.positive)):
            for _, F in group:
                k = F.shape[0]
                i, j, w = _svec_index(k)
                lr, lc, lv = [], [], []
                c = self._rows(F, row0, i, j, w, lr, lc, lv)
                rows += lr
                cols += lc
                eps = self.eps * max(1.0, float(np.max(np.abs(F.const))))
                if sign < 0:  # -F - eps I in PSD: A = L, b = -c - eps svec(I)
                    vals += lv
                    bs.append(-c - eps * (i == j))
                else:  # F - eps I in PSD: A = -L, b = c - eps svec(I)
                    vals += [-v for v in lv]
                    bs.append(c - eps * (i == j))
                cones.append(clarabel.PSDTriangleConeT(k))
                row0 += i.size
        A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(row0, self.nvar))
        b = np.concatenate(bs)
        q = np.zeros(self.nvar)
        if objective is not None:
            for blk, t in objective.terms.items():
                q[self.blocks[blk]] += t[0, 0]
        return sp.csc_matrix((self.nvar, self.nvar)), q, A, b, cones

    def solve(self, objective: Affine | None, *, settings: dict | None = None) -> Solution:
        """Assemble and solve; the status in cvxpy's names (see `STATUS_NAMES`).

        Clarabel runs with `SOLVER_SETTINGS`; when that does not end ``optimal`` with every
        LMI holding at the returned point, once more with `FALLBACK_SETTINGS`, and the better
        of the two is returned (``optimal`` and holding first, then ``optimal`` at all).
        """
        start = time.perf_counter()
        P, q, A, b, cones = self.assemble(objective)
        tried: list[tuple[bool, bool, Solution]] = []
        for base in (SOLVER_SETTINGS, FALLBACK_SETTINGS):
            opts = clarabel.DefaultSettings()
            opts.verbose = False
            opts.max_iter = 200
            for key, val in {**base, **(settings or {})}.items():
                setattr(opts, key, val)
            sol = clarabel.DefaultSolver(P, q, A, b, cones, opts).solve()
            raw = str(sol.status)
            status = STATUS_NAMES.get(raw, "solver_error")
            y = np.asarray(sol.x, dtype=float)
            obj = float(q @ y) + (float(objective.const[0, 0]) if objective is not None
                                  else 0.0)
            holds = status in (OPTIMAL, OPTIMAL_INACCURATE) and all(
                top <= 1e-8 * scale for _, top, scale in self.violations(y))
            done = Solution(status, raw, y, obj, 0.0, float(sol.solve_time),
                            int(sol.iterations))
            tried.append((status == OPTIMAL and holds, status == OPTIMAL, done))
            if (status == OPTIMAL and holds) or status in INFEASIBLE or settings is not None:
                break
        best = max(tried, key=lambda t: (t[0], t[1]))[2]
        best.wall_time = time.perf_counter() - start
        best.solver_time = sum(t[2].solver_time for t in tried)
        return best

    def violations(self, y: np.ndarray) -> list[tuple[str, float, float]]:
        """(name, violation, scale) of every constraint at y: the largest eigenvalue of each
        'negative' LMI, of minus each 'positive' LMI, and minus each scalar inequality."""
        out = []
        for sign, group in ((1.0, self.negative), (-1.0, self.positive)):
            for name, F in group:
                val = self.value(F, y)
                val = sign * (val + val.T) / 2.0
                out.append((name, float(np.linalg.eigvalsh(val)[-1]),
                            max(1.0, float(np.max(np.abs(val))))))
        for name, e in self.nonneg:
            v = float(self.value(e, y)[0, 0])
            out.append((name, -v, max(1.0, abs(v))))
        return out


def check_lmis(prob: LmiProblem, y: np.ndarray, context: str, rtol: float = 1e-8) -> None:
    """Re-evaluate every LMI at the returned point; each must hold (strict ones strictly)."""
    for name, top, scale in prob.violations(y):
        if top > rtol * scale:
            raise SolverInaccurateError(
                f"{context}: the {name} is violated at the returned point "
                f"(largest eigenvalue {top:.3e}, should be <= 0)"
            )


def solve_lmis(
    prob: LmiProblem,
    objective: Affine | None,
    context: str,
    *,
    level: tuple[str, float] | None = None,
    diagnose: Callable[[], float | None] | None = None,
    unconstrained: Callable[[], float | None] | None = None,
) -> Solution:
    """Solve; map infeasible/failed statuses to exceptions; return the solution.

    For a fixed level (``level = (name, value)``) an infeasible or failed solve is diagnosed by
    `diagnose`, which minimises the level under the same constraints: the message then says
    whether the requested value is below the achievable one.  When a level minimisation fails,
    `unconstrained` (the same problem without pole region and gain bound) hints at the cause.
    """
    sol = prob.solve(objective)
    status = sol.status
    infeasible = status in INFEASIBLE
    failure = None
    if not infeasible and status not in (OPTIMAL, OPTIMAL_INACCURATE):
        failure = f"Clarabel returned status {sol.raw_status} after {sol.iterations} iterations"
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
    return sol


def minimal_level(build: Callable[[], tuple[LmiProblem, Affine]]) -> float | None:
    """Solve a level-minimisation problem; its optimal value, or None if it fails."""
    prob, level = build()
    sol = prob.solve(level)
    if sol.status not in (OPTIMAL, OPTIMAL_INACCURATE):
        return None
    return float(prob.value(level, sol.y)[0, 0])


# --------------------------------------------------------------------------------------------
# The design LMIs, in both Lyapunov forms
# --------------------------------------------------------------------------------------------

COMMON, VERTEX = "common", "vertex"


@dataclass
class Design:
    """The variables of a state-feedback design: the gain's pair (Y, W), K = W Y^-1.

    ``lyapunov="common"``: Y = X, one symmetric Lyapunov matrix for every vertex and every
    objective (the paper's eq. 30).  ``lyapunov="vertex"``: Y = G, a symmetric slack G > 0
    shared by all constraints (the pole region and gain bound use it as their Lyapunov
    matrix), and each performance constraint at each vertex gets its own Lyapunov matrix X_i,
    tied to G only through the extended ("dilated") LMIs of `lyapunov_lmi` with slack scale
    `slack` (s) and the re-centring matrices `recentre`.
    """

    prob: LmiProblem
    lyapunov: str
    slack: float
    n: int
    m: int
    Y: Affine
    W: Affine
    recentre: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    tx: np.ndarray | None = None  # state scaling x = Tx x~ (ones when None)
    su: np.ndarray | None = None  # input scaling u = Su u~

    def __post_init__(self) -> None:
        self.tx = np.ones(self.n) if self.tx is None else np.asarray(self.tx, float)
        self.su = np.ones(self.m) if self.su is None else np.asarray(self.su, float)

    def lyapunov_matrix(self, name: str) -> Affine:
        """The Lyapunov matrix of one constraint: the common X, or a new X_i > 0."""
        if self.lyapunov == COMMON:
            return self.Y
        X = self.prob.sym(self.n, name)
        self.prob.strictly_negative(f"{name} > 0", -X)
        return X

    def closed(self, v: Vertex, C: np.ndarray | None = None, D: np.ndarray | None = None
               ) -> Affine:
        """A Y + B2 W (state) or C Y + D W (output): the closed loop times Y."""
        if C is None:
            return v.A @ self.Y + v.B2 @ self.W
        return C @ self.Y + D @ self.W

    def lyapunov_lmi(self, name: str, Q: Affine | np.ndarray, UY: Affine, V: np.ndarray,
                     X: Affine, group: str, tag: str) -> None:
        """Impose Q + He(U X V^T) < 0, U the closed-loop data, given UY = U Y.

        Common form: UY = U X and the LMI itself.  Vertex form (the extended LMI of
        Apkarian, Tuan and Bernussou 2001; Pipeleers, Demeulenaere, Swevers, Vandenberghe
        2009), with the constraint's own slack G_j = G T_j (T_j a constant, `recentre`)::

            [[Q + He(U G_j V^T),  V X - V G_j^T + eps U G_j],
             [(.)^T,              -eps (G_j + G_j^T)      ]]  < 0.

        Its projection with [I, U] is Q + He(U X V^T) < 0, so it implies the LMI; with
        G_j = X it holds for a small eps whenever the LMI holds, so the vertex form is never
        more conservative for a suitable eps and T_j.  U G_j = U G T_j is linear in (G, W)
        because K G T_j = W T_j.
        """
        p = self.prob
        if self.lyapunov == COMMON:
            UV = UY @ V.T
            p.strictly_negative(name, UV + UV.T + Q)
            return
        T = self.recentre.get((group, tag))
        Yj = self.Y if T is None else self.Y @ T
        UYj = UY if T is None else UY @ T
        UV = UYj @ V.T
        eps = self.slack
        right = V @ X - V @ Yj.T + eps * UYj
        p.strictly_negative(name, p.bmat([[UV + UV.T + Q, right], [right.T, -eps * Yj.he()]]))

    def output_lmi(self, name: str, Z: Affine, CY: Affine, X: Affine, group: str,
                   tag: str) -> None:
        """Z > C X C^T for the closed-loop output map C (CY = C Y).

        Common: [[Z, C X], [X C^T, X]] >= 0.  Vertex: [[Z, C G_j], [G_j^T C^T, G_j + G_j^T - X]]
        >= 0 (since G_j + G_j^T - X <= G_j^T X^-1 G_j)."""
        if self.lyapunov == COMMON:
            self.prob.psd(name, self.prob.bmat([[Z, CY], [CY.T, self.Y]]))
            return
        T = self.recentre.get((group, tag))
        Yj = self.Y if T is None else self.Y @ T
        CYj = CY if T is None else CY @ T
        self.prob.psd(name, self.prob.bmat([[Z, CYj], [CYj.T, Yj.he() - X]]))

    def effort(self, X: Affine) -> Affine:
        """m with K X K^T <= m I for the gain and X in the original units (the control over
        the Lyapunov ellipsoid of X), written after the congruence diag(Tx^-1, Su^-1):
        [[X~, W~^T], [W~, m Su^-2]] >= 0 (vertex form: G~ + G~^T - X~ for X~)."""
        m = self.prob.scalar("m")
        low = self.Y if self.lyapunov == COMMON else self.Y.he() - X
        self.prob.psd("control-size LMI", self.prob.bmat(
            [[low, self.W.T], [self.W, m.times_identity(self.m) @ np.diag(self.su ** -2.0)]]))
        return m

    def gain_bound(self, k: float) -> None:
        """||K||_2 <= k for the gain in the original units, K = Su K~ Tx^-1: in the original
        units [[X, W^T], [W, k^2 s I]] >= 0 and X >= s I (common), or
        [[G + G^T - s I, W^T], [W, k^2 s I]] >= 0 (vertex; G + G^T - s I <= G^T G / s),
        written after the congruence diag(Tx^-1, Su^-1) with s = tau sigma, tau = min Tx^2,
        so that every coefficient stays of order one."""
        p = self.prob
        sigma = p.scalar("s")
        tau = float(np.min(self.tx)) ** 2
        sX = sigma.times_identity(self.n) @ np.diag(tau * self.tx ** -2.0)
        sU = sigma.times_identity(self.m) @ np.diag((k * k) * tau * self.su ** -2.0)
        if self.lyapunov == COMMON:
            p.psd("X >= s I", self.Y - sX)
            low = self.Y
        else:
            low = self.Y.he() - sX
        p.psd("gain-bound LMI", p.bmat([[low, self.W.T], [self.W, sU]]))


def new_design(vertices: list[Vertex], lyapunov: str, slack: float,
               recentre: dict[tuple[str, str], np.ndarray] | None = None,
               scaling: tuple[np.ndarray, np.ndarray] | None = None) -> Design:
    n, m = vertices[0].B2.shape
    prob = LmiProblem(eps=LMI_MARGIN)
    if lyapunov == COMMON:
        Y = prob.sym(n, "X")
        prob.strictly_negative("X > 0", -Y)
    else:
        Y = prob.sym(n, "G")  # symmetric, so that it is a Lyapunov matrix for the region
        prob.strictly_negative("G > 0", -Y)
    W = prob.full(m, n, "W")
    tx, su = scaling if scaling is not None else (None, None)
    return Design(prob, lyapunov, slack, n, m, Y, W, dict(recentre or {}), tx, su)


def add_bounded_real(d: Design, v: Vertex, beta: float, g2: Affine | float, tag: str,
                     X: Affine) -> None:
    """Bounded real lemma ||T||inf < gamma in the form with blocks -beta I (disturbance) and
    -(gamma^2 / beta) I (output), the disturbance block eliminated by a Schur complement
    (``g2`` = gamma^2 / beta, a number or an expression)::

        [[He(A X + B2 W) + Bw Bw^T / beta,  (Cz X + Dzu W)^T + Bw Dzw^T / beta],
         [(.)^T,   Dzw Dzw^T / beta - g2 I]] < 0.
    """
    ch = v.hinf
    assert ch is not None
    n = d.n
    nz = ch.Cz.shape[0]
    p = d.prob
    g2I = g2.times_identity(nz) if isinstance(g2, Affine) else float(g2) * np.eye(nz)
    Q = p.bmat([[ch.Bw @ ch.Bw.T / beta, ch.Bw @ ch.Dzw.T / beta],
                [ch.Dzw @ ch.Bw.T / beta, ch.Dzw @ ch.Dzw.T / beta - g2I]])
    UY = p.bmat([[d.closed(v)], [d.closed(v, ch.Cz, ch.Dzu)]])
    V = np.vstack([np.eye(n), np.zeros((nz, n))])
    d.lyapunov_lmi(f"bounded-real LMI ({tag})", Q, UY, V, X, "hinf", tag)


def add_h2(d: Design, v: Vertex, tag: str, X: Affine) -> Affine:
    """A X + X A^T + Bw Bw^T < 0 and the output bound; returns an upper bound on ||T||_2^2.

    The output rows with no input term (Dzu row zero) contribute trace(C_x X C_x^T), linear in
    X; the others go through Z > (C Y + D W) Y^-1 (.)^T (common) or its extended form, so the
    LMI is only as large as those rows plus n.
    """
    ch = v.h2
    assert ch is not None
    n = d.n
    p = d.prob
    UY = d.closed(v)
    d.lyapunov_lmi(f"H2 Lyapunov LMI ({tag})", ch.Bw @ ch.Bw.T, UY, np.eye(n), X, "h2", tag)
    lin = ~np.any(ch.Dzu != 0.0, axis=1) if ch.Dzu.size else np.ones(ch.Cz.shape[0], bool)
    Cx = ch.Cz[lin]
    bound = (Cx.T @ Cx) @ X
    bound = bound.trace()
    if np.any(~lin):
        nz = int(np.sum(~lin))
        Z = p.sym(nz, f"Z ({tag})")
        d.output_lmi(f"H2 output LMI ({tag})", Z, d.closed(v, ch.Cz[~lin], ch.Dzu[~lin]), X,
                     "h2", tag)
        bound = bound + Z.trace()
    return bound


def add_pole_region(d: Design, v: Vertex, alpha: float | None, cone_deg: float | None,
                    tag: str) -> None:
    """Chilali-Gahinet regions on the gain's matrix Y (X, or the symmetric slack G > 0 of the
    vertex form): He((A + B2 K + alpha I) Y) < 0 puts the poles left of -alpha, and
    [[s He(M), c (M - M^T)], [c (M^T - M), s He(M)]] < 0, M = (A + B2 K) Y, in the sector of
    half-angle t = cone_deg (s = sin t, c = cos t)."""
    p = d.prob
    M = d.closed(v)
    if alpha is not None:
        p.strictly_negative(f"alpha-stability LMI ({tag})", (M + alpha * d.Y).he())
    if cone_deg is not None:
        t = math.radians(cone_deg)
        s, c = math.sin(t), math.cos(t)
        p.strictly_negative(f"damping-cone LMI ({tag})",
                            p.bmat([[s * M.he(), c * (M - M.T)], [c * (M.T - M), s * M.he()]]))


def design_lmis(
    vertices: list[Vertex],
    kind: str,
    *,
    gamma: float | None = None,
    gamma2: float | None = None,
    hinf_scaling: float | None = None,
    alpha: float | None = None,
    cone_deg: float | None = None,
    gain_bound: float | None = None,
    lyapunov: str = COMMON,
    slack: float = 1.0,
    recentre: dict[tuple[str, str], np.ndarray] | None = None,
    scaling: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[Design, Affine | None, dict[str, Affine]]:
    """The LMIs of one design: (design, objective, named expressions).

    kind ``"hinf"``: bounded real lemma (beta = 1); gamma None minimises gamma^2 (named
    ``"level"``), a fixed gamma minimises the control size m.  ``"h2"``: minimise the H2
    bound t^2 >= the H2 bound at every vertex (``"level"`` = t^2), or with gamma2 fixed
    minimise m.  ``"mixed"``: bounded real lemma with -beta I, -(gamma^2/beta) I and the H2
    LMIs; minimise t^2 (``"h2"``); gamma None minimises gamma^2 instead (for diagnosis).
    """
    d = new_design(vertices, lyapunov, slack, recentre, scaling)
    p = d.prob
    named: dict[str, Affine] = {}
    objective: Affine | None = None
    level: Affine | None = None
    X_first: Affine | None = None
    if kind in ("hinf", "mixed"):
        beta = 1.0 if (kind == "hinf" or hinf_scaling is None) else float(hinf_scaling)
        level = p.scalar("gamma_sq") if gamma is None else None
        g2 = (1.0 / beta) * level if level is not None else float(gamma) ** 2 / beta
        for i, v in enumerate(vertices):
            X = d.lyapunov_matrix(f"X_inf ({i})")
            X_first = X if X_first is None else X_first
            add_bounded_real(d, v, beta, g2, f"vertex {i}", X)
        objective = level
    if kind in ("h2", "mixed"):
        t = p.scalar("h2_sq")
        for i, v in enumerate(vertices):
            X2 = d.lyapunov_matrix(f"X_2 ({i})")
            X_first = X2 if X_first is None else X_first
            p.at_most(f"H2 bound ({i})", add_h2(d, v, f"vertex {i}", X2), t)
        named["h2"] = t
        if kind == "h2":
            level = t
            if gamma2 is not None:
                p.at_most("H2 bound <= gamma2^2", t, float(gamma2) ** 2)
        if not (kind == "mixed" and gamma is None):
            objective = t
    for i, v in enumerate(vertices):
        add_pole_region(d, v, alpha, cone_deg, f"vertex {i}")
    if gain_bound is not None:
        d.gain_bound(float(gain_bound))
    if (kind == "hinf" and gamma is not None) or (kind == "h2" and gamma2 is not None):
        objective = d.effort(X_first)  # type: ignore[arg-type]
    if level is not None:
        named["level"] = level
    return d, objective, named
