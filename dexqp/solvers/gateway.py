"""The one QP gateway: every QP of the package is solved by :func:`solve_qp`.

Every backend answers the same problem

    min_x  1/2 x^T P x + q^T x   s.t.  G x <= h,  A x = b,  lb <= x <= ub     (P = F^T F)

and :func:`solve_qp` returns a :class:`QPResult` whatever the backend, after checking the
answer with qpsolvers' own ``Solution`` residuals (primal residual, dual residual, duality
gap; :mod:`dexqp.solvers.tolerances` has the formulas and the accepted values): a backend
that raises, reports a status other than solved, returns no or a non-finite x, or whose
residuals exceed them raises :class:`dexqp.errors.SolverFailure` with a one-line reason.
Backends' warnings are never filtered: they reach the caller as the backend issued them.

Two routes:

* **qpsolvers** (names as qpsolvers spells them: ``clarabel``, ``osqp``, ``daqp``, ...):
  ``qpsolvers.solve_problem`` with the matrices in the form the backend works in
  (scipy.sparse CSC for the backends in ``qpsolvers.sparse_solvers`` only, dense arrays for
  the others; :func:`dexqp.solvers.registry.matrix_format`), so that qpsolvers never
  converts them; tolerances come from the one table, translated to each backend's option
  names (:func:`dexqp.solvers.tolerances.backend_options`).
* **cvxpy** (``cvxpy-clarabel``, ``cvxpy-osqp``, ``cvxpy-scs``; :mod:`dexqp.solvers.cvxpy_route`):
  a cvxpy problem with Parameters compiled once per structure; its answer and duals are
  checked through the same qpsolvers ``Solution`` residuals.

:func:`solve_with_policy` adds the failure policy (a named fallback backend), and
:func:`recording` lets a caller (``dexqp compare``, tests) collect every result of a run.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass, replace

import numpy as np

from dexqp.errors import SolverFailure
from dexqp.solvers.registry import (
    available_solvers,
    check_solver,
    matrix_format,
    split_cvxpy,
    warm_starts,
)
from dexqp.solvers.tolerances import ACCEPTANCE, TOLERANCE, Tolerance, backend_options


@dataclass(frozen=True)
class QPResult:
    """The answer of a backend to ``min 1/2 x^T P x + q^T x  s.t.  G x <= h, lb <= x <= ub``.

    Attributes:
        x: (n,) primal solution.
        objective: ``1/2 x^T P x + q^T x`` at x (computed by dexqp, not the backend).
        solver: the backend that answered (the fallback when the first one failed).
        solve_time_s: wall time of the backend call, qpsolvers' or cvxpy's wrapping
            included [s].
        max_violation: the primal residual at x, qpsolvers'
            ``Solution.primal_residual()``: ``max(|Ax - b|, Gx - h, lb - x, x - ub, 0)``.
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
        dual_residual: qpsolvers' ``Solution.dual_residual()`` at the answer,
            ``|P x + q + A^T y + G^T z + z_box|_inf``.
        duality_gap: qpsolvers' ``Solution.duality_gap()`` at the answer.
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
    dual_residual: float | None = None
    duality_gap: float | None = None


_RECORDERS: list[tuple[list, frozenset[str]]] = []


@contextlib.contextmanager
def recording(*purposes: str):
    """Collect :func:`solve_qp` outcomes while the block runs: yields a list that receives
    each :class:`QPResult` and each :class:`SolverFailure` raised, in order, of the QPs
    solved for one of ``purposes`` (default: the step QPs only, ``"step"``; the others are
    ``"ik"``, ``"forces"``, ``"min_norm"``, the keys of ``TOLERANCES``)."""
    log: list = []
    entry = (log, frozenset(purposes or ("step",)))
    _RECORDERS.append(entry)
    try:
        yield log
    finally:
        # by identity: two recorders of the same purposes with equal logs compare equal
        # (nested plans), and list.remove would take the wrong one
        for i in range(len(_RECORDERS) - 1, -1, -1):
            if _RECORDERS[i] is entry:
                del _RECORDERS[i]
                break


