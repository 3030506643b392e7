"""Global guidance: the selection on a contribution matrix, the candidates a guided plan
tries, the candidate stop rule, the result's records, and the closure messages."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import TASKS

from dexqp.errors import InputError
from dexqp.geometry.analytic import Sphere
from dexqp.io.taskfile import load_task, problem_from_table, read_table
from dexqp.planning.guidance import evaluate_set, select_sets
from dexqp.planning.planner import plan
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task
from dexqp.planning.strategies import Stagnation, rank_reason

T = np.ones(12)
W = np.ones(12)


def planted(n_points=200, seed=0):
    """C with four planted rows, each 1 along three of the twelve directions (together
    all twelve) and 0 elsewhere; every other row below 0.3 along three random
    directions. Only the planted set reaches score 1: without planted row r, its three
    directions get at most 3 x 0.3 < 1."""
    rng = np.random.default_rng(seed)
    C = np.zeros((n_points, 12))
    for row in C:
        cols = rng.choice(12, 3, replace=False)
        row[cols] = 0.3 * rng.random(3)
    rows = (17, 60, 111, 190)
    for r, cols in zip(rows, np.arange(12).reshape(4, 3)):
        C[r] = 0.0
        C[r, cols] = 1.0
    return C, rows


def test_beam_finds_the_planted_set():
    C, rows = planted()
    best = select_sets(C, T, W, 4, count=3)[0]
    assert sorted(best.indices) == sorted(rows)
    assert best.score == pytest.approx(1.0)
    assert best.objective == pytest.approx(0.0)
    again = evaluate_set(best.indices, C, T, W)
    np.testing.assert_allclose(again.supports, C[list(rows)].sum(0))


def test_fixed_contributions_are_a_constant():
    C, rows = planted()
    base = C[rows[0]].copy()
    best = select_sets(C, T, W, 3, count=1, base=base)[0]
    assert sorted(best.indices) == sorted(rows[1:])
    np.testing.assert_allclose(best.supports, C[list(rows)].sum(0))


def test_diversity_and_determinism():
    rng = np.random.default_rng(3)
    C = rng.random((300, 12))
    pos = rng.random((300, 3))
    fixed = np.array([[0.5, 0.5, 0.5]])
    d = 0.1
    sets = select_sets(C, T, W, 4, count=5, positions=pos, fixed_positions=fixed, min_distance=d)
    assert 2 <= len(sets) <= 5
    for s in sets:
        p = pos[list(s.indices)]
        gaps = np.linalg.norm(p[:, None] - p[None], axis=2)[np.triu_indices(4, 1)]
        assert gaps.min() >= d
        assert np.linalg.norm(p - fixed, axis=1).min() >= d
    keys = [s.key for s in sets]
    assert keys == sorted(keys)
    again = select_sets(C, T, W, 4, count=5, positions=pos, fixed_positions=fixed, min_distance=d)
    assert [s.indices for s in again] == [s.indices for s in sets]


def test_wider_beam_is_never_worse_than_greedy():
    rng = np.random.default_rng(5)
    C = rng.random((400, 12)) ** 4
    greedy = select_sets(C, T, W, 4, count=1, beam_width=1, swap_passes=0)[0]
    beam = select_sets(C, T, W, 4, count=1)[0]
    assert beam.key <= greedy.key


def test_the_beam_stays_diverse_so_that_several_distinct_sets_come_back():
    """Points on a line, all alike but for their place: a beam of one partial set's
    neighbours would give back a single set; the diverse beam gives ``count`` sets, each
    pair differing in at least one point by more than min_distance."""
    n = 400
    pos = np.stack([np.linspace(0.0, 1.0, n), np.zeros(n), np.zeros(n)], axis=1)
    C = np.tile(np.linspace(1.0, 0.9, n)[:, None], (1, 12)) * 0.3
    d = 0.01
    sets = select_sets(C, T, W, 3, count=6, positions=pos, min_distance=d, beam_width=6)
    assert len(sets) == 6
    for i, a in enumerate(sets):
        for b in sets[:i]:
            pa, pb = pos[list(a.indices)], pos[list(b.indices)]
            nearest = np.linalg.norm(pa[:, None] - pb[None], axis=2).min(axis=1)
            assert nearest.max() >= d  # not a near-duplicate of a better set


def test_closure_first_moves_the_first_met_set_in_closure_to_the_front(monkeypatch):
    from dexqp.planning import candidates as cands

    calls = []

    class Context:
        settings = PlannerSettings()

        @staticmethod
        def wrenches(sites):
            return np.asarray(sites, dtype=float), None

    def closure(W, distance=True):
        assert not distance  # the verdict alone: no min-norm QP
        calls.append(float(W[0]))
        return SimpleNamespace(force_closure=float(W[0]) == 3.0)

    monkeypatch.setattr("dexqp.grasp.metrics.force_closure", closure)
    monkeypatch.setattr(cands, "signed_epsilon", lambda W: 0.0)  # the hull decides nothing
    order = [
        cands.Candidate((1.0,), "guided", 1.5, 0.0),  # meets the task, no closure
        cands.Candidate((2.0,), "user", 0.5, 1.0),  # does not meet it: not checked
        cands.Candidate((3.0,), "guided", 1.2, 0.0),  # meets it in closure
        cands.Candidate((4.0,), "guided", 1.1, 0.0),  # never reached
    ]
    out = cands.closure_first(Context, order)
    assert [c.sites[0] for c in out] == [3.0, 1.0, 2.0, 4.0]
    assert calls == [1.0, 3.0]
    Context.settings = PlannerSettings(require_force_closure=False)
    assert cands.closure_first(Context, order) == order


def clustered_sphere_problem(guidance: str) -> GraspProblem:
    """Four free sites on a sphere, all started near its top: their supports along -z
    (pushing down) are zero, a DOF no site contributes to."""
    starts = [(0.004 * np.cos(a), 0.004 * np.sin(a), 0.05) for a in (0.0, 1.6, 3.2, 4.8)]
    return GraspProblem(
        Sphere(0.05),
        Task(0.5, min_epsilon=0.0),
        ContactModel(0.5, 4),
        tuple(SiteSpec(f"s{i}", s) for i, s in enumerate(starts)),
        PlannerSettings(guidance=guidance),
    )


@pytest.fixture(scope="module")
def clustered():
    return plan(clustered_sphere_problem("off")), plan(clustered_sphere_problem("auto"))


def test_guided_candidate_converges_where_the_given_starts_do_not(clustered):
    off, auto = clustered
    assert off.status != "converged"
    assert auto.status == "converged"
    first = auto.candidates[0]
    assert first["source"] == "guided" and first["status"] == "converged"
    assert first["score"] >= 1.0  # the chosen set already meets the task
    user = [c for c in auto.candidates if c["source"] == "user"]
    assert not user or user[0]["score"] < first["score"]
    assert auto.candidates_tried == len(auto.candidates) >= 1
    assert np.all(auto.deficiency <= 1e-6)


def test_json_has_candidates_and_model_time(clustered):
    _, auto = clustered
    out = json.loads(json.dumps(auto.to_json()))
    assert out["candidates_tried"] == len(out["candidates"])
    assert {"start_sites", "score", "status", "iterations"} <= set(out["candidates"][0])
    assert out["timing"]["model_s"] >= 0.0
    assert "certificate_s" in out["timing"]


def test_stop_rule_counts_the_window():
    rule = Stagnation(3, 0.01)
    t = np.ones(12)
    merits = [10.0, 5.0, 4.99, 4.98, 4.97]
    got = [rule.stagnated(SimpleNamespace(merit=m, targets=t)) for m in merits]
    # 5.0 -> 4.97 over three steps is a 0.6 % decrease; 10 -> 4.98 is not stagnation
    assert got == [False, False, False, False, True]
    # new targets (the closure phase) start a new window
    assert not rule.stagnated(SimpleNamespace(merit=4.96, targets=t + 1))


def test_stagnating_candidate_is_stopped_and_the_next_tried(monkeypatch):
    # the candidates in score order, without closure-first (which would put a set that
    # converges at once first here): the first stagnates in the closure phase
    monkeypatch.setattr("dexqp.planning.candidates.closure_first", lambda ctx, order: order)
    problem = load_task(TASKS / "fig3_2_soft.toml").with_settings(guidance="auto")
    r = plan(problem, analyse=False)
    first, last = r.candidates[0], r.candidates[-1]
    assert first["status"] == "stagnated"
    assert 0 < first["iterations"] < problem.settings.max_iterations
    assert last["status"] == "converged" and last["chosen"]
    assert r.candidates_tried == len(r.candidates) >= 2
    assert r.converged


def test_planner_keys_are_checked(tmp_path):
    base = read_table(TASKS / "fig3_1_single_site.toml")
    for key, bad in (
        ("guidance", "sometimes"),
        ("candidates", 0),
        ("sample_points", 0),
        ("stagnation_window", 0),
        ("stagnation_tol", -1.0),
    ):
        data = json.loads(json.dumps(base))
        data["planner"][key] = bad
        with pytest.raises(InputError, match=f"planner.{key}"):
            problem_from_table(data, base_dir=TASKS)


@pytest.mark.parametrize(
    "n,rank,soft,words",
    [
        (1, 3, False, "single contact can only push"),
        (2, 5, False, "no moment about the line through them"),
        (3, 6, False, "3 hard point contacts"),
        (4, 5, True, "span only 5 of the 6 directions"),
    ],
)
def test_closure_message_fits_the_number_of_sites(n, rank, soft, words):
    msg = rank_reason(n, rank, soft)
    assert words in msg
    assert "two hard point" not in msg or n == 2


def test_closure_note_with_three_sites_names_three():
    from dexqp.planning.state import PlanContext
    from dexqp.planning.strategies import closure_note

    sites = tuple(
        SiteSpec(f"s{i}", (0.01 * np.cos(a), 0.01 * np.sin(a), 0.05))
        for i, a in enumerate((0.0, 2.1, 4.2))
    )
    problem = GraspProblem(Sphere(0.05), Task(0.5), ContactModel(0.5, 4), sites)
    ctx = PlanContext.from_problem(problem)
    note = closure_note(ctx, [problem.surface.locate(np.array(s.start)) for s in sites])
    assert "3 hard point contacts" in note and "closure margin" in note
    assert "two hard" not in note


def test_a_task_that_asks_nothing_writes_valid_json():
    """All thresholds 0: every candidate's score is inf, written as null (no inf in JSON)."""
    problem = GraspProblem(
        Sphere(0.04),
        Task(0.0),
        ContactModel(0.5, 4),
        tuple(SiteSpec(f"s{i}", p) for i, p in enumerate([(0.04, 0, 0), (-0.04, 0, 0)])),
        PlannerSettings(require_force_closure=False),
    )
    r = plan(problem)
    out = json.loads(json.dumps(r.to_json(), allow_nan=False))
    assert out["converged"] and out["candidates"][0]["score"] is None


