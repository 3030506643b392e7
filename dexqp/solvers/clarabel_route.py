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
sorted indices, the explicit zeros of G dropped) from the dense ``[A; G]`` and the
identity rows' entries (:func:`_stacked_csc`), and returns the
same :class:`qpsolvers.Solution` (x, y, z, z_box, obj, extras ``s``, ``status``,
``solve_time``), so the answers are those of ``qpsolvers.solve_problem(problem,
"clarabel")`` bit for bit.

The problem's P and G may be dense arrays (the gateway hands Clarabel's the small QPs of
the planner and the inverse kinematics so): their CSC form is then built straight from
the array (:func:`_csc`: the same arrays ``scipy.sparse.csc_matrix`` makes of it, without
its COO detour), which halves the preparation of an inverse-kinematics QP. Clarabel is
handed these arrays as they are (:class:`CscArrays`: what it reads of a scipy matrix,
without scipy's format checks, about 30 us a matrix); a Clarabel that asks for more gets
the scipy matrices of the same arrays.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

__all__ = ["solve_problem"]


def _dense(M) -> np.ndarray:
    import scipy.sparse as sp

    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)


class CscArrays:
    """A matrix in compressed sparse column form, as Clarabel reads it: ``data`` (nnz,),
    ``indices`` (nnz,) int32 the rows of the entries, column by column with rows
    ascending, ``indptr`` (c + 1,) int32 where each column starts, ``shape`` (r, c); no
    duplicates (``has_canonical_format``). The arrays ``scipy.sparse.csc_matrix`` holds,
    without its checks (:meth:`to_scipy` makes that matrix of them)."""

    __slots__ = ("data", "indices", "indptr", "shape")
    has_canonical_format = True

    def __init__(self, data, indices, indptr, shape):
        self.data, self.indices, self.indptr, self.shape = data, indices, indptr, shape

    def to_scipy(self):
        import scipy.sparse as sp

        return sp.csc_matrix((self.data, self.indices, self.indptr), shape=self.shape)


def _csc(M: np.ndarray) -> CscArrays:
    """The CSC arrays of a dense (r, c) array: its nonzero entries column by column, rows
    ascending within a column (what ``scipy.sparse.csc_matrix(M)`` holds; zeros, -0.0
    included, are not stored)."""
    return _stacked_csc(np.asarray(M, dtype=float), False, False)


def _stacked_csc(top: np.ndarray, lower: bool, upper: bool) -> CscArrays:
    """The CSC arrays of ``[top; -I; I]`` (the ``-I`` rows with ``lower``, the ``I`` rows
    with ``upper``) for a dense ``top`` (r, n): :func:`_csc` of the stacked dense matrix,
    built without it. Column j holds top's nonzero entries (rows ascending), then -1 at
    row ``r + j`` and +1 at row ``r + n_lower + j``: entry e of top's nonzeros (column
    ``c_e``) is entry ``e + extra c_e`` of the stack (``extra`` identity rows per column
    before it)."""
    r, n = top.shape
    cols, rows = np.nonzero(top.T)
    extra = int(lower) + int(upper)
    counts = np.bincount(cols, minlength=n) + extra
    indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(counts, out=indptr[1:])
    if not extra:
        return CscArrays(top.T[cols, rows], rows.astype(np.int32), indptr, (r, n))
    nnz = int(indptr[-1])
    data = np.empty(nnz)
    indices = np.empty(nnz, dtype=np.int32)
    at = np.arange(cols.size) + extra * cols
    data[at] = top.T[cols, rows]
    indices[at] = rows
    j = np.arange(n, dtype=np.int32)
    end = indptr[1:]
    if lower:
        data[end - extra] = -1.0
        indices[end - extra] = r + j
    if upper:
        data[end - 1] = 1.0
        indices[end - 1] = r + (n if lower else 0) + j
    return CscArrays(data, indices, indptr, (r + extra * n, n))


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
    values = []
    if G is not None and h is not None:
        blocks.append(_dense(G))
        values.append(h)
    if lb is not None:
        values.append(-lb)
    if ub is not None:
        values.append(ub)
    if values:
        stacked = np.concatenate(values)
        rhs.append(stacked)
        cones.append(clarabel.NonnegativeConeT(stacked.shape[0]))
    if not rhs:
        return qpsolvers.solve_problem(problem, solver="clarabel", **settings)
    options = clarabel.DefaultSettings()
    options.verbose = False
    for key, value in settings.items():
        setattr(options, key, value)
    top = blocks[0] if len(blocks) == 1 else np.vstack(blocks) if blocks else np.zeros((0, n))
    M = _stacked_csc(top, lb is not None, ub is not None)
    b_all = np.concatenate(rhs)
    try:
        try:
            solver = clarabel.DefaultSolver(P, q, M, b_all, cones, options)
        except (AttributeError, TypeError):  # a Clarabel that reads more of a CSC matrix
            P = P.to_scipy() if isinstance(P, CscArrays) else P
            solver = clarabel.DefaultSolver(P, q, M.to_scipy(), b_all, cones, options)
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