def _record(item, purpose: str) -> None:
    for log, purposes in _RECORDERS:
        if purpose in purposes:
            log.append(item)


def _one_line(text: object, limit: int = 160) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _one_line(text: object, limit: int = 160) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


# -- the answer check ------------------------------------------------------------------


def _finite_rows(solution):
    """The Solution on the problem without the rows ``G_i x <= +inf`` (never active; their
    ``h_i z_i`` would make the duality gap inf * 0), and without empty G or A (qpsolvers'
    residuals take the max over their rows). Other rows, bounds and duals kept."""
    import qpsolvers

    problem = solution.problem
    G, h, z, A, b, y = problem.G, problem.h, solution.z, problem.A, problem.b, solution.y
    changed = False
    if h is not None and np.any(h == np.inf):
        keep = np.isfinite(h) | (h == -np.inf)  # h = -inf: infeasible, reported as such
        G = G.tocsr()[keep] if hasattr(G, "tocsr") else G[keep]
        h, z = h[keep], None if z is None else np.asarray(z)[keep]
        changed = True
    if h is not None and h.size == 0:
        G = h = z = None
        changed = True
    if b is not None and b.size == 0:
        A = b = y = None
        changed = True
    if not changed:
        return solution
    finite = qpsolvers.Problem(problem.P, problem.q, G, h, A, b, problem.lb, problem.ub)
    return qpsolvers.Solution(
        finite, found=solution.found, x=solution.x, y=y, z=z, z_box=solution.z_box
    )


def _checked(name: str, solution, feasibility_tol: float):
    """(x, objective, primal residual, dual residual, gap) of an accepted answer, or
    SolverFailure: x missing or non-finite, or a residual beyond the accepted values."""
    x = solution.x
    n = solution.problem.q.shape[0]
    if x is None:
        raise SolverFailure(f"QP backend {name} returned no solution")
    x = np.asarray(x, dtype=float).reshape(-1)
    if x.shape != (n,) or not np.all(np.isfinite(x)):
        raise SolverFailure(f"QP backend {name} returned a non-finite or misshapen x")
    solution.x = x
    sol = _finite_rows(solution)
    primal = float(sol.primal_residual())
    if not primal <= feasibility_tol:
        raise SolverFailure(
            f"QP backend {name} violates the constraints by {primal:.2e} (> {feasibility_tol:.1e})"
        )
    P, q = sol.problem.P, sol.problem.q
    Px = P @ x
    dual = float(sol.dual_residual())
    scale = max(1.0, float(np.abs(Px).max(initial=0.0)), float(np.abs(q).max(initial=0.0)))
    if not dual <= ACCEPTANCE.dual * scale:
        raise SolverFailure(
            f"QP backend {name} is not optimal: dual residual {dual:.2e} "
            f"(> {ACCEPTANCE.dual:.0e} x {scale:.2g})"
        )
    gap = float(sol.duality_gap())
    xPx, qx = float(x @ Px), float(q @ x)
    scale = max(1.0, abs(xPx), abs(qx))
    if not gap <= ACCEPTANCE.gap * scale:
        raise SolverFailure(
            f"QP backend {name} is not optimal: duality gap {gap:.2e} "
            f"(> {ACCEPTANCE.gap:.0e} x {scale:.2g})"
        )
    return x, 0.5 * xPx + qx, primal, dual, gap


def _accepted(
    name: str, sol, feasibility_tol: float, status: str, iterations, times, backend_s, warm
) -> QPResult:
    """The :class:`QPResult` of a backend's answer that passes :func:`_checked` (else
    SolverFailure). ``times``: (t0, t1, t2) [s], before the build, before and after the
    backend's call; ``backend_s``: the backend's own time [s] (or None)."""
    x, obj, primal, dual, gap = _checked(name, sol, feasibility_tol)
    t0, t1, t2 = times
    return QPResult(
        x=x,
        objective=obj,
        solver=name,
        solve_time_s=t2 - t1,
        max_violation=primal,
        status=status,
        iterations=iterations,
        build_time_s=t1 - t0,
        backend_time_s=backend_s,
        warm_started=warm,
        dual_residual=dual,
        duality_gap=gap,
    )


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


