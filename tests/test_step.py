"""The step QP: its matrices against the documented formula, its linearisation
against finite differences, the two formulations against each other, the sum of its
terms and a saved problem."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import BACKENDS
from test_state import RHO, sphere_state

from dexqp.grasp.wrench_set import DIRECTIONS, support
from dexqp.planning.step import StepProblem, build_step, solve_step
from dexqp.planning.terms import Regularisation, StepPoint, TaskDeficiency, TrustRegion

W12 = np.linspace(1.0, 2.0, 12)


def test_matrices_match_documented_formula():
    free = np.array([True, False, True])
    reg, margin, radius = 1e-3, 1e-4, 0.004
    state = sphere_state(free=free, weights=W12, radius=radius, margin=margin, regularization=reg)
    t, w = state.targets, W12
    qp = build_step(state)
    rng = np.random.default_rng(1)
    nf = 2
    for _ in range(10):
        y = rng.normal(size=2 * nf) * 0.05
        sigma = np.abs(rng.normal(size=12))
        x = np.r_[y, sigma]
        # 1/2 x^T P x + q^T x = sum_j w_j sigma_j^2 + reg |y|^2
        assert 0.5 * x @ qp.P @ x + qp.q @ x == pytest.approx(w @ sigma**2 + reg * y @ y)
        # G x <= h  <=>  sigma_j >= t_j + margin - h_j(y)
        hy = qp.base + qp.slope @ y
        np.testing.assert_allclose(qp.G @ x - qp.h, (t + margin - hy) - sigma, atol=1e-12)
    np.testing.assert_allclose(qp.ub[: 2 * nf], radius / RHO)
    np.testing.assert_allclose(qp.lb[2 * nf :], 0.0)
    np.testing.assert_allclose(qp.base, support(state.W, DIRECTIONS))
    assert qp.slope.shape == (12, 2 * nf)
    np.testing.assert_allclose(qp.P, qp.F.T @ qp.F)


def test_slope_is_the_derivative_of_the_support():
    state = sphere_state(seed=4, radius=0.01, margin=0.0, regularization=0.0)
    ctx, pts = state.context, state.sites
    qp = build_step(state)
    h = 1e-7
    for i in range(3):
        for a in range(2):
            e = np.zeros(2)
            e[a] = h
            moved = list(pts)
            moved[i] = ctx.problem.surface.move(pts[i], e)
            hp = ctx.supports(moved)
            moved[i] = ctx.problem.surface.move(pts[i], -e)
            hm = ctx.supports(moved)
            fd = (hp - hm) / (2 * h)
            # y = ds / rho: d h / d y = rho d h / d s
            np.testing.assert_allclose(qp.slope[:, 2 * i + a], RHO * fd, atol=1e-5)


def test_predicted_objective_at_zero_is_the_true_objective():
    state = sphere_state(seed=2, weights=W12)
    qp = build_step(state)
    true = W12 @ np.maximum(0.0, 0.5 - support(state.W, DIRECTIONS)) ** 2
    assert qp.predicted_objective(np.zeros((3, 2))) == pytest.approx(true, rel=1e-14)
    assert qp.predicted_objective(np.zeros((3, 2))) == pytest.approx(state.merit, rel=1e-14)


@pytest.mark.parametrize(
    "solver", [b for b in ("clarabel", "osqp", "proxqp", "daqp") if b in BACKENDS]
)
def test_forces_formulation_steps_like_support(solver):
    free = np.array([True, True, False])
    kw = dict(seed=7, free=free, weights=W12, radius=0.003, margin=1e-4, regularization=1e-6)
    a = build_step(sphere_state(formulation="support", **kw))
    b = build_step(sphere_state(formulation="forces", **kw))
    assert b.n_lambda == 12 * 3 * 4
    ds_a, ra = solve_step(a, solver)
    ds_b, rb = solve_step(b, solver)
    assert ra.objective == pytest.approx(rb.objective, rel=1e-4, abs=1e-8)
    assert a.predicted_objective(ds_a) == pytest.approx(
        b.predicted_objective(ds_b), rel=1e-3, abs=1e-8
    )


def test_step_respects_trust_region_and_fixed_sites():
    state = sphere_state(seed=3, free=[False, True, False], radius=0.002)
    qp = build_step(state)
    ds, _ = solve_step(qp, "clarabel")
    assert ds.shape == (1, 2)
    assert np.all(np.abs(ds) <= 0.002 + 1e-15)


def test_the_step_is_the_sum_of_its_terms():
    """Each term's cost, rows and bounds, added up by hand, give the assembled QP."""
    state = sphere_state(seed=6, weights=W12, radius=0.004, margin=2e-4, regularization=1e-3)
    terms = [TaskDeficiency(W12, 2e-4, kappa=0.3), Regularisation(1e-3), TrustRegion()]
    qp = build_step(state, terms)
    assert qp.terms == ("TaskDeficiency", "Regularisation", "TrustRegion")
    point = StepPoint.at(state)
    parts = [t.contribute(point) for t in terms]
    x = np.random.default_rng(0).normal(size=qp.q.size)
    cost = sum(
        0.5 * x @ (c.diagonal * x) + (0 if c.linear is None else c.linear @ x)
        for c in parts
        if c.diagonal is not None
    )
    assert 0.5 * x @ qp.P @ x + qp.q @ x == pytest.approx(cost, rel=1e-13)
    np.testing.assert_array_equal(qp.G, parts[0].G)
    np.testing.assert_array_equal(qp.lb, np.maximum(parts[0].lb, parts[2].lb))
    np.testing.assert_array_equal(qp.ub, np.minimum(parts[0].ub, parts[2].ub))
    assert qp.linear_weight == 0.3


def test_a_saved_step_is_solved_as_it_was(tmp_path):
    state = sphere_state(seed=8, weights=W12, free=[True, False, True], radius=0.003)
    qp = build_step(state)
    path = qp.save(tmp_path / "step")
    again = StepProblem.load(path)
    for name in ("P", "F", "q", "G", "h", "lb", "ub", "base", "slope", "thresholds"):
        np.testing.assert_array_equal(getattr(again, name), getattr(qp, name))
    assert again.terms == qp.terms
    assert (again.n_free, again.rho, again.formulation) == (qp.n_free, qp.rho, qp.formulation)
    ds, res = solve_step(qp, "clarabel")
    ds2, res2 = solve_step(again, "clarabel")
    np.testing.assert_array_equal(ds, ds2)
    assert again.predicted_objective(ds2) == qp.predicted_objective(ds)
