"""What a converged site-only plan meets (:func:`dexqp.planning.strategies.meets_task`).

Checked against the criteria computed apart (the supports along the task's directions,
the signed epsilon's hull, the closure LP, the passive-hold SOCP) on random site sets of
a sphere, on sites that meet the thresholds but not the hold, and on the planner's own
converged and stalled answers.
"""

from __future__ import annotations

import numpy as np
import pytest

from dexqp import plan
from dexqp.grasp.epsilon import signed_epsilon
from dexqp.grasp.internal_forces import passive_hold_margin
from dexqp.grasp.metrics import force_closure
from dexqp.grasp.wrench_set import support
from dexqp.io.taskfile import problem_from_table
from dexqp.planning.state import PlanContext
from dexqp.planning.strategies import meets_task

TETRA = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) / np.sqrt(3)
R = 0.03


def sphere_problem(robustness=0.3, hold=0.5, min_epsilon=0.05, normals=TETRA):
    table = {
        "name": "met",
        "object": {"type": "sphere", "radius": R},
        "contact": {"friction": 0.5},
        "task": {"robustness": robustness, "hold": hold, "min_epsilon": min_epsilon},
        "planner": {"metrics_linf": "never"},
        "sites": [{"name": f"s{i}", "start": (R * v).tolist()} for i, v in enumerate(normals)],
    }
    return problem_from_table(table, ".")


def apart(ctx: PlanContext, sites) -> bool:
    """The task's criteria, each computed on its own."""
    tol = ctx.settings.tolerance
    W, _ = ctx.wrenches(sites)
    if np.any(ctx.thresholds - support(W, ctx.directions) > tol):
        return False
    if ctx.min_epsilon > 0 and signed_epsilon(W) < ctx.min_epsilon - tol:
        return False
    if not force_closure(W, distance=False).force_closure:
        return False
    if ctx.hold > 0:
        p = np.stack([s.position for s in sites])
        n = np.stack([s.normal for s in sites])
        return passive_hold_margin(p, n, ctx.mu, ctx.hold, ctx.center) >= 0
    return True


@pytest.mark.parametrize("hold", [0.0, 0.5])
def test_random_sets_meet_the_task_exactly_when_every_criterion_holds(hold):
    problem = sphere_problem(robustness=0.2, hold=hold)
    ctx = PlanContext.from_problem(problem)
    rng = np.random.default_rng(3)
    outcomes = []
    for _ in range(60):
        n = TETRA + 0.45 * rng.normal(size=(4, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        sites = [problem.surface.locate(R * v) for v in n]
        got = meets_task(ctx, sites)
        assert got == apart(ctx, sites)
        outcomes.append(got)
    assert any(outcomes) and not all(outcomes)  # both answers are exercised


def test_met_thresholds_without_the_hold_are_not_the_task():
    """Sites near a regular tetrahedron that meet the thresholds of robustness 0.3 and the
    epsilon but carry no hold of 1.5 N per N (margin -0.28)."""
    n = TETRA + 0.3 * np.random.default_rng(2).normal(size=(4, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    held = sphere_problem(hold=1.5, min_epsilon=0.0, normals=n)
    ctx = PlanContext.from_problem(held)
    sites = [held.surface.locate(R * v) for v in n]
    W, _ = ctx.wrenches(sites)
    assert np.all(support(W, ctx.directions) >= ctx.thresholds)
    assert not meets_task(ctx, sites)
    free = PlanContext.from_problem(sphere_problem(hold=0.0, min_epsilon=0.0, normals=n))
    assert meets_task(free, sites)


def test_a_converged_plan_meets_the_task_and_a_stalled_one_does_not():
    problem = sphere_problem(robustness=0.3, hold=0.5)
    r = plan(problem, analyse=False)
    assert r.converged
    assert meets_task(PlanContext.from_problem(problem), r.sites)
    stuck = sphere_problem(robustness=3.0, hold=0.0, min_epsilon=0.0)
    s = plan(stuck, analyse=False, bounds=False)
    assert not s.converged
    assert not meets_task(PlanContext.from_problem(stuck), s.sites)
