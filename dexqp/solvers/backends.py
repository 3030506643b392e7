"""QP backends behind one function: every solver qpsolvers finds installed, plus cvxpy.

Every backend answers the same problem

    min_x  1/2 x^T P x + q^T x     s.t.  G x <= h,   lb <= x <= ub          (P = F^T F)

through :func:`solve_qp`, which returns a :class:`QPResult` whatever the backend and
checks the answer: a backend that raises, reports a status other than solved, returns
no or a non-finite x, or violates the constraints by more than ``feasibility_tol``
raises :class:`dexqp.errors.SolverFailure` with a one-line reason.

Two routes:

* **qpsolvers** (names as qpsolvers spells them: ``clarabel``, ``osqp``, ``daqp``, ...):
  the matrices are handed over in the form the backend works in (scipy.sparse CSC for the
  sparse backends, dense arrays for the dense ones, see :data:`BACKEND_INFO`), so that
  qpsolvers never converts them (no ``SparseConversionWarning``); tolerances come from
  one value translated to each backend's own option names (:func:`solver_options`).
* **cvxpy** (``cvxpy-clarabel``, ``cvxpy-osqp``, ``cvxpy-scs``): :class:`CvxpyStepSolver`
  builds the problem once with cvxpy Parameters (DPP), is compiled on its first solve and
  re-solved each step by updating parameter values; compiled problems are cached per
  (problem structure, backend), so the planner reuses one step after step. The
  ``cvxpy-rebuild-*`` names rebuild the cvxpy problem at every call: a baseline for the
  benchmark only.

:func:`solve_with_policy` adds the failure policy (a named fallback backend), and
:func:`recording` lets a caller (``dexqp compare``) collect every result of a run.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import time
import warnings
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from dexqp.errors import SolverFailure, SolverNotFound

#: installable package per backend name (pip install "dexqp[backends]" installs the usual ones)
EXTRAS = {
    "clarabel": "clarabel",
    "osqp": "osqp",
    "proxqp": "proxsuite",
    "daqp": "daqp",
    "quadprog": "quadprog",
    "piqp": "piqp",
    "highs": "highspy",
    "scs": "scs",
    "ecos": "ecos",
    "cvxopt": "cvxopt",
    "gurobi": "gurobipy",
    "mosek": "mosek",
    "qpalm": "qpalm",
    "qpoases": "qpoases",
    "qpswift": "qpSWIFT",
    "hpipm": "hpipm",
    "jaxopt_osqp": "jaxopt",
    "kvxopt": "kvxopt",
    "nppro": "nppro",
    "sip": "sip",
    "pdhcg": "pdhcg",
    "copt": "coptpy",
    "pyqpmad": "pyqpmad",
    "qpax": "qpax",
}


@dataclass(frozen=True)
class BackendInfo:
    """What a backend is (``dexqp solvers`` and docs/backends.md show these).

    Attributes:
        name: qpsolvers' name.
        kind: family of the algorithm: "active set", "interior point", "ADMM",
            "augmented Lagrangian", ...
        method: one line on the algorithm (from the backend's documentation).
        matrices: "sparse" (scipy.sparse CSC is handed over), "dense" (numpy arrays) or
            "both" (either; dexqp hands over dense below :data:`DENSE_LIMIT` variables).
        warm_start: whether the backend uses a primal start given as ``initvals``.
        notes: caveats for the step QPs.
    """

    name: str
    kind: str
    method: str
    matrices: str
    warm_start: bool
    notes: str = ""


#: the backends dexqp knows (kinds from each solver's documentation; see docs/backends.md)
BACKEND_INFO = {
    "clarabel": BackendInfo(
        "clarabel",
        "interior point",
        "primal-dual interior point for conic programs with a quadratic objective "
        "(homogeneous embedding)",
        "sparse",
        False,
    ),
    "ecos": BackendInfo(
        "ecos",
        "interior point",
        "primal-dual interior point for second-order cone programs; qpsolvers rewrites "
        "the QP as an SOCP through a Cholesky factor of P",
        "dense",
        False,
        "needs P positive definite; infinite bounds are dropped by dexqp before the call",
    ),
    "piqp": BackendInfo(
        "piqp",
        "interior point",
        "proximal interior point (infeasible interior point + proximal method of multipliers)",
        "both",
        False,
    ),
    "cvxopt": BackendInfo(
        "cvxopt", "interior point", "primal-dual interior point (coneqp)", "dense", True
    ),
    "qpswift": BackendInfo(
        "qpswift", "interior point", "primal-dual interior point (embedded)", "sparse", False
    ),
    "hpipm": BackendInfo(
        "hpipm", "interior point", "interior point for structured (OCP) QPs", "dense", True
    ),
    "mosek": BackendInfo("mosek", "interior point", "conic interior point", "sparse", False),
    "gurobi": BackendInfo("gurobi", "interior point", "barrier (default for QP)", "sparse", False),
    "daqp": BackendInfo(
        "daqp",
        "active set",
        "dual active set with recursive LDL^T updates (embedded)",
        "dense",
        True,
        "needs P positive definite (the step QPs' small regularisation makes it so)",
    ),
    "quadprog": BackendInfo(
        "quadprog",
        "active set",
        "Goldfarb-Idnani dual active set for strictly convex QPs",
        "dense",
        False,
        "needs P positive definite",
    ),
    "qpoases": BackendInfo(
        "qpoases", "active set", "online (parametric) active set", "dense", False
    ),
    "pyqpmad": BackendInfo(
        "pyqpmad", "active set", "Goldfarb-Idnani dual active set (qpmad)", "dense", False
    ),
    "highs": BackendInfo(
        "highs",
        "active set",
        "HiGHS' QP solver: a primal active-set method (QUASS), run when the problem has a "
        "quadratic objective",
        "sparse",
        False,
        "qpsolvers' wrapper ignores warm starts",
    ),
    "proxqp": BackendInfo(
        "proxqp",
        "augmented Lagrangian",
        "primal-dual proximal augmented Lagrangian (ProxSuite)",
        "both",
        True,
    ),
    "qpalm": BackendInfo(
        "qpalm", "augmented Lagrangian", "proximal augmented Lagrangian", "sparse", True
    ),
    "osqp": BackendInfo(
        "osqp",
        "ADMM",
        "operator splitting (ADMM) with solution polishing",
        "sparse",
        True,
        "first-order: accurate answers need polishing (on) and many iterations",
    ),
    "scs": BackendInfo(
        "scs",
        "ADMM",
        "operator splitting (ADMM) on the homogeneous self-dual embedding of a conic program",
        "sparse",
        True,
        "first-order, no polishing: answers are accurate to about its eps only",
    ),
    "jaxopt_osqp": BackendInfo("jaxopt_osqp", "ADMM", "OSQP's ADMM in JAX", "dense", True),
    "pdhcg": BackendInfo(
        "pdhcg", "first order", "primal-dual hybrid conjugate gradient", "sparse", False
    ),
}

#: "both"-format backends get dense matrices up to this many variables (the step QPs are
#: 14 to ~200 variables: dense factorisations are faster there), sparse ones above
DENSE_LIMIT = 300

#: the tolerance asked of every backend (its feasibility and optimality/gap tolerances)
TOLERANCE = 1e-9

#: backend option names for (primal feasibility, dual feasibility, duality gap)
#: tolerances, set from one value; checked against each backend's settings
#: (osqp >= 1.0 spells polishing ``polishing``; ``raise_error`` silences its notice)
TOLERANCE_OPTIONS = {
    "clarabel": lambda tol: {"tol_feas": tol, "tol_gap_abs": tol, "tol_gap_rel": tol},
    "osqp": lambda tol: {
        "eps_abs": tol,
        "eps_rel": tol,
        "polishing": True,
        "max_iter": 20000,
        "raise_error": False,
    },
    "proxqp": lambda tol: {"eps_abs": tol, "eps_rel": 0.0},
    "piqp": lambda tol: {
        "eps_abs": tol,
        "eps_rel": tol,
        "eps_duality_gap_abs": tol,
        "eps_duality_gap_rel": tol,
    },
    "scs": lambda tol: {"eps_abs": tol, "eps_rel": tol, "max_iters": 100000},
    "ecos": lambda tol: {"feastol": tol, "abstol": tol, "reltol": tol},
    "daqp": lambda tol: {"primal_tol": tol},
    "highs": lambda tol: {
        "primal_feasibility_tolerance": tol,
        "dual_feasibility_tolerance": tol,
    },
}

#: cvxpy's solver name and the options (in the backend's own names, which cvxpy passes
#: on) per cvxpy route
CVXPY_SOLVERS = {"clarabel": "CLARABEL", "osqp": "OSQP", "scs": "SCS"}
CVXPY_TOLERANCE_OPTIONS = {
    "clarabel": TOLERANCE_OPTIONS["clarabel"],
    "osqp": lambda tol: {"eps_abs": tol, "eps_rel": tol, "polishing": True, "max_iter": 20000},
    "scs": TOLERANCE_OPTIONS["scs"],
}
CVXPY_PREFIX = "cvxpy-"
CVXPY_REBUILD_PREFIX = "cvxpy-rebuild-"


def solver_options(solver: str, tol: float = TOLERANCE) -> dict:
    """The options that ask qpsolvers backend ``solver`` for tolerance ``tol`` in its own
    names ({} for a backend without tolerance settings, e.g. quadprog)."""
    make = TOLERANCE_OPTIONS.get(solver)
    return make(tol) if make else {}


# -- names -----------------------------------------------------------------------------


def available_solvers() -> list[str]:
    """Names of the QP backends installed (as qpsolvers reports them)."""
    import qpsolvers

    return list(qpsolvers.available_solvers)


@functools.lru_cache(maxsize=1)
def _cvxpy_installed() -> frozenset[str]:
    """cvxpy's installed solvers (asked once: cvxpy.installed_solvers() takes ms)."""
    try:
        import cvxpy
    except ImportError:
        return frozenset()
    return frozenset(cvxpy.installed_solvers())


def cvxpy_routes(rebuild: bool = False) -> list[str]:
    """The cvxpy routes installed: ``cvxpy-<backend>`` (``cvxpy-rebuild-<backend>`` with
    ``rebuild``) for each of clarabel, osqp, scs that cvxpy finds."""
    inst = _cvxpy_installed()
    prefix = CVXPY_REBUILD_PREFIX if rebuild else CVXPY_PREFIX
    return [prefix + b for b, name in CVXPY_SOLVERS.items() if name in inst]


def all_solvers() -> list[str]:
    """Every name :func:`solve_qp` accepts here: qpsolvers backends, then cvxpy routes."""
    return available_solvers() + cvxpy_routes()


def _split_cvxpy(name: str) -> tuple[str, bool] | None:
    """(underlying backend, rebuild) for a cvxpy route name, else None."""
    if name.startswith(CVXPY_REBUILD_PREFIX):
        return name[len(CVXPY_REBUILD_PREFIX) :], True
    if name.startswith(CVXPY_PREFIX):
        return name[len(CVXPY_PREFIX) :], False
    return None


def check_solver(name: str) -> str:
    """``name`` if it is an installed backend or cvxpy route, else :class:`SolverNotFound`
    listing the available ones and the package that installs the one asked for."""
    avail = available_solvers()
    if name in avail:
        return name
    routes = cvxpy_routes()
    split = _split_cvxpy(name)
    if split is not None and split[0] in CVXPY_SOLVERS:
        if split[0].upper() in _cvxpy_installed():
            return name
    hint = ""
    if split is not None:
        backend = split[0]
        if backend in CVXPY_SOLVERS:
            hint = f" (install it with: pip install cvxpy {EXTRAS.get(backend, backend)})"
        else:
            hint = f" (cvxpy routes exist for {', '.join(CVXPY_SOLVERS)})"
    elif name in EXTRAS:
        hint = f" (install it with: pip install {EXTRAS[name]})"
    listing = f"one of the installed QP backends {avail}"
    if routes:
        listing += f" or cvxpy routes {routes}"
    raise SolverNotFound("solver", listing + hint, name)


# -- results ---------------------------------------------------------------------------


@dataclass(frozen=True)
class QPResult:
    """The answer of a backend to ``min 1/2 x^T P x + q^T x  s.t.  G x <= h, lb <= x <= ub``.

    Attributes:
        x: (n,) primal solution.
        objective: ``1/2 x^T P x + q^T x`` at x (computed by dexqp, not the backend).
        solver: the backend that answered (the fallback when the first one failed).
        solve_time_s: wall time of the backend call, qpsolvers' or cvxpy's wrapping
            included [s].
        max_violation: largest constraint violation at x, ``max(Gx - h, lb - x, x - ub, 0)``.
        status: the backend's own status word for its answer.
        iterations: iterations the backend reports (qpsolvers' ``Solution.extras`` or
            cvxpy's ``solver_stats``), None where it reports none.
        build_time_s: dexqp's preparation of the call (format conversion, cvxpy
            parameter updates and, on a first call, the cvxpy compilation) [s].
        backend_time_s: the backend's own solve time as qpsolvers or cvxpy report it [s],
            None when not reported; ``solve_time_s - backend_time_s`` is wrapper overhead.
        warm_started: a primal start was handed to a backend that uses it.
        fallback_reason: why the first backend failed, when :func:`solve_with_policy`
            fell back ("<backend>: <reason>"), else None.
    """

    x: np.ndarray
    objective: float
    solver: str
    solve_time_s: float
    max_violation: float
    status: str = "solved"
    iterations: int | None = None
    build_time_s: float = 0.0
    backend_time_s: float | None = None
    warm_started: bool = False
    fallback_reason: str | None = None


_RECORDERS: list[list] = []


@contextlib.contextmanager
def recording():
    """Collect every :func:`solve_qp` outcome while the block runs: yields a list that
    receives each :class:`QPResult` and each :class:`SolverFailure` raised, in order."""
    log: list = []
    _RECORDERS.append(log)
    try:
        yield log
    finally:
        _RECORDERS.remove(log)


def _record(item) -> None:
    for log in _RECORDERS:
        log.append(item)


def _one_line(text: object, limit: int = 160) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def max_violation(x, G, h, lb, ub) -> float:
    """``max(0, max(G x - h), max(lb - x), max(x - ub))`` (inf bounds are never violated)."""
    viol = 0.0
    if G is not None and len(h):
        viol = max(viol, float(np.max(G @ x - h, initial=0.0)))
    if lb is not None:
        viol = max(viol, float(np.max(lb - x, initial=0.0)))
    if ub is not None:
        viol = max(viol, float(np.max(x - ub, initial=0.0)))
    return viol


def _verify(solver, x, P, q, G, h, lb, ub, feasibility_tol) -> tuple[np.ndarray, float, float]:
    """(x, objective, violation) or SolverFailure for a missing, non-finite or infeasible x."""
    if x is None:
        raise SolverFailure(f"QP backend {solver} returned no solution")
    x = np.asarray(x, dtype=float).reshape(-1)
    if x.shape != q.shape or not np.all(np.isfinite(x)):
        raise SolverFailure(f"QP backend {solver} returned a non-finite or misshapen x")
    viol = max_violation(x, G, h, lb, ub)
    if viol > feasibility_tol:
        raise SolverFailure(
            f"QP backend {solver} violates the constraints by {viol:.2e} (> {feasibility_tol:.1e})"
        )
    obj = float(0.5 * x @ (P @ x) + q @ x)
    return x, obj, viol


# -- the qpsolvers route ---------------------------------------------------------------

_HIGHS_PRIMED = False


def _prime_highs() -> None:
    """HiGHS prints a banner on the process's stdout when its first instance is made:
    make that instance with file descriptor 1 pointed at /dev/null, once."""
    global _HIGHS_PRIMED
    if _HIGHS_PRIMED:
        return
    _HIGHS_PRIMED = True
    try:
        import highspy
    except ImportError:
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _as_format(M, fmt: str):
    """M (dense or sparse, or None) as CSC ("sparse") or a dense array ("dense")."""
    if M is None:
        return None
    if fmt == "sparse":
        return M if sp.isspmatrix_csc(M) or isinstance(M, sp.csc_array) else sp.csc_matrix(M)
    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)


