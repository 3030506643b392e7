"""The one QP gateway: analytic answers for every backend, qpsolvers' residual checks,
dense/sparse from qpsolvers' lists, unfiltered warnings, the tolerance table, a light
import, and the package's QPs (IK, pyramid forces, minimum-norm point) routed through it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import qpsolvers
from conftest import BACKENDS

from dexqp.errors import SolverFailure
from dexqp.grasp.contact import Contacts
from dexqp.grasp.forces import optimize_forces_pyramid
from dexqp.grasp.metrics import min_norm_point
from dexqp.hand.ik import solve_ik
from dexqp.hand.model import utah_mit_hand
from dexqp.solvers import TOLERANCES, QPResult, cvxpy_routes, recording, solve_qp
from dexqp.solvers.gateway import _checked
from dexqp.solvers.registry import SPARSE_ALWAYS, matrices, matrix_format, split_cvxpy
from dexqp.solvers.tolerances import ACCEPTANCE, Tolerance, backend_options

ALL = list(BACKENDS) + cvxpy_routes()


def _atol(name: str) -> float:
    """|x - x*| accepted: active-set backends are exact up to rounding; interior-point and
    first-order ones stop at their 1e-9 tolerances (x converges like sqrt(gap)); ECOS (the
    QP as an SOCP through a Cholesky factor) and SCS (ADMM, no polishing) a little later."""
    backend = split_cvxpy(name)[0] if split_cvxpy(name) else name
    return {"daqp": 1e-9, "quadprog": 1e-9, "ecos": 1e-5, "scs": 1e-5}.get(backend, 1e-6)


@pytest.mark.parametrize("solver", ALL)
def test_box_constrained_quadratic(solver):
    """min 1/2 |x - c|^2 over -1 <= x <= 1 is separable: x* = clip(c, -1, 1) = (1, -0.3, -1);
    the bound multipliers are z_box = c - x* where a bound is active (qpsolvers' signs:
    > 0 at an upper bound), so the residuals of the answer are zero up to the tolerance."""
    c = np.array([2.0, -0.3, -1.5])
    res = solve_qp(np.eye(3), -c, None, None, -np.ones(3), np.ones(3), solver)
    x_star = np.array([1.0, -0.3, -1.0])
    np.testing.assert_allclose(res.x, x_star, atol=_atol(solver), rtol=0)
    assert res.objective == pytest.approx(0.5 * x_star @ x_star - c @ x_star, abs=1e-5)
    assert res.max_violation <= 1e-6
    assert res.dual_residual <= 10 * _atol(solver) and res.duality_gap <= 10 * _atol(solver)


@pytest.mark.parametrize("solver", ALL)
def test_equality_as_a_pair_of_inequalities(solver):
    """min 1/2 |x - c|^2 s.t. a.x <= beta and -a.x <= -beta (so a.x = beta): the projection
    x* = c - (a.c - beta) / |a|^2 a. With c = (1, 2, 3), a = (1, 1, 1), beta = 3:
    a.c = 6, x* = (0, 1, 2). The same as an equality row A x = b gives the same x*."""
    c = np.array([1.0, 2.0, 3.0])
    a = np.ones(3)
    G, h = np.vstack([a, -a]), np.array([3.0, -3.0])
    x_star = np.array([0.0, 1.0, 2.0])
    pair = solve_qp(np.eye(3), -c, G, h, None, None, solver)
    np.testing.assert_allclose(pair.x, x_star, atol=_atol(solver), rtol=0)
    eq = solve_qp(np.eye(3), -c, None, None, None, None, solver, A=a[None, :], b=[3.0])
    np.testing.assert_allclose(eq.x, x_star, atol=_atol(solver), rtol=0)
    assert eq.dual_residual <= 10 * _atol(solver) and eq.duality_gap <= 10 * _atol(solver)


@pytest.mark.parametrize("solver", ALL)
def test_infeasible_qp_raises_solver_failure(solver):
    """x1 <= -1 and -x1 <= -1 (x1 >= 1): no feasible point."""
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    with pytest.raises(SolverFailure) as err:
        solve_qp(np.eye(2), np.zeros(2), G, np.array([-1.0, -1.0]), None, None, solver)
    assert solver in str(err.value) and "\n" not in str(err.value)


def _solution(P, q, G, h, x, z):
    problem = qpsolvers.Problem(np.asarray(P, float), np.asarray(q, float), G, h)
    return qpsolvers.Solution(problem, found=True, x=np.asarray(x, float), z=z, z_box=None)


def test_residual_checks_reject_what_qpsolvers_residuals_reject():
    """min 1/2 x^2 s.t. x <= 1 has x* = 0, z* = 0. A feasible x = 0.5 with z = 0 has the
    dual residual |x + z| = 0.5; with z = -0.5 the dual residual is 0 but the gap
    |x^2 + h z| = |0.25 - 0.5| = 0.25; x = 2 violates the row by 1. Each is rejected; the
    optimum passes."""
    P, q, G, h = [[1.0]], [0.0], np.array([[1.0]]), np.array([1.0])
    x, obj, primal, dual, gap = _checked("t", _solution(P, q, G, h, [0.0], np.zeros(1)), 1e-6)
    assert (x[0], obj, primal, dual, gap) == (0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(SolverFailure, match="dual residual 5.00e-01"):
        _checked("t", _solution(P, q, G, h, [0.5], np.zeros(1)), 1e-6)
    with pytest.raises(SolverFailure, match="duality gap 2.50e-01"):
        _checked("t", _solution(P, q, G, h, [0.5], np.array([-0.5])), 1e-6)
    with pytest.raises(SolverFailure, match="violates the constraints by 1.00e"):
        _checked("t", _solution(P, q, G, h, [2.0], np.array([0.0])), 1e-6)
    with pytest.raises(SolverFailure, match="non-finite"):
        _checked("t", _solution(P, q, G, h, [np.nan], np.zeros(1)), 1e-6)
    assert ACCEPTANCE.dual < 0.5 and ACCEPTANCE.gap < 0.25


def test_rows_with_infinite_h_do_not_spoil_the_gap():
    """A row x2 <= +inf never binds: the answer of the box QP is the same and its gap is
    finite (qpsolvers' h^T z would be inf * 0 on it)."""
    G = np.array([[0.0, 1.0, 0.0]])
    c = np.array([2.0, -0.3, -1.5])
    res = solve_qp(np.eye(3), -c, G, np.array([np.inf]), -np.ones(3), np.ones(3), "clarabel")
    np.testing.assert_allclose(res.x, [1.0, -0.3, -1.0], atol=1e-6)
    assert np.isfinite(res.duality_gap) and res.duality_gap <= 1e-6


@pytest.mark.parametrize("solver", BACKENDS)
def test_matrices_follow_qpsolvers_lists(solver):
    fmt = matrices(solver)
    assert (fmt in ("sparse", "both")) == (solver in qpsolvers.sparse_solvers)
    assert (fmt in ("dense", "both")) == (solver in qpsolvers.dense_solvers)
    small = "sparse" if solver in SPARSE_ALWAYS else "dense"
    assert matrix_format(solver, 3) == (small if fmt == "both" else fmt)
    assert matrix_format(solver, 10_000) == ("sparse" if fmt == "both" else fmt)


def test_clarabel_route_answers_as_qpsolvers_bit_for_bit():
    """dexqp.solvers.clarabel_route builds the problem qpsolvers builds for Clarabel
    (bounds appended as rows) in one conversion: the same x and multipliers, exactly, with
    and without G, equalities, lower and upper bounds (some infinite)."""
    if "clarabel" not in BACKENDS:
        pytest.skip("needs clarabel")
    import scipy.sparse as sp

    from dexqp.solvers import clarabel_route

    rng = np.random.default_rng(7)
    for trial in range(40):
        n, m, me = int(rng.integers(2, 20)), int(rng.integers(0, 12)), int(rng.integers(0, 3))
        L = rng.normal(size=(n, n))
        G = rng.normal(size=(m, n)) * (rng.random((m, n)) > 0.3)
        ub = rng.random(n) + 0.1
        ub[rng.random(n) < 0.3] = np.inf
        problem = qpsolvers.Problem(
            sp.csc_matrix(L @ L.T + 1e-3 * np.eye(n)),
            rng.normal(size=n),
            sp.csc_matrix(G) if m else None,
            rng.random(m) + 0.1 if m else None,
            sp.csc_matrix(rng.normal(size=(me, n))) if me else None,
            np.zeros(me) if me else None,
            -rng.random(n) - 0.1 if trial % 3 else None,
            ub if trial % 4 else None,
        )
        ref = qpsolvers.solve_problem(problem, solver="clarabel", tol_feas=1e-9)
        got = clarabel_route.solve_problem(problem, tol_feas=1e-9)
        assert got.found == ref.found and got.obj == ref.obj
        for key in ("x", "y", "z", "z_box"):
            np.testing.assert_array_equal(getattr(got, key), getattr(ref, key), err_msg=key)
        assert (got.primal_residual(), got.dual_residual()) == (
            ref.primal_residual(),
            ref.dual_residual(),
        )


def test_clarabel_route_dense_matrices_give_the_same_answer():
    """P and G handed as dense arrays (the gateway's clarabel path): their CSC form is the
    one scipy makes (zeros and -0.0 dropped, rows ascending) and the answer is that of the
    sparse problem, bit for bit."""
    if "clarabel" not in BACKENDS:
        pytest.skip("needs clarabel")
    import scipy.sparse as sp

    from dexqp.solvers import clarabel_route

    rng = np.random.default_rng(11)
    for trial in range(30):
        n, m = int(rng.integers(2, 25)), int(rng.integers(0, 15))
        L = rng.normal(size=(n, n)) * (rng.random((n, n)) > 0.5)
        P = L @ L.T + 1e-3 * np.eye(n)
        G = rng.normal(size=(m, n)) * (rng.random((m, n)) > 0.4)
        G[G == 0] = -0.0 if trial % 2 else 0.0
        for M in (P, G):
            ref, got = sp.csc_matrix(M), clarabel_route._csc(M)
            assert got.shape == ref.shape
            for key in ("indptr", "indices", "data"):
                np.testing.assert_array_equal(getattr(got, key), getattr(ref, key))
        q, h = rng.normal(size=n), rng.random(m) + 0.1
        lb, ub = -rng.random(n) - 0.1, np.where(rng.random(n) < 0.3, np.inf, rng.random(n) + 0.1)
        Gs = sp.csc_matrix(G) if m else None
        sparse = qpsolvers.Problem(sp.csc_matrix(P), q, Gs, h if m else None, lb=lb, ub=ub)
        dense = qpsolvers.Problem(P, q, G if m else None, h if m else None, lb=lb, ub=ub)
        ref = clarabel_route.solve_problem(sparse)
        got = clarabel_route.solve_problem(dense)
        for key in ("x", "z", "z_box"):
            np.testing.assert_array_equal(getattr(got, key), getattr(ref, key), err_msg=key)
        via = solve_qp(P, q, G if m else None, h if m else None, lb, ub, "clarabel", tol=None)
        np.testing.assert_array_equal(via.x, ref.x)


def test_clarabel_route_stacked_rows_are_the_dense_stacks_csc():
    """The CSC arrays of ``[top; -I; I]`` built from top's entries and the identity rows'
    (clarabel_route._stacked_csc) are scipy's of the dense stack, entry for entry, with
    either identity block or none, zeros and -0.0 in top, and an empty top."""
    import scipy.sparse as sp

    from dexqp.solvers import clarabel_route

    rng = np.random.default_rng(5)
    for trial in range(40):
        n, r = int(rng.integers(1, 12)), int(rng.integers(0, 9))
        top = rng.normal(size=(r, n)) * (rng.random((r, n)) > 0.5)
        top[top == 0] = -0.0 if trial % 2 else 0.0
        lower, upper = bool(trial % 3), bool(trial % 4)
        dense = np.vstack([top] + [-np.eye(n)] * lower + [np.eye(n)] * upper)
        ref = sp.csc_matrix(dense)
        got = clarabel_route._stacked_csc(top, lower, upper)
        assert got.shape == ref.shape
        for key in ("indptr", "indices", "data"):
            a, b = getattr(got, key), getattr(ref, key)
            assert a.dtype == b.dtype, key
            np.testing.assert_array_equal(a, b, err_msg=key)
        np.testing.assert_array_equal(got.to_scipy().toarray(), dense)


def test_backend_warnings_reach_the_caller():
    """Clarabel's wrapper warns on an infeasible QP; the gateway does not filter it."""
    if "clarabel" not in BACKENDS:
        pytest.skip("needs clarabel")
    G = np.array([[1.0], [-1.0]])
    with pytest.warns(UserWarning, match="PrimalInfeasible"), pytest.raises(SolverFailure):
        solve_qp(np.eye(1), np.zeros(1), G, np.array([-1.0, -1.0]), None, None, "clarabel")


def test_one_tolerance_table():
    """The step asks 1e-9 of everything; the pyramid forces keep their tight gap; the
    minimum-norm point 1e-12; IK the backends' defaults; OSQP gets ``polishing`` (the
    option's name since OSQP 1.0), never the deprecated ``polish``."""
    assert backend_options("clarabel", TOLERANCES["step"]) == {
        "tol_feas": 1e-9,
        "tol_gap_abs": 1e-9,
        "tol_gap_rel": 1e-9,
    }
    assert backend_options("clarabel", 1e-9) == backend_options("clarabel", TOLERANCES["step"])
    assert backend_options("clarabel", TOLERANCES["forces"]) == {
        "tol_feas": 1e-10,
        "tol_gap_abs": 1e-12,
        "tol_gap_rel": 1e-12,
    }
    assert backend_options("clarabel", TOLERANCES["min_norm"])["tol_feas"] == 1e-12
    assert backend_options("daqp", TOLERANCES["ik"]) == {}
    for tol in (TOLERANCES["step"], TOLERANCES["forces"]):
        osqp = backend_options("osqp", tol)
        assert osqp["polishing"] is True and "polish" not in osqp
        assert osqp["max_iter"] == tol.max_iter
        assert backend_options("scs", tol)["max_iters"] == 5 * tol.max_iter
    assert "raise_error" not in backend_options("osqp", 1e-9, route="cvxpy")
    assert backend_options("quadprog", Tolerance(1e-9, 1e-9)) == {}


def test_import_loads_no_cvxpy_qpsolvers_or_scipy():
    code = (
        "import sys, dexqp.solvers; "
        "print(sorted(m for m in ('cvxpy', 'qpsolvers', 'scipy', 'clarabel') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# -- the package's QPs go through the gateway ------------------------------------------


def test_min_norm_point_routes_through_the_gateway():
    """conv{(1, 1), (1, -1)}: the nearest point to the origin is (1, 0), lam = (1/2, 1/2)."""
    with recording("min_norm") as log, recording() as steps:
        x = min_norm_point([[1.0, 1.0], [1.0, -1.0]])
    np.testing.assert_allclose(x, [1.0, 0.0], atol=1e-12)
    (res,) = log
    assert isinstance(res, QPResult) and res.solver == "clarabel" and not steps
    np.testing.assert_allclose(res.x, [0.5, 0.5], atol=1e-9)


def test_pyramid_forces_route_through_the_gateway():
    """Two sites at x = -+1 with outward normals -+x (t1 = z) hold a 1 N weight, mu = 0.5:
    the least-norm forces lift 0.5 N each and squeeze with f_n = 0.5 / mu = 1 N, i.e.
    f = -n + 0.5 z, exactly on the edge phi = 0 of the k = 4 pyramid (inscribed in the
    cone, so the pyramid's optimum is the cone's): J = 2 (1 + 0.25) = 2.5 N^2."""
    P = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    N = P.copy()
    T1 = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    T2 = np.cross(N, T1)
    w_ext = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    with recording("forces") as log, recording("step", "ik", "min_norm") as others:
        sol = optimize_forces_pyramid(Contacts(P, N, T1, T2), 0.5, np.zeros(3), w_ext, k=4)
    (res,) = log
    assert isinstance(res, QPResult) and res.solver == "clarabel" and not others
    np.testing.assert_allclose(sol.forces, -N + [0.0, 0.0, 0.5], atol=1e-6)
    assert sol.objective == pytest.approx(2.5, abs=1e-6)


@pytest.mark.parametrize("solver", ["daqp", "clarabel"])
def test_ik_routes_every_step_through_the_gateway(solver):
    if solver not in BACKENDS:
        pytest.skip(f"{solver} is not installed")
    hand = utah_mit_hand()
    q0 = hand.configuration(joints=0.5 * (hand.lower + hand.upper))
    target_q = hand.configuration(joints=0.45 * hand.lower + 0.55 * hand.upper)
    with recording("ik") as log, recording() as steps:
        res = solve_ik(hand, q0, hand.fingertip_positions(target_q), solver=solver)
    assert res.converged
    assert len(log) == res.iterations and all(isinstance(r, QPResult) for r in log)
    assert {r.solver for r in log} == {solver} and not steps


def test_nested_recorders_of_the_same_purposes_end_in_any_order_of_equal_logs():
    """Two recorders whose logs are equal (both empty) are told apart by identity: the
    inner one's exit removes the inner one, and the outer one still records after it."""
    from dexqp.solvers.gateway import _RECORDERS, recording

    before = len(_RECORDERS)
    with recording("step", "ik") as outer:
        with recording("ik") as inner:
            with recording("step", "ik") as twin:
                pass
            assert inner == [] and twin == []
        assert len(_RECORDERS) == before + 1 and _RECORDERS[-1][0] is outer
    assert len(_RECORDERS) == before
