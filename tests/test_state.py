"""The plan state: evaluate's values against independent computations, its bound, its
change of targets and its history entry."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TASKS, random_points

from dexqp.errors import SingularJacobian
from dexqp.geometry.analytic import Sphere
from dexqp.grasp.contact import primitive_wrenches
from dexqp.grasp.wrench_set import DIRECTIONS
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import Planner
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task
from dexqp.planning.starts import project_starts
from dexqp.planning.state import PlanContext, evaluate

MU, K, RHO = 0.5, 4, 0.05


def sphere_state(
    n=3,
    seed=0,
    free=None,
    weights=None,
    radius=0.01,
    margin=1e-4,
    regularization=1e-6,
    formulation="support",
    robustness=0.5,
):
    """A state of sites on a sphere of radius 0.05 m (c = 0, rho = 0.05 m), with its
    context: the test case of the step and of the terms."""
    surface = Sphere(0.05)
    pts = random_points(surface, n, seed)
    free = np.ones(n, bool) if free is None else np.asarray(free, bool)
    w = np.ones(12) if weights is None else np.asarray(weights, float)
    problem = GraspProblem(
        surface,
        Task(
            robustness,
            weights_positive=tuple(w[:6]),
            weights_negative=tuple(w[6:]),
            min_epsilon=0.0,  # the twelve axes alone (the epsilon term: test_epsilon.py)
        ),
        ContactModel(MU, K, torque_scale=RHO, center_of_mass=(0.0, 0.0, 0.0)),
        tuple(SiteSpec(f"s{i}", p.position, not f) for i, (p, f) in enumerate(zip(pts, free))),
        PlannerSettings(margin=margin, regularization=regularization, formulation=formulation),
    )
    ctx = PlanContext.from_problem(problem)
    return evaluate(ctx, pts, None, ctx.thresholds, radius, "start")


def independent_supports(pts):
    """h_j = sum_i max(0, max_k d_j . w_ik), from primitive_wrenches alone."""
    W = primitive_wrenches(
        [p.position for p in pts],
        [p.normal for p in pts],
        [p.t1 for p in pts],
        [p.t2 for p in pts],
        MU,
        K,
        np.zeros(3),
        RHO,
    )
    proj = np.einsum("jd,nkd->jnk", DIRECTIONS, W)
    return np.maximum(proj.max(axis=2), 0.0).sum(axis=1)


def test_evaluate_without_a_hand():
    w = np.linspace(1.0, 2.0, 12)
    state = sphere_state(weights=w, seed=5)
    h = independent_supports(state.sites)
    np.testing.assert_allclose(state.supports, h, rtol=1e-13, atol=1e-15)
    t = np.full(12, 0.5)
    delta = np.maximum(0.0, t - h)
    np.testing.assert_allclose(state.deficiency, delta, atol=1e-14)
    assert state.objective == pytest.approx(w @ delta**2, rel=1e-12)
    # no hand: the merit is the objective, no penalty, no manipulability error
    assert state.manipulability_error == 0.0
    assert state.merit == pytest.approx(state.objective, rel=1e-14)
    assert state.thresholds_met == bool(np.all(h >= t - 1e-6))
    assert state.origin == "start" and state.radius == 0.01


def test_raised_targets_change_deficiency_and_merit_not_objective():
    state = sphere_state(seed=2)
    boost = float(state.supports.max())  # every raised target above its support
    raised = state.retargeted(state.targets + boost, radius=0.02)
    np.testing.assert_array_equal(raised.supports, state.supports)
    np.testing.assert_allclose(raised.deficiency, 0.5 + boost - state.supports, rtol=1e-14)
    assert raised.objective == state.objective  # Phi is against the thresholds
    assert raised.merit == pytest.approx(float(np.sum(raised.deficiency**2)), rel=1e-14)
    assert raised.merit > state.merit
    assert raised.radius == 0.02 and not raised.targets_met


def test_history_entry_reads_the_state():
    state = sphere_state(seed=1)
    e = state.history_entry(7, 1e-3, 2e-4)
    assert (e.iteration, e.step_norm, e.solve_time_s, e.kind) == (7, 1e-3, 2e-4, "start")
    assert e.objective == state.objective
    np.testing.assert_array_equal(e.sites, np.stack([p.position for p in state.sites]))
    with pytest.raises(ValueError, match="origin"):
        evaluate(state.context, state.sites, None, state.targets, 0.01, "guess")


def test_derivatives_are_the_wrenches_derivatives():
    state = sphere_state(seed=3)
    assert state.dW is None
    d = state.with_derivatives()
    assert d.dW.shape == (3, K, 6, 2)
    np.testing.assert_array_equal(d.W, state.W)
    assert d.with_derivatives() is d


@pytest.fixture(scope="module")
def hand_case():
    problem = load_task(TASKS / "utah_mit_sphere.toml")
    pts = project_starts(problem)
    q = Planner(problem).initial_configuration(pts)
    return problem, pts, q


def test_evaluate_with_a_hand(hand_case):
    """merit = sum w delta^2 + kappa sum w delta + lambda_m |r|^2, the error recomputed
    from the hand's manipulability residual."""
    problem, pts, q = hand_case
    ctx = PlanContext.from_problem(problem)
    targets = ctx.thresholds + 0.2  # some deficiency, so that the penalty counts
    state = evaluate(ctx, pts, q, targets, 0.01, "start")
    setup = problem.hand
    hm = setup.manipulability(q, pts, problem.contact.friction)
    manip = setup.manipulability_weight * float(hm.r @ hm.r)
    assert state.manipulability_error == pytest.approx(manip, rel=1e-10)
    w, d = ctx.weights, state.deficiency
    assert np.any(d > 0)
    expected = w @ d**2 + setup.task_priority * (w @ d) + manip
    assert state.merit == pytest.approx(expected, rel=1e-12)
    # a bound below the task part: the hand's error is not computed, the merit is inf
    skipped = evaluate(ctx, pts, q, targets, 0.01, "qp", bound=0.5 * float(w @ d**2))
    assert skipped.manipulability_error == np.inf and skipped.merit == np.inf


def test_singular_posture_is_never_a_better_state(hand_case, monkeypatch):
    problem, pts, q = hand_case
    ctx = PlanContext.from_problem(problem)

    def singular(*args, **kwargs):
        raise SingularJacobian("finger index: singular")

    monkeypatch.setattr(type(problem.hand), "error", singular)
    state = evaluate(ctx, pts, q, ctx.thresholds, 0.01, "qp")
    assert state.merit == np.inf
    with pytest.raises(SingularJacobian):
        evaluate(ctx, pts, q, ctx.thresholds, 0.01, "start", strict=True)
