"""Every installed QP backend and cvxpy route on QPs with known answers, and on a whole plan.

The answers are analytic (worked out in each test's docstring); the per-backend tolerance
table says how close each family gets at dexqp's tolerance (1e-9): active-set methods
solve the KKT system exactly (rounding only), interior-point methods stop at a small
duality gap, first-order (ADMM) methods are accurate to about their eps after polishing.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import BACKENDS, TASKS

from dexqp.errors import SolverFailure, SolverNotFound
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import plan
from dexqp.solvers import (
    QPResult,
    check_solver,
    cvxpy_route,
    cvxpy_routes,
    describe_solvers,
    format_solvers,
    recording,
    registry,
    solve_qp,
    solve_with_policy,
)
from dexqp.solvers.cvxpy_route import CvxpyStepSolver
from dexqp.solvers.registry import BACKEND_INFO, matrices, matrix_format

ROUTES = cvxpy_routes()
ALL = list(BACKENDS) + ROUTES

#: |x - x*|_inf accepted per backend on the analytic QPs (at dexqp's tolerance 1e-9)
X_TOL = {
    "daqp": 1e-9,  # active set: exact up to rounding
    "quadprog": 1e-9,
    "highs": 1e-6,  # active set, but its feasibility tolerances are 1e-9 absolute
    "clarabel": 1e-6,  # interior point: x converges like sqrt(gap)
    "piqp": 1e-6,
    "ecos": 1e-6,
    "proxqp": 1e-6,  # augmented Lagrangian, eps_abs 1e-9 on the residuals
    "osqp": 1e-6,  # ADMM + polishing
    "scs": 1e-6,  # ADMM, no polishing
}


def x_tol(name: str) -> float:
    split = registry.split_cvxpy(name)
    return X_TOL.get(split[0] if split else name, 1e-5)


# -- analytic QPs ----------------------------------------------------------------------


def box_lsq():
    """min sum_i d_i/2 (x_i - c_i)^2 over lb <= x <= ub: separable, so x* = clip(c).

    d = (1, 2, 4, 0.5), c = (2, -3, 0.25, 0.7), lb = (-1, -1, -1, -inf),
    ub = (1, 1, 1, 0.5): x* = (1, -1, 0.25, 0.5); with P = diag(d), q = -d c the QP
    objective is 1/2 x*^T P x* + q^T x* = sum d_i (x_i^2 / 2 - c_i x_i) = -9.6... (below).
    """
    d = np.array([1.0, 2.0, 4.0, 0.5])
    c = np.array([2.0, -3.0, 0.25, 0.7])
    lb = np.array([-1.0, -1.0, -1.0, -np.inf])
    ub = np.array([1.0, 1.0, 1.0, 0.5])
    x = np.array([1.0, -1.0, 0.25, 0.5])
    obj = float(np.sum(d * (0.5 * x**2 - c * x)))
    return np.diag(d), -d * c, None, None, lb, ub, x, obj


def halfplane():
    """min (x1 - 1)^2 + (x2 - 2)^2 + 1/2 (x3 - 1/2)^2
    s.t. x1 + x2 <= 1, x1 - x2 <= 0, -2 <= x1, x2 <= 2, x3 >= 0.

    The unconstrained minimiser (1, 2, 1/2) violates x1 + x2 <= 1; projecting (1, 2) on
    that line gives (0, 1), where the gradient (2 x1 - 2, 2 x2 - 4) = (-2, -2) = -2 (1, 1):
    multiplier 2 > 0 on the first row, the second row (-1 <= 0) and the box are inactive,
    so x* = (0, 1, 1/2) (KKT, unique since P > 0). P = diag(2, 2, 1), q = (-2, -4, -1/2):
    objective 1/2 x*^T P x* + q^T x* = (0 + 1 + 1/8) - (0 + 4 + 1/4) = -3.125.
    """
    P = np.diag([2.0, 2.0, 1.0])
    q = np.array([-2.0, -4.0, -0.5])
    G = np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0]])
    h = np.array([1.0, 0.0])
    lb = np.array([-2.0, -2.0, 0.0])
    ub = np.array([2.0, 2.0, np.inf])
    return P, q, G, h, lb, ub, np.array([0.0, 1.0, 0.5]), -3.125


def infeasible():
    """x1 + x2 <= -5 with -2 <= x <= 2: x1 + x2 >= -4 > -5, no feasible point."""
    P, q, G, h, lb, ub, _, _ = halfplane()
    return P, q, G[:1], np.array([-5.0]), lb, ub


@pytest.mark.parametrize("solver", ALL)
@pytest.mark.parametrize("case", [box_lsq, halfplane])
def test_analytic_answer(solver, case):
    P, q, G, h, lb, ub, x_star, obj = case()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no conversion notices: each backend gets its format
        res = solve_qp(P, q, G, h, lb, ub, solver)
    assert isinstance(res, QPResult) and res.solver == solver
    np.testing.assert_allclose(res.x, x_star, atol=x_tol(solver), rtol=0)
    assert res.objective == pytest.approx(obj, abs=10 * x_tol(solver))
    # feasibility, computed independently of the backend's max_violation
    viol = max(0.0, np.max(lb - res.x), np.max(res.x - ub))
    if G is not None:
        viol = max(viol, np.max(G @ res.x - h))
    assert viol <= 1e-6 and res.max_violation == pytest.approx(viol, abs=1e-15)
    assert res.solve_time_s > 0 and res.build_time_s >= 0
    assert res.iterations is None or res.iterations >= 0


@pytest.mark.parametrize("solver", ALL)
def test_warm_start_does_not_change_the_answer(solver):
    P, q, G, h, lb, ub, x_star, _ = halfplane()
    cold = solve_qp(P, q, G, h, lb, ub, solver)
    warm = solve_qp(P, q, G, h, lb, ub, solver, initvals=x_star + np.array([0.3, -0.2, 0.4]))
    np.testing.assert_allclose(warm.x, x_star, atol=x_tol(solver), rtol=0)
    np.testing.assert_allclose(warm.x, cold.x, atol=2 * x_tol(solver), rtol=0)
    info = BACKEND_INFO.get(solver)
    if info is not None:
        assert warm.warm_started == info.warm_start


def ill_conditioned(n: int, m: int, seed: int):
    """A seeded QP like the step QPs: P = M diag(1e-4 .. 1) M^T / n (condition ~1e4 and
    more), m random rows with small right-hand sides (several active), the box [-1, 1]."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    P = M @ np.diag(np.logspace(-4, 0, n)) @ M.T / n
    G = rng.normal(size=(m, n))
    return P, 10 * rng.normal(size=n), G, rng.uniform(0.01, 0.1, m), -np.ones(n), np.ones(n)


