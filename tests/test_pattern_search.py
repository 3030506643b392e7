"""The pattern search's lower bound (dexqp.planning.strategies.PatternSearch): the moves
it returns are those of evaluating every move's exact epsilon, in the same order; the
bound e <= max(0, h(u)) it rests on; and the certificate's rate rule."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_points

from dexqp.geometry.analytic import Ellipsoid
from dexqp.grasp.epsilon import signed_epsilon
from dexqp.grasp.wrench_set import support
from dexqp.planning.planner import CERTIFICATE_ALLOWANCE, out_of_reach
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task
from dexqp.planning.state import PlanContext, evaluate
from dexqp.planning.strategies import PatternSearch


def context_at(seed: int, min_epsilon: float):
    surface = Ellipsoid((0.05, 0.04, 0.03))
    pts = random_points(surface, 4, seed)
    specs = tuple(SiteSpec(f"s{i}", p.position) for i, p in enumerate(pts))
    model = ContactModel(0.5, 4, torque_scale=0.05, center_of_mass=(0.0, 0.0, 0.0))
    problem = GraspProblem(
        surface, Task(0.5, min_epsilon=min_epsilon), model, specs, PlannerSettings()
    )
    ctx = PlanContext.from_problem(problem)
    return ctx, evaluate(ctx, pts, None, ctx.thresholds, 0.005, "start")


def every_move(search: PatternSearch, state) -> list[tuple]:
    """(value, index) of every move that lowers the objective, each epsilon from its own
    hull, sorted (ties by the order of the moves): what the bound must reproduce."""
    ctx = search.context
    phi = float(ctx.weights @ state.deficiency**2) + ctx.epsilon_weight * (
        state.epsilon_deficiency**2
    )
    step = ctx.settings.stall_step * ctx.rho
    out, index = [], 0
    for row in range(int(ctx.free.sum())):
        for length in (10 * step, step, 0.1 * step, 0.01 * step):
            for d in search.directions:
                ds = np.zeros((int(ctx.free.sum()), 2))
                ds[row] = length * d
                W, _ = ctx.wrenches(ctx.move(state.sites, ds))
                h = support(W, ctx.directions)
                e = signed_epsilon(W)
                val = float(ctx.weights @ np.maximum(0.0, state.targets - h) ** 2)
                val += ctx.epsilon_weight * max(0.0, ctx.min_epsilon - e) ** 2
                if val < phi * (1 - 1e-12) - 1e-300:
                    out.append((val, index))
                index += 1
    return sorted(out)


@pytest.mark.parametrize("seed,min_epsilon", [(1, 0.1), (5, 0.3)])
def test_bounded_search_returns_the_exhaustive_best_moves(seed, min_epsilon):
    ctx, state = context_at(seed, min_epsilon)
    assert state.epsilon_deficiency > 0
    search = PatternSearch(ctx)
    exact = every_move(search, state)
    for limit in (1, 3, None):
        got = search.candidates(state, limit)
        want = exact if limit is None else exact[:limit]
        assert [g[0] for g in got] == pytest.approx([w[0] for w in want], rel=1e-12, abs=0)
        for _value, sites, _, h, e in got:  # each returned move's own numbers
            W, _ = ctx.wrenches(sites)
            assert e == pytest.approx(signed_epsilon(W), abs=1e-15)
            np.testing.assert_allclose(h, support(W, ctx.directions), rtol=0, atol=1e-15)
        if limit is not None:
            assert search.evaluated <= len(exact) + 64 * 4  # never more than every move


def test_inscribed_radius_is_below_every_support_inside_not_outside():
    """e <= h(u) for every unit u when the origin is inside the hull (e >= 0); outside it
    a support can be below the (negative) e, which is why the bound is max(0, h(u))."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        V = rng.normal(size=(16, 6)) + 0.3
        e = signed_epsilon(V.reshape(4, 4, 6))
        U = rng.normal(size=(500, 6))
        U /= np.linalg.norm(U, axis=1, keepdims=True)
        h = (V @ U.T).max(axis=0)
        assert e <= max(0.0, h.min()) + 1e-12
        if e >= 0:
            assert e <= h.min() + 1e-12
    # a set far from the origin along -x: a support below the signed epsilon
    V = np.vstack([np.eye(6), -np.eye(6), np.ones((1, 6)) / 6, -np.ones((3, 6)) / 6])
    V = 0.5 * V - np.array([10.0, 0, 0, 0, 0, 0])
    e = signed_epsilon(V.reshape(4, 4, 6))
    assert e < 0 and (V @ np.eye(6)[0]).max() < e


def test_out_of_reach_extrapolates_the_last_round():
    # lowered 1.0 -> 0.9 in 10 QPs: 0.01 a QP, 0.9 needs 90 more at that rate, or
    # 90 / A at A times it
    a = CERTIFICATE_ALLOWANCE
    assert out_of_reach(1.0, 0.9, 10, 0.99 * 90 / a)
    assert not out_of_reach(1.0, 0.9, 10, 1.01 * 90 / a)
    assert out_of_reach(1.0, 1.0, 10, 10**6)  # no progress
    assert not out_of_reach(1.0, 0.0, 10, 0)  # met