def epsilon_problem(min_epsilon: float):
    from dexqp.geometry.analytic import Ellipsoid

    surface = Ellipsoid((0.05, 0.04, 0.03))
    rng = np.random.default_rng(4)
    starts = [
        tuple(np.ravel(surface.project(0.06 * u / np.linalg.norm(u))))
        for u in rng.normal(size=(4, 3))
    ]
    specs = tuple(SiteSpec(f"s{i}", p) for i, p in enumerate(starts))
    model = ContactModel(0.5, 4, torque_scale=0.05, center_of_mass=(0.0, 0.0, 0.0))
    return GraspProblem(surface, Task(0.5, min_epsilon=min_epsilon), model, specs)


@pytest.mark.parametrize("min_epsilon", [0.1, 0.6])
def test_candidate_order_puts_a_set_meeting_the_epsilon_first(min_epsilon):
    """With a task epsilon the first candidate meets the thresholds and the epsilon
    whenever a set of the pools does (each set's epsilon from its own hull at the
    located sites); when none does, the candidates are scored min(score, e / t_e)."""
    from dexqp.grasp.epsilon import signed_epsilon
    from dexqp.grasp.object_model import ObjectModel
    from dexqp.planning import candidates as cands
    from dexqp.planning.starts import prepare
    from dexqp.planning.state import PlanContext

    problem = epsilon_problem(min_epsilon)
    ctx = PlanContext.from_problem(problem)
    model = ObjectModel.build(problem.surface, 600, 0)
    starts = prepare(problem)
    user = [cands.scored(ctx, starts, "user")]

    def true_epsilon(c):
        return signed_epsilon(ctx.wrenches(list(c.sites))[0])

    pools = [
        cands.guided(ctx, model, starts, 8, keep=cands.EPSILON_POOL, pull=p) for p in (True, False)
    ]
    meeting = [
        c
        for c in user + pools[0] + pools[1]
        if c.score >= 1 and true_epsilon(c) >= min_epsilon + 1e-9
    ]
    order = cands.candidate_order(ctx, model, starts, user, 8)
    assert 1 <= len(order) <= 8
    first = order[0]
    if meeting:
        assert first.score >= 1 and true_epsilon(first) >= min_epsilon - 1e-9
    else:  # rescored: the score is min(score of the thresholds, e / t_e)
        for c in order:
            base = cands.scored(ctx, c.sites, c.source).score
            assert c.score == pytest.approx(min(base, true_epsilon(c) / min_epsilon), rel=1e-6)
    assert min_epsilon == 0.6 or meeting  # both branches are exercised
    assert min_epsilon == 0.1 or not meeting