def matrix_format(solver: str, n: int) -> str:
    """ "sparse" or "dense": the form in which ``solver`` gets the matrices for n variables."""
    info = BACKEND_INFO.get(solver)
    fmt = info.matrices if info else "dense"
    if fmt == "both":
        return "dense" if n <= DENSE_LIMIT else "sparse"
    return fmt


def _finite_bounds_as_rows(G, h, lb, ub, n):
    """Move the finite entries of lb, ub into rows of (G, h) (for ECOS, which takes no
    infinite values): rows ``-x_i <= -lb_i`` and ``x_i <= ub_i``."""
    rows, rhs = [], []
    eye = np.eye(n)
    if lb is not None:
        i = np.flatnonzero(np.isfinite(lb))
        rows.append(-eye[i])
        rhs.append(-lb[i])
    if ub is not None:
        i = np.flatnonzero(np.isfinite(ub))
        rows.append(eye[i])
        rhs.append(ub[i])
    if G is not None:
        rows.insert(0, _as_format(G, "dense"))
        rhs.insert(0, h)
    if not rows:
        return None, None
    return np.vstack(rows), np.concatenate(rhs)


def _status_and_iterations(solver: str, sol) -> tuple[str, int | None]:
    """The backend's status word and iteration count from qpsolvers' ``Solution.extras``."""
    ex = sol.extras if isinstance(sol.extras, dict) else {}
    info = ex.get("info")
    status, iters = ("solved" if sol.found else "not solved"), None
    try:
        if solver == "clarabel" and "status" in ex:
            status = str(ex["status"])
        elif solver == "osqp" and info is not None:
            status, iters = str(info.status), int(info.iter)
        elif solver in ("piqp", "proxqp") and info is not None:
            status, iters = str(info.status).split(".")[-1], int(info.iter)
        elif solver == "scs":
            status, iters = str(ex.get("status", status)), ex.get("iter")
        elif solver == "ecos":
            status, iters = str(ex.get("infostring", status)), ex.get("iter")
        elif solver == "quadprog" and "iterations" in ex:
            iters = int(np.atleast_1d(ex["iterations"])[0])
    except (AttributeError, TypeError, ValueError):  # an extras layout this code does not know
        pass
    return status, (int(iters) if iters is not None else None)