def as_format(M, fmt: str):
    """M (dense or sparse, or None) as CSC ("sparse"), a dense array ("dense"), or as it
    is, a dense one as a float array ("given": a route that takes either form)."""
    if M is None:
        return None
    import scipy.sparse as sp

    if fmt == "sparse":
        return M if sp.isspmatrix_csc(M) or isinstance(M, sp.csc_array) else sp.csc_matrix(M)
    if fmt == "given" and sp.issparse(M):
        return M
    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)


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
        rows.insert(0, as_format(G, "dense"))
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


def _solve_qpsolvers(
    P, q, G, h, A, b, lb, ub, solver, feasibility_tol, tol, initvals, options
) -> QPResult:
    import qpsolvers

    from dexqp.solvers import clarabel_route

    t0 = time.perf_counter()
    n = q.shape[0]
    # clarabel goes through dexqp's clarabel_route, which builds its CSC from either form
    fmt = "given" if solver == "clarabel" else matrix_format(solver, n)
    Pm, Gm, Am = as_format(P, fmt), as_format(G, fmt), as_format(A, fmt)
    hb, lbb, ubb = h, lb, ub
    if solver == "ecos":
        Gm, hb = _finite_bounds_as_rows(Gm, h, lb, ub, n)
        lbb = ubb = None
    warm = initvals is not None and warm_starts(solver)
    problem = qpsolvers.Problem(Pm, q, Gm, hb, Am, b, lbb, ubb)
    opts = backend_options(solver, tol)
    if options:
        opts.update(options)
    if solver == "highs":
        _prime_highs()
    t1 = time.perf_counter()
    try:
        if solver == "clarabel":  # the same problem and answer, without the sparse stacks
            sol = clarabel_route.solve_problem(problem, **opts)
        else:
            sol = qpsolvers.solve_problem(
                problem, solver=solver, initvals=initvals if warm else None, **opts
            )
    except Exception as exc:  # a backend may raise anything; report it as a failure
        raise SolverFailure(
            f"QP backend {solver} raised {type(exc).__name__}: {_one_line(exc)}"
        ) from None
    t2 = time.perf_counter()
    status, iters = _status_and_iterations(solver, sol)
    if not sol.found:
        raise SolverFailure(f"QP backend {solver} found no solution (status {status})")
    times = (t0, t1, t2)
    return _accepted(solver, sol, feasibility_tol, status, iters, times, sol.solve_time, warm)


# -- the cvxpy route -------------------------------------------------------------------