@pytest.mark.parametrize("solver", ALL)
def test_answer_does_not_depend_on_earlier_solves(solver):
    """The same QP gets the same answer bit for bit whatever was solved before it in the
    process: each target is solved again after QPs of other sizes (which move where the
    heap puts the next solve's workspace). ProxSuite's dense solver failed this (answers
    1e-15 apart on two of these three targets, which a plan amplifies into another grasp),
    hence registry.SPARSE_ALWAYS."""
    for seed in (0, 4, 5):
        target = ill_conditioned(42, 74, seed)
        answers = set()
        for k in (3, 8, 20, 33, 50, 64, 80, 100, 5):
            solve_qp(*ill_conditioned(k, k, k), solver)
            answers.add(solve_qp(*target, solver).x.tobytes())
        assert len(answers) == 1, f"seed {seed}: {len(answers)} different answers"


@pytest.mark.parametrize("solver", ALL)
def test_infeasible_qp_raises_one_line_solver_failure(solver, capfd):
    P, q, G, h, lb, ub = infeasible()
    with pytest.raises(SolverFailure) as err:
        solve_qp(P, q, G, h, lb, ub, solver)
    msg = str(err.value)
    assert solver in msg and "\n" not in msg and len(msg) < 400
    assert err.value.__cause__ is None  # the backend's own exception is not chained in
    out, errtext = capfd.readouterr()
    assert "Traceback" not in out + errtext