def test_near_matrix_is_the_pairwise_rule():
    """near_matrix[a, b] is "every point of A[a] within min_distance of some point of
    B[b]" (sets equal as sets included), computed here point by point."""
    from dexqp.planning.guidance import _Selector

    rng = np.random.default_rng(5)
    P = rng.uniform(-0.03, 0.03, size=(300, 3))
    d = 0.012
    sel = _Selector(np.ones((300, 12)), np.ones(12), np.ones(12), None, P, None, d)
    A = [tuple(rng.choice(300, 3, replace=False)) for _ in range(40)]
    B = (
        A[:10]
        + [tuple(reversed(a)) for a in A[:5]]
        + [tuple(rng.choice(300, 3)) for _ in range(20)]
    )
    M = sel.near_matrix(A, B)

    def near(a, b):
        return all(any(np.linalg.norm(P[i] - P[j]) < d for j in b) for i in a)

    expected = np.array([[near(a, b) for b in B] for a in A])
    np.testing.assert_array_equal(M, expected)
    assert M.any() and not M.all()
    assert all(M[i, i] and M[i, 10 + i] for i in range(5))  # itself, in any order


def test_candidate_order_computes_its_tail_only_when_asked():
    """CandidateOrder: the known head is iterated and indexed without the tail; the tail
    is computed once, by iterating past the head, indexing beyond it or len."""
    from dexqp.planning.candidates import CandidateOrder

    calls = []

    def tail():
        calls.append(1)
        return ["b", "c"]

    order = CandidateOrder(["a"], tail)
    for c in order:
        assert c == "a"
        break
    assert order[0] == "a" and not calls
    assert list(zip(["run"], order)) == [("run", "a")] and not calls
    assert list(order) == ["a", "b", "c"] and len(order) == 3 and order[2] == "c"
    assert calls == [1]