def _solve_cvxpy(
    P, q, G, h, A, b, lb, ub, name, backend, rebuild, feasibility_tol, tol, initvals, F
) -> QPResult:
    import qpsolvers

    from dexqp.solvers.cvxpy_route import CvxpyStepSolver, cost_factor, cvxpy_step_solver

    t0 = time.perf_counter()
    if F is None:
        F, diagonal = cost_factor(P)
    else:
        F = np.asarray(F, dtype=float)
        diagonal = F.shape[0] == F.shape[1] and np.count_nonzero(F - np.diag(np.diagonal(F))) == 0
    Gd, Ad = as_format(G, "dense"), as_format(A, "dense")
    n_eq = 0 if Ad is None else Ad.shape[0]
    if h is not None and np.any(h == -np.inf):
        raise SolverFailure(f"QP backend {name}: a row of G x <= h has h = -inf (infeasible)")
    if rebuild:  # the baseline: a new problem (built and compiled) at every call
        lo = np.flatnonzero(np.isfinite(lb)) if lb is not None else np.zeros(0, dtype=int)
        hi = np.flatnonzero(np.isfinite(ub)) if ub is not None else np.zeros(0, dtype=int)
        n_rows = int(np.isfinite(h).sum()) if Gd is not None else 0
        step = CvxpyStepSolver(F.shape[1], F.shape[0], n_rows, lo, hi, backend, diagonal, n_eq)
    else:
        step = cvxpy_step_solver(F, Gd, h, lb, ub, backend, diagonal, n_eq)
    rows = np.isfinite(h) if Gd is not None else None
    Gr = None if Gd is None else Gd[rows]
    hr = None if h is None else h[rows]
    step.set_data(F, q, Gr, hr, lb, ub, Ad, b)
    t1 = time.perf_counter()
    try:
        x, status, iters, backend_t = step.solve(tol, initvals)
    except Exception as exc:  # cvxpy.SolverError and whatever the backend raises
        raise SolverFailure(
            f"QP backend {name} raised {type(exc).__name__}: {_one_line(exc)}"
        ) from None
    t2 = time.perf_counter()
    if status != "optimal":
        raise SolverFailure(f"QP backend {name} found no solution (status {status})")
    z, z_box, y = step.duals(q.shape[0])
    has_rows = Gr is not None and Gr.shape[0] > 0
    problem = qpsolvers.Problem(
        as_format(P, "dense"), q, Gr if has_rows else None, hr if has_rows else None, Ad, b, lb, ub
    )
    sol = qpsolvers.Solution(problem, found=True, x=x, y=y, z=z, z_box=z_box)
    # no warm start: CvxpyStepSolver.solve (a cached problem would carry the last answer)
    return _accepted(name, sol, feasibility_tol, status, iters, (t0, t1, t2), backend_t, False)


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
    tol: float | Tolerance | None = TOLERANCE,
    initvals=None,
    F=None,
    *,
    A=None,
    b=None,
    options: dict | None = None,
    purpose: str = "step",
) -> QPResult:
    """Solve ``min 1/2 x^T P x + q^T x  s.t.  G x <= h, A x = b, lb <= x <= ub``.

    Args:
        P: (n, n) PSD cost matrix, dense or scipy.sparse; q: (n,).
        G: (m, n) or None; h: (m,) or None (+inf entries: rows that never bind).
        lb, ub: (n,) bounds (entries may be -inf/+inf) or None.
        solver: a qpsolvers backend name or a cvxpy route (``cvxpy-clarabel``, ...).
        feasibility_tol: largest primal residual accepted in the answer.
        tol: what is asked of the backend: a number (feasibility = gap tolerance), a
            :class:`~dexqp.solvers.tolerances.Tolerance` (an entry of
            :data:`~dexqp.solvers.tolerances.TOLERANCES`), or None for its defaults.
        initvals: (n,) primal start, used by the backends that warm start.
        F: (k, n) cost factor with ``F^T F = P`` for the cvxpy routes (computed from P
            when not given).
        A: (p, n) or None; b: (p,) or None: the equality constraints.
        options: backend options in its own names, over those of ``tol`` (qpsolvers route).
        purpose: what the QP is for ("step", "ik", "forces", "min_norm"): the outcome goes
            to the :func:`recording` logs of that purpose.

    Raises:
        SolverNotFound: unknown or uninstalled backend.
        SolverFailure: the backend failed or its answer is inaccurate (module docstring).
    """
    q = np.asarray(q, dtype=float)
    h = None if h is None else np.asarray(h, dtype=float)
    b = None if b is None else np.asarray(b, dtype=float).reshape(-1)
    lb = None if lb is None else np.asarray(lb, dtype=float)
    ub = None if ub is None else np.asarray(ub, dtype=float)
    if initvals is not None:
        initvals = np.asarray(initvals, dtype=float)
    split = split_cvxpy(solver)
    try:
        if split is not None:
            check_solver(solver)
            res = _solve_cvxpy(
                P,
                q,
                G,
                h,
                A,
                b,
                lb,
                ub,
                solver,
                split[0],
                split[1],
                feasibility_tol,
                tol,
                initvals,
                F,
            )
        else:
            if solver not in available_solvers():
                check_solver(solver)
            res = _solve_qpsolvers(
                P, q, G, h, A, b, lb, ub, solver, feasibility_tol, tol, initvals, options
            )
    except SolverFailure as exc:
        _record(exc, purpose)
        raise
    _record(res, purpose)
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