@pytest.mark.parametrize("solver", BACKENDS)
def test_sparse_and_dense_input_both_accepted(solver):
    """The caller may hand over either form; the backend gets its own (no warning)."""
    P, q, G, h, lb, ub, x_star, _ = halfplane()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = solve_qp(sp.csc_matrix(P), q, sp.csc_matrix(G), h, lb, ub, solver)
    np.testing.assert_allclose(a.x, x_star, atol=x_tol(solver), rtol=0)
    fmt = matrix_format(solver, 3)
    assert fmt in ("sparse", "dense")
    if matrices(solver) != "both":
        assert fmt == matrices(solver)


# -- names, listing, policy ------------------------------------------------------------


def test_unknown_solver_lists_the_available_ones():
    with pytest.raises(SolverNotFound) as err:
        check_solver("nosuch")
    for name in BACKENDS + ROUTES:
        assert repr(name) in str(err.value)
    with pytest.raises(SolverNotFound, match="cvxpy routes exist for"):
        check_solver("cvxpy-nosuch")
    P, q, G, h, lb, ub, _, _ = halfplane()
    with pytest.raises(SolverNotFound):
        solve_qp(P, q, G, h, lb, ub, "nosuch")


def test_uninstalled_backend_names_its_package():
    missing = [n for n in registry.EXTRAS if n not in BACKENDS]
    if not missing:
        pytest.skip("every backend dexqp knows is installed")
    name = missing[0]
    with pytest.raises(SolverNotFound, match=f"pip install {registry.EXTRAS[name]}"):
        check_solver(name)


def test_check_solver_accepts_the_cvxpy_routes():
    for name in ROUTES + cvxpy_routes(rebuild=True):
        assert check_solver(name) == name


def test_describe_and_format_solvers():
    rows = describe_solvers()
    names = [r["name"] for r in rows]
    assert names[: len(BACKENDS)] == BACKENDS
    assert set(ROUTES) <= set(names)
    for r in rows:
        assert r["kind"] in ("active set", "interior point", "ADMM", "augmented Lagrangian")
        assert r["matrices"] in ("sparse", "dense", "both")
    kinds = {r["name"]: r["kind"] for r in rows}
    for name, kind in [("daqp", "active set"), ("osqp", "ADMM"), ("clarabel", "interior point")]:
        if name in kinds:
            assert kinds[name] == kind
    text = format_solvers()
    assert all(n in text for n in names)


def semidefinite():
    """min (x1 - 1)^2 + (x2 - 2)^2 - x3 s.t. x1 + x2 <= 1, 0 <= x3 <= 1: P = diag(2, 2, 0)
    is singular; x* = (0, 1, 1) (x3 at its upper bound, the rest as in halfplane)."""
    P = np.diag([2.0, 2.0, 0.0])
    q = np.array([-2.0, -4.0, -1.0])
    G = np.array([[1.0, 1.0, 0.0]])
    return P, q, G, np.array([1.0]), np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 1.0])


@pytest.mark.skipif(
    not {"quadprog", "clarabel"} <= set(BACKENDS), reason="needs quadprog and clarabel"
)
def test_policy_falls_back_and_says_why():
    P, q, G, h, lb, ub = semidefinite()
    with pytest.raises(SolverFailure, match="quadprog"):  # quadprog needs P > 0
        solve_qp(P, q, G, h, lb, ub, "quadprog")
    with pytest.raises(SolverFailure, match="quadprog"):
        solve_with_policy(P, q, G, h, lb, ub, "quadprog")
    res = solve_with_policy(P, q, G, h, lb, ub, "quadprog", fallback="clarabel")
    assert res.solver == "clarabel" and res.fallback_reason.startswith("quadprog: ")
    np.testing.assert_allclose(res.x, [0.0, 1.0, 1.0], atol=1e-6)
    ok = solve_with_policy(*halfplane()[:6], "clarabel", fallback="quadprog")
    assert ok.solver == "clarabel" and ok.fallback_reason is None
    Pi, qi, Gi, hi, lbi, ubi = infeasible()
    with pytest.raises(SolverFailure, match="fallback clarabel failed too"):
        solve_with_policy(Pi, qi, Gi, hi, lbi, ubi, "quadprog", fallback="clarabel")


