"""The cvxpy routes: the QP as a cvxpy problem with Parameters, compiled once.

``cvxpy-clarabel``, ``cvxpy-osqp``, ``cvxpy-scs``: :class:`CvxpyStepSolver` builds the
problem once with cvxpy Parameters (DPP), cvxpy compiles it on its first solve, and each
later call only updates the parameter values; compiled problems are cached per (problem
structure, backend), so the planner reuses one step after step. The ``cvxpy-rebuild-*``
names rebuild the cvxpy problem at every call: a baseline for the benchmark only.

cvxpy is imported here only, when a cvxpy route is used (:mod:`dexqp.solvers` imports
this module on the first such call).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from dexqp.solvers.registry import CVXPY_SOLVERS
from dexqp.solvers.tolerances import Tolerance, backend_options


def cost_factor(P) -> tuple[np.ndarray, bool]:
    """A factor F with ``F^T F = P`` and whether it is diagonal.

    Diagonal P: ``F = diag(sqrt(max(P_ii, 0)))``; otherwise from ``P = V diag(w) V^T``,
    ``F = diag(sqrt(max(w, 0))) V^T`` (negative rounding-level eigenvalues clipped).
    """
    P = P.toarray() if sp.issparse(P) else np.asarray(P, dtype=float)
    d = np.diagonal(P)
    if np.count_nonzero(P) == np.count_nonzero(d):
        return np.diag(np.sqrt(np.maximum(d, 0.0))), True
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    return np.sqrt(np.maximum(w, 0.0))[:, None] * V.T, False


class CvxpyStepSolver:
    """One parametrised cvxpy problem for a fixed structure, re-solved with new data.

        min_x  1/2 |F x|^2 + q^T x
        s.t.   G_r x <= h_r          (r: rows with finite h)
               x_i >= lb_i  (i in I_lo),    x_i <= ub_i  (i in I_hi)
               A x = b

    F, q, G, h, A, b and the finite bounds are cvxpy Parameters; the index sets I_lo, I_hi of
    finite bounds and the rows r are fixed by the structure (they are the cache key with
    the shapes), so the problem is DPP and cvxpy compiles it once, on the first solve.
    A diagonal F becomes a vector parameter f with ``|f * x|^2`` (n entries instead of n^2,
    so less to apply per solve).

    Args:
        n: number of variables; m: rows of F (ignored for a diagonal F).
        n_rows: rows of G kept (those with finite h).
        lo, hi: indices of the finite lower and upper bounds.
        backend: "clarabel", "osqp" or "scs".
        diagonal: F is diagonal.
        n_eq: rows of A.
    """

    def __init__(self, n, m, n_rows, lo, hi, backend: str, diagonal: bool, n_eq: int = 0):
        import cvxpy as cp

        self.backend = backend
        self.diagonal = diagonal
        self.lo, self.hi = np.asarray(lo, dtype=int), np.asarray(hi, dtype=int)
        self.x = cp.Variable(n)
        self.F = cp.Parameter(n) if diagonal else cp.Parameter((m, n))
        self.q = cp.Parameter(n)
        cost = cp.multiply(self.F, self.x) if diagonal else self.F @ self.x
        objective = 0.5 * cp.sum_squares(cost) + self.q @ self.x
        constraints = []
        self.G = self.h = self.A = self.b = None
        self.rows_c = self.lo_c = self.hi_c = self.eq_c = None  # the constraints (duals)
        if n_rows:
            self.G, self.h = cp.Parameter((n_rows, n)), cp.Parameter(n_rows)
            self.rows_c = self.G @ self.x <= self.h
            constraints.append(self.rows_c)
        self.lb = self.ub = None
        if self.lo.size:
            self.lb = cp.Parameter(self.lo.size)
            self.lo_c = self.x[self.lo] >= self.lb
            constraints.append(self.lo_c)
        if self.hi.size:
            self.ub = cp.Parameter(self.hi.size)
            self.hi_c = self.x[self.hi] <= self.ub
            constraints.append(self.hi_c)
        if n_eq:
            self.A, self.b = cp.Parameter((n_eq, n)), cp.Parameter(n_eq)
            self.eq_c = self.A @ self.x == self.b
            constraints.append(self.eq_c)
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        assert self.problem.is_dpp()
        self.solves = 0

    def set_data(self, F, q, G, h, lb, ub, A=None, b=None) -> None:
        """Write the parameter values (F (m, n) or its diagonal (n,); G, h the kept rows)."""
        self.F.value = np.diagonal(F) if self.diagonal and np.ndim(F) == 2 else F
        self.q.value = q
        if self.G is not None:
            self.G.value = G
            self.h.value = h
        if self.lb is not None:
            self.lb.value = lb[self.lo]
        if self.ub is not None:
            self.ub.value = ub[self.hi]
        if self.A is not None:
            self.A.value = A
            self.b.value = b

    def solve(self, tol: float | Tolerance, initvals=None):
        """Solve with the current values; returns (x or None, status, iterations,
        backend time [s]).

        ``initvals`` is not used: cvxpy's ``warm_start`` starts the backend from the
        previous solve of this compiled problem (SCS and OSQP from its primal and dual
        answers, Clarabel by updating the previous solver's data), so a cached problem
        would carry one plan's last step into the next plan's answers (measured: the same
        QP 2 to 9 different answers after other solves). Each solve is a fresh backend
        run on the compiled problem (its compilation is what the cache keeps)."""
        del initvals
        opts = backend_options(self.backend, tol, route="cvxpy")
        self.problem.solve(solver=CVXPY_SOLVERS[self.backend], warm_start=False, **opts)
        self.solves += 1
        stats = self.problem.solver_stats
        iters = stats.num_iters if stats is not None else None
        backend_t = stats.solve_time if stats is not None else None
        return self.x.value, str(self.problem.status), iters, backend_t

    def duals(self, n: int) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None]:
        """(z on the kept rows, z_box (n,), y) in qpsolvers' signs: z >= 0, y free,
        ``z_box_i < 0`` at an active lower bound and ``> 0`` at an active upper bound."""

        def value(c):
            v = None if c is None else c.dual_value
            return None if v is None else np.asarray(v, dtype=float).reshape(-1)

        z_box = np.zeros(n)
        lo, hi = value(self.lo_c), value(self.hi_c)
        if lo is not None:
            z_box[self.lo] -= lo
        if hi is not None:
            z_box[self.hi] += hi
        return value(self.rows_c), z_box, value(self.eq_c)


#: compiled cvxpy problems per (backend, structure); bounded, oldest dropped first
_CVXPY_CACHE: dict[tuple, CvxpyStepSolver] = {}
CVXPY_CACHE_SIZE = 32


def cvxpy_step_solver(
    F, G, h, lb, ub, backend: str, diagonal: bool, n_eq: int = 0
) -> CvxpyStepSolver:
    """The cached :class:`CvxpyStepSolver` for this structure and backend (built once)."""
    n = F.shape[1]
    rows = np.flatnonzero(np.isfinite(h)) if G is not None else np.zeros(0, dtype=int)
    lo = np.flatnonzero(np.isfinite(lb)) if lb is not None else np.zeros(0, dtype=int)
    hi = np.flatnonzero(np.isfinite(ub)) if ub is not None else np.zeros(0, dtype=int)
    key = (backend, diagonal, F.shape, rows.tobytes(), lo.tobytes(), hi.tobytes(), n_eq)
    solver = _CVXPY_CACHE.get(key)
    if solver is None:
        if len(_CVXPY_CACHE) >= CVXPY_CACHE_SIZE:
            _CVXPY_CACHE.pop(next(iter(_CVXPY_CACHE)))
        solver = CvxpyStepSolver(n, F.shape[0], rows.size, lo, hi, backend, diagonal, n_eq)
        _CVXPY_CACHE[key] = solver
    return solver
