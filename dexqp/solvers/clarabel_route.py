"""Clarabel called directly: the problem qpsolvers would give it, built in one conversion.

qpsolvers hands Clarabel ``min 1/2 x^T P x + q^T x`` with the cones ``A x + s = b``,
``s`` in the zero cone (equalities) and ``G' x + s = h'``, ``s >= 0``, where the bounds are
appended to the inequalities as rows::

    G' = [G; -I; I],    h' = [h; -lb; ub]

(the rows of ``lb`` and ``ub`` in that order), and splits the multipliers of the stacked
rows back into ``z`` (the rows of G) and ``z_box = z_ub - z_lb``. Its conversion stacks
sparse matrices three times per call (``scipy.sparse.vstack``), which cost more than the
solve on the planner's small QPs (about 5 ms against 1 ms on the hand's inverse
kinematics). :func:`solve_problem` builds the same stacked matrix (the same CSC arrays:
sorted indices, the explicit zeros of G dropped) from one dense stack, and returns the
same :class:`qpsolvers.Solution` (x, y, z, z_box, obj, extras ``s``, ``status``,
``solve_time``), so the answers are those of ``qpsolvers.solve_problem(problem,
"clarabel")`` bit for bit.

The problem's P and G may be dense arrays (the gateway hands Clarabel's the small QPs of
the planner and the inverse kinematics so): their CSC form is then built straight from
the array (:func:`_csc`: the same arrays ``scipy.sparse.csc_matrix`` makes of it, without
its COO detour), which halves the preparation of an inverse-kinematics QP.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

__all__ = ["solve_problem"]


def _dense(M) -> np.ndarray:
    import scipy.sparse as sp

    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)


def _csc(M: np.ndarray):
    """The CSC matrix of a dense (r, c) array: its nonzero entries column by column, rows
    ascending within a column (what ``scipy.sparse.csc_matrix(M)`` holds; zeros, -0.0
    included, are not stored)."""
    import scipy.sparse as sp

    Mt = np.asarray(M, dtype=float).T
    cols, rows = np.nonzero(Mt)
    indptr = np.zeros(Mt.shape[0] + 1, dtype=np.int32)
    np.cumsum(np.bincount(cols, minlength=Mt.shape[0]), out=indptr[1:])
    return sp.csc_matrix((Mt[cols, rows], rows.astype(np.int32), indptr), shape=M.shape)


def solve_problem(problem, **settings):
    """Solve a ``qpsolvers.Problem`` with Clarabel (module docstring); ``settings`` are
    Clarabel's ``DefaultSettings`` attributes (``tol_feas``, ``max_iter``, ...)."""
    import clarabel
    import qpsolvers
    import scipy.sparse as sp

    start = time.perf_counter()
    problem.check_constraints()
    P, q, G, h, A, b, lb, ub = problem.unpack()
    n = q.shape[0]
    if sp.issparse(P):
        P = P if sp.isspmatrix_csc(P) else sp.csc_matrix(P)
    else:
        P = _csc(P)
    blocks, rhs, cones = [], [], []
    if A is not None and b is not None:
        blocks.append(_dense(A))
        rhs.append(b)
        cones.append(clarabel.ZeroConeT(b.shape[0]))
    rows, values = [], []
    if G is not None and h is not None:
        rows.append(_dense(G))
        values.append(h)
    if lb is not None:
        rows.append(-np.eye(n))
        values.append(-lb)
    if ub is not None:
        rows.append(np.eye(n))
        values.append(ub)
    if rows:
        blocks += rows
        stacked = np.concatenate(values)
        rhs.append(stacked)
        cones.append(clarabel.NonnegativeConeT(stacked.shape[0]))
    if not blocks:
        return qpsolvers.solve_problem(problem, solver="clarabel", **settings)
    options = clarabel.DefaultSettings()
    options.verbose = False
    for key, value in settings.items():
        setattr(options, key, value)
    M = _csc(np.vstack(blocks))
    try:
        solver = clarabel.DefaultSolver(P, q, M, np.concatenate(rhs), cones, options)
    except BaseException as exc:  # pyo3's PanicException derives from BaseException
        raise qpsolvers.ProblemError("Solver failed to build problem") from exc
    t0 = time.perf_counter()
    result = solver.solve()
    t1 = time.perf_counter()
    sol = qpsolvers.Solution(problem)
    sol.obj = result.obj_val
    sol.extras = {"s": result.s, "status": result.status, "solve_time": result.solve_time}
    sol.found = result.status == clarabel.SolverStatus.Solved
    if not sol.found:
        warnings.warn(f"Clarabel.rs terminated with status {result.status}", stacklevel=2)
    sol.x = np.array(result.x)
    z = np.array(result.z)
    meq = 0 if A is None or b is None else b.shape[0]
    sol.y = z[:meq] if meq > 0 else np.empty((0,))
    z = z[meq:]
    n_lb = 0 if lb is None else n
    n_ub = 0 if ub is None else n
    n_g = z.shape[0] - n_lb - n_ub
    sol.z = z[:n_g] if G is not None and h is not None else np.empty((0,))
    z_lb, z_ub = z[n_g : n_g + n_lb], z[n_g + n_lb :]
    if n_lb and n_ub:
        sol.z_box = z_ub - z_lb
    elif n_ub:
        sol.z_box = z_ub
    elif n_lb:
        sol.z_box = -z_lb
    else:
        sol.z_box = np.empty((0,))
    sol.build_time = t0 - start
    sol.solve_time = t1 - t0
    return sol