def test_recording_collects_results_and_failures():
    P, q, G, h, lb, ub, _, _ = halfplane()
    with recording() as log:
        solve_qp(P, q, G, h, lb, ub, BACKENDS[0])
        with pytest.raises(SolverFailure):
            solve_qp(*infeasible(), BACKENDS[0])
    assert isinstance(log[0], QPResult) and isinstance(log[1], SolverFailure)
    solve_qp(P, q, G, h, lb, ub, BACKENDS[0])
    assert len(log) == 2


# -- the cvxpy route -------------------------------------------------------------------


@pytest.mark.skipif(not ROUTES, reason="cvxpy with clarabel, osqp or scs is not installed")
def test_cvxpy_problem_is_compiled_once_per_structure():
    cvxpy_route._CVXPY_CACHE.clear()
    name = ROUTES[0]
    P, q, G, h, lb, ub, x_star, _ = halfplane()
    solve_qp(P, q, G, h, lb, ub, name)
    (solver,) = cvxpy_route._CVXPY_CACHE.values()
    assert isinstance(solver, CvxpyStepSolver) and solver.problem.is_dpp()
    # new data, same structure: the same compiled problem answers the new QP. The target
    # moves to (3, 0, 1/2); with both rows active, x1 + x2 = 1 and x1 = x2 give (1/2, 1/2),
    # where grad = (-5, 1) = -2 (1, 1) - 3 (1, -1): multipliers 2, 3 > 0, so that is x*
    q2 = np.array([-6.0, 0.0, -0.5])
    res = solve_qp(P, q2, G, h, lb, ub, name)
    assert len(cvxpy_route._CVXPY_CACHE) == 1 and solver.solves == 2
    np.testing.assert_allclose(res.x, [0.5, 0.5, 0.5], atol=x_tol(name))
    # another structure (x3 bounded above as well) compiles a second problem
    solve_qp(P, q, G, h, lb, np.array([2.0, 2.0, 3.0]), name)
    assert len(cvxpy_route._CVXPY_CACHE) == 2


@pytest.mark.skipif(not ROUTES, reason="cvxpy with clarabel, osqp or scs is not installed")
def test_cvxpy_full_cost_factor():
    """A non-diagonal P = F^T F (F given, or factored from P): halfplane in the variables
    y with x = R y (R a rotation about e3): P = R^T P0 R, q = R^T q0, rows G0 R and the box
    as rows [R; -R] y <= [ub; -lb], so y* = R^T x0* and the objective is unchanged."""
    P0, q0, G0, h, lb, ub, x0, obj = halfplane()
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    P, q, G = R.T @ P0 @ R, R.T @ q0, G0 @ R
    inf = np.full(3, np.inf)
    box = np.vstack([R, -R])  # x3 <= inf becomes the inactive row x3 <= 1e3
    Gb = np.vstack([G, box])
    hb = np.concatenate([h, np.where(np.isfinite(ub), ub, 1e3), -lb])
    for F in (None, np.sqrt(np.diag(P0).reshape(-1, 1)) * R):
        res = solve_qp(P, q, Gb, hb, -inf, inf, ROUTES[0], F=F)
        np.testing.assert_allclose(R @ res.x, x0, atol=10 * x_tol(ROUTES[0]))
        assert res.objective == pytest.approx(obj, abs=1e-5)


# -- whole plans -----------------------------------------------------------------------