def _solve_qpsolvers(P, q, G, h, lb, ub, solver, feasibility_tol, tol, initvals) -> QPResult:
    import qpsolvers

    t0 = time.perf_counter()
    n = q.shape[0]
    fmt = matrix_format(solver, n)
    Pm, Gm = _as_format(P, fmt), _as_format(G, fmt)
    hb, lbb, ubb = h, lb, ub
    if solver == "ecos":
        Gm, hb = _finite_bounds_as_rows(Gm, h, lb, ub, n)
        lbb = ubb = None
    info = BACKEND_INFO.get(solver)
    warm = initvals is not None and info is not None and info.warm_start
    problem = qpsolvers.Problem(Pm, q, Gm, hb, None, None, lbb, ubb)
    options = solver_options(solver, tol)
    if solver == "highs":
        _prime_highs()
    t1 = time.perf_counter()
    caught: list = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sol = qpsolvers.solve_problem(
                problem, solver=solver, initvals=initvals if warm else None, **options
            )
    except Exception as exc:  # a backend may raise anything; report it as a failure
        raise SolverFailure(
            f"QP backend {solver} raised {type(exc).__name__}: {_one_line(exc)}"
        ) from None
    t2 = time.perf_counter()
    for w in caught:  # dexqp hands each backend its own format: a conversion is a bug here
        if w.category.__name__ == "SparseConversionWarning":
            warnings.warn(f"{solver}: {w.message}", w.category, stacklevel=3)
    status, iters = _status_and_iterations(solver, sol)
    if not sol.found:
        said = "; ".join(_one_line(w.message, 100) for w in caught)
        raise SolverFailure(
            f"QP backend {solver} found no solution (status {status})"
            + (f": {said}" if said else "")
        )
    x, obj, viol = _verify(solver, sol.x, P, q, G, h, lb, ub, feasibility_tol)
    return QPResult(
        x=x,
        objective=obj,
        solver=solver,
        solve_time_s=t2 - t1,
        max_violation=viol,
        status=status,
        iterations=iters,
        build_time_s=t1 - t0,
        backend_time_s=sol.solve_time,
        warm_started=warm,
    )


