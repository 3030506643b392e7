"""Guided sets pulled towards the user's starts (planner.diversity): the emphasis
formula, the search on emphasised contributions scored by the true ones, seeds and
starts that choose among the good sets, the fallback to the best sets, and the user's
good starts first."""

from __future__ import annotations

import numpy as np
import pytest

from dexqp.errors import InputError
from dexqp.geometry.analytic import Ellipsoid
from dexqp.planning import candidates as cands
from dexqp.planning.guidance import START_PULL, evaluate_set, select_sets, start_emphasis
from dexqp.planning.planner import plan
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task


def test_the_pull_is_the_documented_formula():
    P = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.1, 0, 0], [1.0, 0, 0], [1.9, 0, 0]])
    starts = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    ell = 0.02
    log_m = np.log(start_emphasis(P, starts, ell))
    d = np.array([0.0, 0.01, 0.1, 1.0, 0.1])  # to the nearest start
    np.testing.assert_allclose(log_m, START_PULL * np.exp(-(d**2) / (2 * ell**2)), atol=1e-12)
    assert log_m[0] == pytest.approx(START_PULL)  # at a start: exp(beta)
    assert log_m[3] == pytest.approx(0.0, abs=1e-12)  # far from both: 1
    assert start_emphasis(P, np.zeros((0, 3)), ell).tolist() == [1.0] * 5
    np.testing.assert_allclose(np.log(start_emphasis(P, starts, ell, pull=1.0)), log_m / START_PULL)


def test_emphasised_sets_are_scored_by_the_true_contributions():
    rng = np.random.default_rng(0)
    C = rng.random((120, 12)) * 0.4
    T, W = np.ones(12), np.ones(12)
    plain = select_sets(C, T, W, 4, count=4)
    ones = select_sets(C, T, W, 4, count=4, emphasis=np.ones(120))
    assert [s.indices for s in ones] == [s.indices for s in plain]
    m = np.exp(rng.normal(size=120))
    sets = select_sets(C, T, W, 4, count=4, emphasis=m)
    assert sets and [s.key for s in sets] == sorted(s.key for s in sets)
    for s in sets:
        true = evaluate_set(s.indices, C, T, W)
        assert s.score == pytest.approx(true.score) and s.objective == pytest.approx(true.objective)
    # a strong emphasis finds other sets than the plain search
    assert {frozenset(s.indices) for s in sets} != {frozenset(s.indices) for s in plain}


def ellipsoid_problem(seed: int, starts, diversity: str = "starts", robustness: float = 0.5):
    return GraspProblem(
        Ellipsoid((0.05, 0.035, 0.025)),
        Task(robustness),
        ContactModel(0.5, 4),
        tuple(SiteSpec(f"s{i}", tuple(p)) for i, p in enumerate(starts)),
        PlannerSettings(seed=seed, diversity=diversity, sample_points=600),
    )


STARTS = [(0.05, 0, 0), (-0.05, 0, 0), (0, 0.035, 0), (0, -0.035, 0)]


def rounded(result) -> frozenset:
    return frozenset(map(tuple, np.round(result.positions() * 1000).astype(int)))


@pytest.fixture(scope="module")
def seeded_plans():
    return {seed: plan(ellipsoid_problem(seed, STARTS), analyse=False) for seed in (0, 1, 2)}


def test_the_same_seed_gives_the_same_sites(seeded_plans):
    again = plan(ellipsoid_problem(1, STARTS), analyse=False)
    np.testing.assert_array_equal(again.positions(), seeded_plans[1].positions())
    assert again.candidates == seeded_plans[1].candidates


def test_different_seeds_give_different_guided_sets(seeded_plans):
    firsts = {
        tuple(map(tuple, np.round(r.candidates[0]["start_sites"], 6)))
        for r in seeded_plans.values()
    }
    assert len(firsts) == 3
    assert len({rounded(r) for r in seeded_plans.values()}) == 3
    assert all(r.converged for r in seeded_plans.values())