#: (example, backend) pairs that do not plan like clarabel, and why (strict xfail: they
#: must disagree, so the table is kept true)
HIGHS = (
    "HiGHS 1.16's QP solver returns 'Solve error' on later step QPs (with any of its "
    "tolerances, presolve off, or solver=qpasm/ipm); five failures in a row stall the plan"
)
EXPECTED_DISAGREEMENT = {
    ("fig3_1_single_site", "highs"): HIGHS,
    ("fig3_2_two_sites", "highs"): HIGHS,
    **{
        (e, b): f"with the hand's clearance rows (dexqp.hand.clearance) {b} converges on"
        " another met grasp, the same status, a few millimetres from clarabel's (the pad"
        " cone and the links' rows are active at the answer, so the backends' tolerances"
        " pick different corners: measured 1.8 mm on the sphere with highs, in 11 steps"
        " against clarabel's 14; osqp within 0.1 mm since the pads are the distal end"
        " spheres, before 12 mm; proxqp 0.73 mm, the same in every process state since its"
        " sparse solver is called: registry.SPARSE_ALWAYS)"
        for e, b in (("utah_mit_sphere", "highs"),)
    },
}
EXAMPLES = ("fig3_1_single_site", "fig3_2_two_sites", "utah_mit_sphere", "utah_mit_mesh")
#: the egg hand example's whole plans on every backend take minutes (136 s for the
#: eleven on the shared 2-core machine; every backend within 1 mm of clarabel since the
#: pads are planned on the egg's offset surface, before 2-69 mm on seven of them): marked
#: slow, run by ``python -m pytest -q -m slow`` (README). The sphere hand example's
#: plans (2-10 s each, about 50 s for all eleven with the reference, measured on the
#: shared 2-core machine) stay in the default run.
SLOW_EXAMPLES = ("utah_mit_mesh",)


@pytest.fixture(scope="module")
def reference_plans():
    return {}


def _reference(cache, example):
    if example not in cache:
        cache[example] = plan(
            load_task(TASKS / f"{example}.toml").with_solver("clarabel"), analyse=False
        )
    return cache[example]


@pytest.mark.parametrize(
    "example,solver",
    [
        pytest.param(
            e,
            b,
            marks=(
                [pytest.mark.xfail(strict=True, reason=EXPECTED_DISAGREEMENT[e, b])]
                if (e, b) in EXPECTED_DISAGREEMENT
                else []
            )
            + ([pytest.mark.slow] if e in SLOW_EXAMPLES else []),
        )
        for e in EXAMPLES
        for b in ALL
        if b != "clarabel"
    ],
)
def test_each_backend_plans_the_examples_like_clarabel(example, solver, reference_plans):
    if "clarabel" not in BACKENDS:
        pytest.skip("the reference backend clarabel is not installed")
    ref = _reference(reference_plans, example)
    r = plan(load_task(TASKS / f"{example}.toml").with_solver(solver), analyse=False)
    assert r.status == ref.status
    dev = np.max(np.linalg.norm(r.positions() - ref.positions(), axis=1))
    assert dev <= 1e-3
    assert abs(r.objective - ref.objective) <= 1e-5


def _same_plan(a, b) -> bool:
    """Two plans are the same bit for bit: status, step counts, every state's sites."""
    return (
        a.status == b.status
        and a.iterations == b.iterations
        and a.rejected_steps == b.rejected_steps
        and len(a.history) == len(b.history)
        and all(np.array_equal(x.sites, y.sites) for x, y in zip(a.history, b.history))
        and np.array_equal(a.positions(), b.positions())
        and (a.q is None) == (b.q is None)
        and (a.q is None or np.array_equal(a.q, b.q))
    )


@pytest.mark.parametrize(
    "example,solver", [("utah_mit_sphere", "proxqp"), ("fig3_2_two_sites", "cvxpy-scs")]
)
def test_a_plan_does_not_depend_on_what_ran_before(example, solver):
    """The same task planned twice in one process, with another backend's plan between,
    gives the same plan bit for bit (before: proxqp's dense solver answered by where the
    heap put its workspace, and the cvxpy routes warm-started a cached problem from the
    last plan's answer: the sphere's proxqp plans ended 0.07 or 9.3 mm from clarabel's)."""
    if solver not in ALL or "clarabel" not in BACKENDS:
        pytest.skip(f"needs {solver} and clarabel")
    task = load_task(TASKS / f"{example}.toml")
    first = plan(task.with_solver(solver), analyse=False)
    other = plan(task.with_solver("clarabel"), analyse=False)
    again = plan(task.with_solver(solver), analyse=False)
    assert _same_plan(first, again)
    assert _same_plan(other, plan(task.with_solver("clarabel"), analyse=False))
