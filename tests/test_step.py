"""The step QP: its matrices against the documented formula, its linearisation
against finite differences, and the two formulations against each other."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import BACKENDS, random_points

from dexqp.geometry.analytic import Sphere
from dexqp.grasp.contact import wrenches_at
from dexqp.grasp.wrench_set import DIRECTIONS, support
from dexqp.planning.step import build_step, solve_step

MU, K, RHO = 0.5, 4, 0.05
C = np.zeros(3)


def setup(n=3, seed=0):
    s = Sphere(0.05)
    pts = random_points(s, n, seed)
    W, dW = wrenches_at(pts, MU, K, C, RHO)
    t = np.full(12, 0.5)
    w = np.linspace(1.0, 2.0, 12)
    return s, pts, W, dW, t, w


def test_matrices_match_documented_formula():
    s, pts, W, dW, t, w = setup()
    free = np.array([True, False, True])
    reg, margin, radius = 1e-3, 1e-4, 0.004
    qp = build_step(W, dW, free, t, w, RHO, radius, margin, reg)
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
    np.testing.assert_allclose(qp.base, support(W, DIRECTIONS))
    assert qp.slope.shape == (12, 2 * nf)


def test_slope_is_the_derivative_of_the_support():
    s, pts, W, dW, t, w = setup(seed=4)
    free = np.ones(3, bool)
    qp = build_step(W, dW, free, t, w, RHO, 0.01, 0.0, 0.0)
    h = 1e-7
    for i in range(3):
        for a in range(2):
            e = np.zeros(2)
            e[a] = h
            moved = list(pts)
            moved[i] = s.move(pts[i], e)
            Wp, _ = wrenches_at(moved, MU, K, C, RHO, derivatives=False)
            moved[i] = s.move(pts[i], -e)
            Wm, _ = wrenches_at(moved, MU, K, C, RHO, derivatives=False)
            fd = (support(Wp, DIRECTIONS) - support(Wm, DIRECTIONS)) / (2 * h)
            # y = ds / rho: d h / d y = rho d h / d s
            np.testing.assert_allclose(qp.slope[:, 2 * i + a], RHO * fd, atol=1e-5)


def test_predicted_objective_at_zero_is_the_true_objective():
    s, pts, W, dW, t, w = setup(seed=2)
    qp = build_step(W, dW, np.ones(3, bool), t, w, RHO, 0.01, 1e-4, 1e-6)
    true = w @ np.maximum(0.0, t - support(W, DIRECTIONS)) ** 2
    assert qp.predicted_objective(np.zeros((3, 2))) == pytest.approx(true, rel=1e-14)


@pytest.mark.parametrize(
    "solver", [b for b in ("clarabel", "osqp", "proxqp", "daqp") if b in BACKENDS]
)
def test_forces_formulation_steps_like_support(solver):
    s, pts, W, dW, t, w = setup(seed=7)
    free = np.array([True, True, False])
    a = build_step(W, dW, free, t, w, RHO, 0.003, 1e-4, 1e-6, "support")
    b = build_step(W, dW, free, t, w, RHO, 0.003, 1e-4, 1e-6, "forces")
    assert b.n_lambda == 12 * 3 * K
    ds_a, ra = solve_step(a, solver)
    ds_b, rb = solve_step(b, solver)
    assert ra.objective == pytest.approx(rb.objective, rel=1e-4, abs=1e-8)
    assert a.predicted_objective(ds_a) == pytest.approx(
        b.predicted_objective(ds_b), rel=1e-3, abs=1e-8
    )


def test_step_respects_trust_region_and_fixed_sites():
    s, pts, W, dW, t, w = setup(seed=3)
    free = np.array([False, True, False])
    qp = build_step(W, dW, free, t, w, RHO, 0.002, 1e-4, 1e-6)
    ds, _ = solve_step(qp, "clarabel")
    assert ds.shape == (1, 2)
    assert np.all(np.abs(ds) <= 0.002 + 1e-15)