def test_epsilon_swaps_are_those_of_building_every_hull(monkeypatch):
    """epsilon_swapped's bound only skips swaps that cannot win: with an unlimited hull
    budget its set is that of best-improvement 1-swaps that build every hull (computed
    here), and its score_e = min(score, e / t_e) is never below the start's."""
    from dexqp.grasp.epsilon import signed_epsilon
    from dexqp.grasp.object_model import ObjectModel
    from dexqp.planning import candidates as cands
    from dexqp.planning.guidance import scores
    from dexqp.planning.starts import prepare
    from dexqp.planning.state import PlanContext

    monkeypatch.setattr(cands, "EPSILON_SWAP_HULLS", 10**6)
    problem = epsilon_problem(0.6)
    ctx = PlanContext.from_problem(problem)
    model = ObjectModel.build(problem.surface, 120, 0)
    starts = prepare(problem)
    start = cands.guided(ctx, model, starts, 8, keep=None, pull=False)[1]
    k = problem.contact
    params = (k.friction, k.cone_edges, ctx.center, ctx.rho, k.torsional_friction)
    W, C = model.wrenches(*params), model.contributions(*params, ctx.directions)
    P, d2 = model.sample.position, (cands.DIVERSITY_SPACINGS * model.sample.spacing) ** 2

    def value(idx):
        s = scores(C[list(idx)].sum(axis=0)[None], ctx.thresholds, ctx.weights)[0][0]
        return min(s, signed_epsilon(W[list(idx)]) / 0.6)

    idx, best = list(start.indices), value(start.indices)
    for _ in range(cands.EPSILON_SWAP_PASSES):
        improved = False
        for r in range(len(idx)):
            if best >= 1.0:
                break
            others = idx[:r] + idx[r + 1 :]
            for i in range(len(P)):
                if any(np.sum((P[i] - P[o]) ** 2) < d2 for o in others):
                    continue
                trial = others[:r] + [i] + others[r:]
                v = value(trial)
                if v > best:
                    best, idx, improved = v, trial, True
        if not improved or best >= 1.0:
            break
    out = cands.epsilon_swapped(ctx, model, starts, start)
    assert best > value(start.indices)  # the swaps do improve this start
    assert out is not None and list(out.indices) == idx
    assert out.score == pytest.approx(best, rel=1e-12)