# -- the cvxpy route -------------------------------------------------------------------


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

    F, q, G, h and the finite bounds are cvxpy Parameters; the index sets I_lo, I_hi of
    finite bounds and the rows r are fixed by the structure (they are the cache key with
    the shapes), so the problem is DPP and cvxpy compiles it once, on the first solve.
    A diagonal F becomes a vector parameter f with ``|f * x|^2`` (n entries instead of n^2,
    so less to apply per solve).

    Args:
        n: number of variables; m: rows of F (ignored for a diagonal F).
        rows: (r,) indices of the rows of G kept.
        lo, hi: indices of the finite lower and upper bounds.
        backend: "clarabel", "osqp" or "scs".
        diagonal: F is diagonal.
    """

    def __init__(self, n, m, n_rows, lo, hi, backend: str, diagonal: bool):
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
        self.G = self.h = None
        if n_rows:
            self.G, self.h = cp.Parameter((n_rows, n)), cp.Parameter(n_rows)
            constraints.append(self.G @ self.x <= self.h)
        self.lb = self.ub = None
        if self.lo.size:
            self.lb = cp.Parameter(self.lo.size)
            constraints.append(self.x[self.lo] >= self.lb)
        if self.hi.size:
            self.ub = cp.Parameter(self.hi.size)
            constraints.append(self.x[self.hi] <= self.ub)
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        assert self.problem.is_dpp()
        self.solves = 0

    def set_data(self, F, q, G, h, lb, ub) -> None:
        """Write the parameter values (F (m, n) or its diagonal (n,))."""
        self.F.value = np.diagonal(F) if self.diagonal and np.ndim(F) == 2 else F
        self.q.value = q
        if self.G is not None:
            self.G.value = G
            self.h.value = h
        if self.lb is not None:
            self.lb.value = lb[self.lo]
        if self.ub is not None:
            self.ub.value = ub[self.hi]

    def solve(self, tol: float, initvals=None):
        """Solve with the current values; returns (x or None, status, iterations,
        backend time [s])."""
        if initvals is not None:
            self.x.value = initvals
        opts = CVXPY_TOLERANCE_OPTIONS[self.backend](tol)
        # warm_start=True also lets cvxpy update the backend's workspace in place (osqp)
        self.problem.solve(solver=CVXPY_SOLVERS[self.backend], warm_start=True, **opts)
        self.solves += 1
        stats = self.problem.solver_stats
        iters = stats.num_iters if stats is not None else None
        backend_t = stats.solve_time if stats is not None else None
        return self.x.value, str(self.problem.status), iters, backend_t


#: compiled cvxpy problems per (backend, structure); bounded, oldest dropped first
_CVXPY_CACHE: dict[tuple, CvxpyStepSolver] = {}
CVXPY_CACHE_SIZE = 32


def cvxpy_step_solver(F, G, h, lb, ub, backend: str, diagonal: bool) -> CvxpyStepSolver:
    """The cached :class:`CvxpyStepSolver` for this structure and backend (built once)."""
    n = F.shape[1]
    rows = np.flatnonzero(np.isfinite(h)) if G is not None else np.zeros(0, dtype=int)
    lo = np.flatnonzero(np.isfinite(lb)) if lb is not None else np.zeros(0, dtype=int)
    hi = np.flatnonzero(np.isfinite(ub)) if ub is not None else np.zeros(0, dtype=int)
    key = (backend, diagonal, F.shape, rows.tobytes(), lo.tobytes(), hi.tobytes())
    solver = _CVXPY_CACHE.get(key)
    if solver is None:
        if len(_CVXPY_CACHE) >= CVXPY_CACHE_SIZE:
            _CVXPY_CACHE.pop(next(iter(_CVXPY_CACHE)))
        solver = CvxpyStepSolver(n, F.shape[0], rows.size, lo, hi, backend, diagonal)
        _CVXPY_CACHE[key] = solver
    return solver


def _solve_cvxpy(
    P, q, G, h, lb, ub, name, backend, rebuild, feasibility_tol, tol, initvals, F
) -> QPResult:
    t0 = time.perf_counter()
    if F is None:
        F, diagonal = cost_factor(P)
    else:
        F = np.asarray(F, dtype=float)
        diagonal = F.shape[0] == F.shape[1] and np.count_nonzero(F - np.diag(np.diagonal(F))) == 0
    Gd = _as_format(G, "dense")
    if h is not None and np.any(h == -np.inf):
        raise SolverFailure(f"QP backend {name}: a row of G x <= h has h = -inf (infeasible)")
    if rebuild:  # the baseline: a new problem (built and compiled) at every call
        lo = np.flatnonzero(np.isfinite(lb)) if lb is not None else np.zeros(0, dtype=int)
        hi = np.flatnonzero(np.isfinite(ub)) if ub is not None else np.zeros(0, dtype=int)
        n_rows = int(np.isfinite(h).sum()) if Gd is not None else 0
        step = CvxpyStepSolver(F.shape[1], F.shape[0], n_rows, lo, hi, backend, diagonal)
    else:
        step = cvxpy_step_solver(F, Gd, h, lb, ub, backend, diagonal)
    rows = np.isfinite(h) if Gd is not None else None
    step.set_data(F, q, None if Gd is None else Gd[rows], None if h is None else h[rows], lb, ub)
    t1 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            x, status, iters, backend_t = step.solve(tol, initvals)
    except Exception as exc:  # cvxpy.SolverError and whatever the backend raises
        raise SolverFailure(
            f"QP backend {name} raised {type(exc).__name__}: {_one_line(exc)}"
        ) from None
    t2 = time.perf_counter()
    if status != "optimal":
        raise SolverFailure(f"QP backend {name} found no solution (status {status})")
    x, obj, viol = _verify(name, x, P, q, Gd, h, lb, ub, feasibility_tol)
    return QPResult(
        x=x,
        objective=obj,
        solver=name,
        solve_time_s=t2 - t1,
        max_violation=viol,
        status=status,
        iterations=iters,
        build_time_s=t1 - t0,
        backend_time_s=backend_t,
        warm_started=initvals is not None and backend in ("osqp", "scs"),
    )


# -- entry points ----------------------------------------------------------------------


def solve_qp(
    P,
    q,
    G,
    h,
    lb,
    ub,
    solver: str,
    feasibility_tol: float = 1e-6,
    tol: float = TOLERANCE,
    initvals=None,
    F=None,
) -> QPResult:
    """Solve ``min 1/2 x^T P x + q^T x  s.t.  G x <= h, lb <= x <= ub`` with ``solver``.

    Args:
        P: (n, n) PSD cost matrix, dense or scipy.sparse; q: (n,).
        G: (m, n) or None; h: (m,) or None.
        lb, ub: (n,) bounds (entries may be -inf/+inf) or None.
        solver: a qpsolvers backend name or a cvxpy route (``cvxpy-clarabel``, ...).
        feasibility_tol: largest constraint violation accepted in the answer.
        tol: the tolerance asked of the backend (see :data:`TOLERANCE_OPTIONS`).
        initvals: (n,) primal start, used by the backends that warm start.
        F: (k, n) cost factor with ``F^T F = P`` for the cvxpy routes (computed from P
            when not given).

    Raises:
        SolverNotFound: unknown or uninstalled backend.
        SolverFailure: the backend failed or its answer is inaccurate (module docstring).
    """
    q = np.asarray(q, dtype=float)
    h = None if h is None else np.asarray(h, dtype=float)
    lb = None if lb is None else np.asarray(lb, dtype=float)
    ub = None if ub is None else np.asarray(ub, dtype=float)
    if initvals is not None:
        initvals = np.asarray(initvals, dtype=float)
    split = _split_cvxpy(solver)
    try:
        if split is not None:
            check_solver(solver)
            res = _solve_cvxpy(
                P, q, G, h, lb, ub, solver, split[0], split[1], feasibility_tol, tol, initvals, F
            )
        else:
            if solver not in available_solvers():
                check_solver(solver)
            res = _solve_qpsolvers(P, q, G, h, lb, ub, solver, feasibility_tol, tol, initvals)
    except SolverFailure as exc:
        _record(exc)
        raise
    _record(res)
    return res


def solve_with_policy(
    P, q, G, h, lb, ub, solver: str, fallback: str | None = None, **kwargs
) -> QPResult:
    """:func:`solve_qp` with ``solver``; on :class:`SolverFailure`, with ``fallback``.

    The result's ``solver`` names the backend that answered and ``fallback_reason`` says
    why the first one failed. With no fallback, or when the fallback fails too, raises
    SolverFailure (naming both reasons).
    """
    try:
        return solve_qp(P, q, G, h, lb, ub, solver, **kwargs)
    except SolverFailure as first:
        if fallback is None or fallback == solver:
            raise
        reason = f"{solver}: {first}"
        try:
            res = solve_qp(P, q, G, h, lb, ub, fallback, **kwargs)
        except SolverFailure as second:
            raise SolverFailure(f"{first}; fallback {fallback} failed too: {second}") from None
        return replace(res, fallback_reason=reason)


# -- listing ---------------------------------------------------------------------------


def describe_solvers() -> list[dict]:
    """One record per usable name: the installed qpsolvers backends, then the cvxpy
    routes (Parameters, compiled once) and their rebuild-every-step baselines.

    Keys: name, route, kind, method, matrices, warm_start, tolerance_options, notes.
    """
    out = []
    for name in available_solvers():
        unknown = BackendInfo(name, "unknown", "see qpsolvers' documentation", "?", False)
        info = BACKEND_INFO.get(name, unknown)
        out.append(
            {
                "name": name,
                "route": "qpsolvers",
                "kind": info.kind,
                "method": info.method,
                "matrices": info.matrices,
                "warm_start": info.warm_start,
                "tolerance_options": sorted(solver_options(name, TOLERANCE)),
                "notes": info.notes,
            }
        )
    for rebuild in (False, True):
        for name in cvxpy_routes(rebuild):
            backend = _split_cvxpy(name)[0]
            info = BACKEND_INFO[backend]
            out.append(
                {
                    "name": name,
                    "route": "cvxpy rebuilt every call (benchmark baseline)"
                    if rebuild
                    else "cvxpy DPP Parameters, compiled once",
                    "kind": info.kind,
                    "method": info.method,
                    "matrices": "sparse",
                    "warm_start": backend in ("osqp", "scs"),
                    "tolerance_options": sorted(CVXPY_TOLERANCE_OPTIONS[backend](TOLERANCE)),
                    "notes": "",
                }
            )
    return out


def format_solvers() -> str:
    """What ``dexqp solvers`` prints: one row per :func:`describe_solvers` record."""
    rows = describe_solvers()
    head = ("name", "kind", "matrices", "warm start", "route")
    table = [head] + [
        (r["name"], r["kind"], r["matrices"], "yes" if r["warm_start"] else "no", r["route"])
        for r in rows
    ]
    widths = [max(len(row[i]) for row in table) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append(f"tolerance asked of every backend: {TOLERANCE:g} (docs/backends.md)")
    return "\n".join(lines)