def test_the_starts_pull_the_guided_sets_and_off_ignores_them():
    other = [(0, 0, 0.025), (0, 0, -0.025), (0.035, 0.02, 0), (-0.035, -0.02, 0)]

    def first(starts, diversity):
        r = plan(ellipsoid_problem(0, starts, diversity), analyse=False)
        assert r.candidates[0]["source"] == "guided"
        return np.round(r.candidates[0]["start_sites"], 6).tolist()

    assert first(STARTS, "off") == first(other, "off")
    assert first(STARTS, "starts") != first(other, "starts")


def test_converged_fraction_does_not_drop_on_a_small_case():
    from dexqp.planning.starts import random_starts

    surface = Ellipsoid((0.05, 0.035, 0.025))
    rng = np.random.default_rng(4)
    sets = [random_starts(surface, np.zeros(3), 4, rng) for _ in range(6)]
    counts = {}
    for diversity in ("off", "starts"):
        runs = [
            plan(ellipsoid_problem(0, s, diversity, robustness=1.0), analyse=False) for s in sets
        ]
        counts[diversity] = (sum(r.converged for r in runs), len({rounded(r) for r in runs}))
    assert counts["starts"][0] >= counts["off"][0]
    assert counts["starts"][1] > counts["off"][1]


def test_no_pulled_set_meets_the_task_then_the_best_sets_are_tried(monkeypatch):
    problem = ellipsoid_problem(0, STARTS, robustness=1.0)
    # an emphasis that makes the search pick the weakest points
    weak = {}

    def inverted(positions, starts, length):
        return weak["m"]

    from dexqp.grasp.object_model import ObjectModel
    from dexqp.planning.starts import prepare
    from dexqp.planning.state import PlanContext

    ctx = PlanContext.from_problem(problem)
    model = ObjectModel.build(problem.surface, 600, 0)
    c = problem.contact
    C = model.contributions(c.friction, c.cone_edges, problem.center, problem.rho)
    weak["m"] = 1.0 / (1e-3 + C.sum(axis=1)) ** 4
    monkeypatch.setattr(cands, "start_emphasis", inverted)
    starts = prepare(problem)
    got = cands.guided(ctx, model, starts, 4)
    off = PlanContext.from_problem(ellipsoid_problem(0, STARTS, "off", robustness=1.0))
    best = cands.guided(off, model, starts, 4)
    assert [g.score for g in got] == [b.score for b in best]
    assert best[0].score >= 1.0


def test_a_good_user_start_goes_first():
    guided = [cands.Candidate((1,), "guided", 1.3, 0.0), cands.Candidate((2,), "guided", 1.2, 0)]
    good = cands.Candidate((0,), "user", 0.95 * 1.3, 0.0)
    weak = cands.Candidate((0,), "user", 0.85 * 1.3, 0.0)
    assert [c.source for c in cands.ordered([good], guided, 8)] == ["user", "guided", "guided"]
    assert [c.source for c in cands.ordered([weak], guided, 8)] == ["guided", "guided", "user"]
    assert cands.good_user([good, weak], guided) == [good]
    # a user start that meets nothing is never "good", even without guided sets
    assert cands.good_user([cands.Candidate((0,), "user", 0.0, 5.0)], []) == []


def test_diversity_is_checked():
    with pytest.raises(InputError, match="planner.diversity"):
        PlannerSettings(diversity="random")


def test_the_plain_search_is_memoised_per_sample_and_task(monkeypatch):
    from dexqp.grasp.object_model import ObjectModel
    from dexqp.planning.starts import prepare
    from dexqp.planning.state import PlanContext

    calls = []
    real = cands.select_sets

    def counted(*args, **kwargs):
        calls.append(kwargs.get("emphasis") is None)
        return real(*args, **kwargs)

    monkeypatch.setattr(cands, "select_sets", counted)
    cands._BEST_SETS.clear()

    def guided(robustness):
        problem = ellipsoid_problem(0, STARTS, "off", robustness)
        model = ObjectModel.build(problem.surface, 600, 0)  # a new model, the cached sample
        ctx = PlanContext.from_problem(problem)
        return [g.score for g in cands.guided(ctx, model, prepare(problem), 4)]

    first = guided(0.5)
    assert guided(0.5) == first and calls == [True]  # the second plan: no search
    other = guided(1.0)
    assert calls == [True, True] and other != first  # another task: another search