def epsilon_pools():
    """(context, model, starts, user, the two pools' distinct sets) of the 4-site
    ellipsoid with a task epsilon no set of the pools meets."""
    from dexqp.grasp.object_model import ObjectModel
    from dexqp.planning import candidates as cands
    from dexqp.planning.starts import prepare
    from dexqp.planning.state import PlanContext

    problem = epsilon_problem(0.6)
    ctx = PlanContext.from_problem(problem)
    model = ObjectModel.build(problem.surface, 600, 0)
    starts = prepare(problem)
    user = [cands.scored(ctx, starts, "user")]
    pools = [
        cands.guided(ctx, model, starts, 8, keep=cands.EPSILON_POOL, pull=p) for p in (True, False)
    ]
    unique = {c.indices: c for c in reversed(pools[0] + pools[1])}
    return ctx, model, starts, user, list(unique.values())


def fresh(c):
    """A copy of candidate c without its memos."""
    from dexqp.planning.candidates import Candidate

    return Candidate(c._sites, c.source, c.score, c.objective, c._locate, c.indices)


@pytest.mark.parametrize("room", [1, 7])
def test_rescored_best_is_the_head_of_the_full_sort(room, monkeypatch):
    """rescored_best: the first ``room`` of every set rescored with its own hull and
    sorted (computed here without a store or memo), while building fewer hulls when its
    facet store bounds the others."""
    from dexqp.grasp import epsilon as eps
    from dexqp.grasp.epsilon import FacetStore, epsilon_model
    from dexqp.planning import candidates as cands

    ctx, model, starts, user, sets = epsilon_pools()
    k = ctx.problem.contact
    params = (k.friction, k.cone_edges, ctx.center, ctx.rho, k.torsional_friction)
    model.memo("epsilon", *params).clear()
    Wm = model.wrenches(*params)
    full = sorted(
        (
            cands.Candidate(
                c._sites,
                c.source,
                min(c.score, signed(Wm[list(c.indices)]) / 0.6),
                c.objective + ctx.epsilon_weight * max(0.0, 0.6 - signed(Wm[list(c.indices)])) ** 2,
                c._locate,
                c.indices,
            )
            for c in sets
        ),
        key=cands.Candidate.key,
    )
    store = FacetStore()
    for c in sets[::2]:  # the facets of half the sets' hulls, as earlier plans leave them
        store.add(epsilon_model(Wm[list(c.indices)], level=0.6).normals)
    model.memo("epsilon", *params).clear()
    built = []
    hull = eps._hull
    monkeypatch.setattr(eps, "_hull", lambda V: built.append(1) or hull(V))
    got = cands.rescored_best(ctx, model, [fresh(c) for c in sets], room, (), store)
    assert [c.indices for c in got] == [c.indices for c in full[:room]]
    assert [c.score for c in got] == pytest.approx([c.score for c in full[:room]], rel=1e-12)
    assert len(built) < len(sets)


def signed(W):
    from dexqp.grasp.epsilon import signed_epsilon

    return signed_epsilon(W)


def test_a_known_epsilon_decides_closure_as_the_lp_does():
    """meets_in_closure with the candidate's epsilon known (proof of closure, or the
    origin outside the hull) gives the LP's verdict on the located sites."""
    from dexqp.grasp.metrics import force_closure
    from dexqp.planning import candidates as cands

    ctx, model, starts, user, sets = epsilon_pools()
    met = [c for c in sets if c.score >= 1.0]
    verdicts = set()
    for c in met:
        a = fresh(c)
        cands.epsilon_of(ctx, model, a)
        lp = force_closure(ctx.wrenches(list(c.sites))[0], distance=False).force_closure
        assert cands.meets_in_closure(ctx, a) == lp
        verdicts.add((lp, a._epsilon > 0))
    assert (True, True) in verdicts


def test_swap_bound_is_above_the_epsilon_of_every_swap():
    """SwapBound: with the facets of some swaps' hulls, its bound on e(R + {i}) is at
    least the epsilon of that set's own hull, for every sample point i."""
    from dexqp.grasp.epsilon import epsilon_model, signed_epsilon
    from dexqp.planning import candidates as cands

    ctx, model, starts, user, sets = epsilon_pools()
    k = ctx.problem.contact
    Wm = model.wrenches(k.friction, k.cone_edges, ctx.center, ctx.rho, k.torsional_friction)
    others = list(sets[0].indices[1:])
    rest = Wm[others].reshape(-1, 6)
    bound = cands.SwapBound(rest)
    assert bound.bound(Wm[0]) == np.inf
    for i in range(0, len(Wm), 60):
        bound.add(epsilon_model(np.concatenate([rest, Wm[i]])[None], level=0.6).normals)
    tight = 0
    at_once = bound.bounds(Wm)  # every point in one product: the same bounds
    for i in range(len(Wm)):
        e = signed_epsilon(np.concatenate([rest, Wm[i]]))
        b = bound.bound(Wm[i])
        assert at_once[i] == pytest.approx(b, rel=1e-12, abs=1e-15)
        assert b >= e - 1e-12
        tight += b < 0.6
    assert tight  # the bound decides some swaps below the target


def test_lazy_epsilon_order_is_the_full_rescored_order():
    """When no candidate meets the thresholds and the epsilon, candidate_order's first
    candidate comes from the best rescored set alone and the rest when asked for: the
    whole list is that of rescoring every set and ordering them (computed here as
    :func:`candidate_order` did it at once), the swapped set first."""
    from dexqp.planning import candidates as cands

    ctx, model, starts, user, sets = epsilon_pools()
    count = 8
    pools = [
        cands.guided(ctx, model, starts, count, keep=cands.EPSILON_POOL, pull=p)
        for p in (True, False)
    ]
    seen = pools[0] + pools[1]
    assert not any(
        c.score >= 1 and cands.epsilon_of(ctx, model, c) >= 0.6 for c in user + seen
    )  # the branch without a set meeting both
    first = None
    for pull, pool in zip((True, False), pools):
        if not pull or any(cands.meets_in_closure(ctx, c) for c in pool):
            first = cands._order(ctx, user, pool, count)[0]
            break
    rescored_user = [cands.with_epsilon(ctx, model, c) for c in user]
    unique = {c.indices: c for c in reversed(seen)}
    rescored = sorted(
        (cands.with_epsilon(ctx, model, c) for c in unique.values()), key=cands.Candidate.key
    )
    expected = cands._order(ctx, rescored_user, rescored, count)
    if first.score >= 1.0:
        same = [o for o in expected if o.indices == first.indices and o.source == first.source]
        keep = same[0] if same else cands.with_epsilon(ctx, model, first)
        expected = [keep] + [o for o in expected if o is not keep][: count - 1]
    swapped = cands.epsilon_swapped(ctx, model, starts, expected[0])
    if swapped is not None:
        expected = [swapped] + expected[: count - 1]
    order = cands.candidate_order(ctx, model, starts, user, count)
    assert isinstance(order, cands.CandidateOrder) and len(order._items) == 1
    got = list(order)
    assert [(c.source, c.indices) for c in got] == [(c.source, c.indices) for c in expected]
    assert [c.score for c in got] == pytest.approx([c.score for c in expected], rel=1e-12)


@pytest.mark.parametrize("common", [True, False])
def test_selector_scores_are_those_of_scores(common):
    """_Selector.best ranks by the very numbers of ``scores`` (h + C row by row), with one
    threshold for every direction (the minimum divided once) and with several."""
    from dexqp.planning.guidance import _Selector, scores

    rng = np.random.default_rng(3)
    C = rng.uniform(0.0, 1.0, size=(500, 12))
    t = np.full(12, 0.7) if common else rng.uniform(0.2, 1.2, size=12)
    t[3] = 0.0  # a direction the task does not ask
    w = rng.uniform(0.5, 2.0, size=12)
    sel = _Selector(C, t, w, None, None, None, 0.0)
    assert (sel._t_common is not None) == common
    h = C[7] + C[42]
    allowed = np.ones(500, dtype=bool)
    allowed[[7, 42]] = False
    rows, H, s, phi = sel.best(h, allowed, 10)
    ref_s, ref_phi = scores(h + C, t, w)
    ref_s[~allowed] = -np.inf
    order = np.lexsort((ref_phi, -ref_s))[:10]
    np.testing.assert_array_equal(rows, order)
    np.testing.assert_array_equal(s, ref_s[order])  # bit for bit
    np.testing.assert_allclose(phi, ref_phi[order], rtol=1e-12)


def reference_greedy(sel, ranked, count):
    """The first ``count`` of ``ranked`` that are no near-duplicate of an earlier kept one,
    from the whole near_matrix (the rule checked point by point above)."""
    near = sel.near_matrix(ranked, ranked)
    kept = []
    for a in range(len(ranked)):
        if not near[a, kept].any():
            kept.append(a)
            if len(kept) == count:
                break
    return kept


@pytest.mark.parametrize("count", [1, 3, 8, 40])
def test_greedy_keeps_the_sets_the_full_near_matrix_keeps(count):
    """_Selector.greedy tests each set only against the kept ones (their cover masks)
    and stops at ``count``: the same positions as the rule read off the whole matrix."""
    from dexqp.planning.guidance import _Selector

    rng = np.random.default_rng(11)
    P = rng.uniform(-0.03, 0.03, size=(200, 3))
    sel = _Selector(np.ones((200, 12)), np.ones(12), np.ones(12), None, P, None, 0.015)
    for _ in range(5):
        base = [tuple(rng.choice(200, 4, replace=False)) for _ in range(30)]
        ranked = base + [tuple(rng.permutation(b)) for b in base[:10]]  # duplicates too
        ranked = [ranked[i] for i in rng.permutation(len(ranked))]
        got = sel.greedy(ranked, count)
        assert got == reference_greedy(sel, ranked, count)
        assert len(got) < len(ranked)  # some were near-duplicates


def test_best_single_row_is_the_full_sort_with_ties():
    """best(h, allowed, 1) takes the largest score without a partition: the same row as
    the full (-score, Phi, index) sort, ties of score and of Phi included."""
    from dexqp.planning.guidance import _Selector, scores

    rng = np.random.default_rng(8)
    C = np.round(rng.uniform(0.0, 1.0, size=(400, 12)), 1)  # coarse: many ties
    C[50] = C[300]  # an exact tie of score and Phi: the lower row wins
    t, w = np.full(12, 0.8), np.ones(12)
    sel = _Selector(C, t, w, None, None, None, 0.0)
    for trial in range(20):
        h = C[rng.choice(400, 2, replace=False)].sum(axis=0)
        allowed = rng.uniform(size=400) > 0.3
        if trial == 0:
            h, allowed = C[1] * 0 + 2.0, np.ones(400, dtype=bool)
        rows, H, s, phi = sel.best(h, allowed, 1)
        ref_s, ref_phi = scores(h + C, t, w)
        ref_s[~allowed] = -np.inf
        order = np.lexsort((ref_phi, -ref_s))
        assert rows.tolist() == [order[0]]
        assert s[0] == ref_s[order[0]] and phi[0] == pytest.approx(ref_phi[order[0]], rel=1e-12)


def test_far_masks_are_shared_by_the_searches_of_one_sample_and_exact():
    from dexqp.planning import guidance as gd

    rng = np.random.default_rng(2)
    P = rng.uniform(-0.03, 0.03, size=(150, 3))
    P.setflags(write=False)  # an object model's sample is read-only
    a = gd._Selector(np.ones((150, 12)), np.ones(12), np.ones(12), None, P, None, 0.01)
    b = gd._Selector(np.ones((150, 12)), np.ones(12), np.ones(12), None, P, None, 0.01)
    for i in (3, 77, 3):
        np.testing.assert_array_equal(a.far_from(i), np.sum((P - P[i]) ** 2, axis=1) >= 1e-4)
    assert b._far is a._far and set(b._far) == {3, 77}  # computed once, for both
    other = gd._Selector(np.ones((150, 12)), np.ones(12), np.ones(12), None, P, None, 0.02)
    assert other._far is not a._far  # another distance: other masks
    writable = P.copy()
    c = gd._Selector(np.ones((150, 12)), np.ones(12), np.ones(12), None, writable, None, 0.01)
    assert c._far is not a._far and not c._far


def test_the_swap_memo_changes_no_set(monkeypatch):
    """The swaps' memo (the pass after an improvement asks again what it asked) gives the
    sets of the search that asks every time."""
    from dexqp.planning import guidance as gd

    rng = np.random.default_rng(4)
    C = rng.uniform(0.0, 1.0, size=(300, 12)) * rng.uniform(0.2, 1.0, size=12)
    P = rng.uniform(-0.03, 0.03, size=(300, 3))
    t, w = np.full(12, 1.5), np.ones(12)
    kw = dict(count=6, positions=P, min_distance=0.008, keep=12)
    got = gd.select_sets(C, t, w, 4, **kw)

    class Forgetful(dict):
        def get(self, key, default=None):
            return default

    init = gd._Selector.__init__

    def forgetful_init(self, *a, **k):
        init(self, *a, **k)
        self._swaps = Forgetful()

    monkeypatch.setattr(gd._Selector, "__init__", forgetful_init)
    ref = gd.select_sets(C, t, w, 4, **kw)
    assert [s.indices for s in got] == [s.indices for s in ref]
    assert [s.score for s in got] == [s.score for s in ref]


def test_an_unknown_epsilon_decides_closure_by_the_sites_hull_as_the_lp_does(monkeypatch):
    """meets_in_closure without a known epsilon: the hull of the located sites' wrenches
    decides where it proves closure or puts the origin outside, the LP only between; the
    LP's verdict every time, and the candidate's own epsilon is not set by it."""
    from dexqp.grasp import metrics
    from dexqp.grasp.metrics import force_closure
    from dexqp.planning import candidates as cands

    ctx, model, starts, user, sets = epsilon_pools()
    lps = []
    lp = metrics.force_closure
    monkeypatch.setattr(metrics, "force_closure", lambda *a, **k: lps.append(1) or lp(*a, **k))
    verdicts = []
    rng = np.random.default_rng(1)
    P = model.sample.position
    for c in sets + [cands.Candidate(None, "guided", 0, 0, None, None) for _ in range(30)]:
        if c.indices is None:  # random sets of sample points: closure and not
            idx = tuple(int(i) for i in rng.choice(len(P), 4, replace=False))
            locate = cands.sample_locator(ctx, model, starts, idx)
            c = cands.Candidate(None, "guided", 1.0, 0.0, locate, idx)
        a = fresh(c)
        a.score = 1.0  # the closure question alone
        got = cands.meets_in_closure(ctx, a)
        assert a._epsilon is None
        assert got == force_closure(ctx.wrenches(list(a.sites))[0], distance=False).force_closure
        verdicts.append(got)
    assert any(verdicts) and not all(verdicts)
    assert len(lps) < len(verdicts)  # the hull decided some without the LP
