"""The passive-hold criterion (``task.hold``): squeezes that carry loads as sticking springs.

Checked against a closed form (a regular tetrahedron of contacts squeezing a sphere
symmetrically), against the independent load-share code (:mod:`dexqp.grasp.load_share`:
the loaded reserves of the returned forces, the load capacity along each axis), and
end to end through the planner and the task file.
"""

from __future__ import annotations

import numpy as np
import pytest

from dexqp import plan
from dexqp.errors import InputError
from dexqp.grasp.internal_forces import AXIS_LOADS, internal_forces, passive_hold_margin
from dexqp.grasp.load_share import load_capacity, load_share
from dexqp.io.taskfile import problem_from_table

TETRA = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) / np.sqrt(3)


def symmetric_margin(normals, mu: float, load: float) -> float:
    """The smallest reserve of the symmetric squeeze ``f_i = -n_i`` (normal force 1) of
    four contacts around the centre, each taking a quarter of every axis load: the load
    ``w`` adds ``-w / 4`` to each contact force (no rotation, by symmetry), so that
    ``r_i = mu (1 + |w|/4 cos a_i) - |w|/4 sin a_i``, ``a_i`` the angle of n_i to w."""
    worst = mu  # the unloaded reserve
    for w in AXIS_LOADS * load:
        for n in normals:
            c = float(n @ w) / np.linalg.norm(w)
            s = np.sqrt(max(0.0, 1.0 - c * c))
            worst = min(worst, mu * (1 + load / 4 * c) - load / 4 * s)
    return worst


@pytest.mark.parametrize("load", [0.1, 0.5, 1.0, 2.0])
@pytest.mark.parametrize("mu", [0.3, 0.5, 1.0])
def test_tetrahedron_margin_is_the_symmetric_squeeze(load, mu):
    p, n = 0.03 * TETRA, TETRA
    got = passive_hold_margin(p, n, mu, load, np.zeros(3))
    assert got == pytest.approx(symmetric_margin(n, mu, load), abs=1e-6)


def test_loaded_reserve_agrees_with_load_share():
    rng = np.random.default_rng(4)
    for _ in range(5):
        n = TETRA + 0.15 * rng.normal(size=(4, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        p = 0.04 * n + 0.002 * rng.normal(size=(4, 3))
        c = 0.001 * rng.normal(size=3)
        grip, mu, m_g = 3.0, 0.6, 1.2
        sq = internal_forces(p, n, mu, grip, c, "soc", loads=m_g * AXIS_LOADS)
        assert sq.exists and sq.load_reserve is not None
        # zero net wrench, normal forces within the grip
        assert np.abs(sq.forces.sum(axis=0)).max() < 1e-6
        assert np.abs(np.cross(p - c, sq.forces).sum(axis=0)).max() < 1e-6
        assert sq.normal_forces.max() <= grip * (1 + 1e-6)
        # the independent load share of these forces: the same smallest reserve
        share = load_share(p, n, sq.forces, mu, m_g * AXIS_LOADS, c)
        unloaded = load_share(p, n, sq.forces, mu, np.zeros((1, 3)), c)
        worst = min(share.reserves.min(), unloaded.reserves.min())
        assert worst == pytest.approx(sq.load_reserve, abs=1e-5)
        # held without a slip exactly when each axis' capacity reaches the load
        cap = load_capacity(p, n, sq.forces, mu, AXIS_LOADS, c)
        assert bool(np.all(cap >= m_g * (1 - 1e-6))) == (sq.load_reserve >= -1e-7)


def test_load_squeeze_carries_more_than_the_rest_squeeze():
    """The squeeze chosen for the loads keeps at least the loaded reserve of the squeeze
    chosen at rest (the latter is feasible for the former's program)."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        n = TETRA + 0.3 * rng.normal(size=(4, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        p = 0.04 * n
        loads = 1.0 * AXIS_LOADS
        rest = internal_forces(p, n, 0.5, 3.0, np.zeros(3), "soc")
        if not rest.exists:
            continue
        carried = internal_forces(p, n, 0.5, 3.0, np.zeros(3), "soc", loads=loads)
        share = load_share(p, n, rest.forces, 0.5, loads)
        rest_worst = min(share.reserves.min(), rest.reserve)
        assert carried.load_reserve >= rest_worst - 1e-5


def test_margin_scales_with_the_grip():
    """Holding L G at grip G is holding L at grip 1: the loaded reserve scales with G."""
    p, n = 0.03 * TETRA, TETRA
    one = internal_forces(p, n, 0.5, 1.0, np.zeros(3), loads=0.4 * AXIS_LOADS).load_reserve
    five = internal_forces(p, n, 0.5, 5.0, np.zeros(3), loads=2.0 * AXIS_LOADS).load_reserve
    assert five == pytest.approx(5.0 * one, rel=1e-5)


def test_contacts_that_leave_a_motion_free_have_no_margin():
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0]])  # an antipodal pair turns about its line
    assert passive_hold_margin(0.03 * n, n, 0.5, 0.1, np.zeros(3)) == float("-inf")
    one_side = np.array([[0, 0, 1.0], [0.1, 0, 1.0], [0, 0.1, 1.0]])
    one_side /= np.linalg.norm(one_side, axis=1, keepdims=True)
    assert passive_hold_margin(0.03 * one_side, one_side, 0.5, 0.1, np.zeros(3)) == float("-inf")


def sphere_table(hold, robustness=0.5, friction=0.5):
    return {
        "name": "hold",
        "object": {"type": "sphere", "radius": 0.03},
        "contact": {"friction": friction},
        "task": {"robustness": robustness, "hold": hold},
        "planner": {"metrics_linf": "never"},
        "sites": [{"name": f"s{i}", "start": (0.03 * v).tolist()} for i, v in enumerate(TETRA)],
    }


def test_planner_meets_the_hold_and_the_result_says_so():
    r = plan(problem_from_table(sphere_table(0.5), "."))
    assert r.converged
    js = r.to_json()
    assert js["task"]["hold"] == 0.5
    assert js["hold"]["met"] and js["hold"]["load"] == 0.5
    p = np.array([s["position"] for s in js["sites"]])
    n = np.array([s["normal"] for s in js["sites"]])
    c = np.asarray(js["model"]["center_of_mass"])
    again = passive_hold_margin(p, n, 0.5, 0.5, c)
    assert again >= 0 and again == pytest.approx(js["hold"]["margin"], abs=1e-6)


def test_a_hold_no_grasp_can_meet_stalls_and_names_it():
    # every contact carries a quarter of the load at least in its tangent plane; with
    # mu 0.2 and load 3 N per N of normal force no squeeze keeps them all sticking
    r = plan(problem_from_table(sphere_table(3.0, friction=0.2, robustness=0.1), "."))
    assert r.status == "stalled"
    assert "hold" in r.deficient()
    assert "task.hold" in r.message
    assert r.to_json()["hold"]["met"] is False


def test_auto_hold_is_the_robustness_up_to_the_validation_load():
    from dexqp.planning.problem import AUTO_HOLD_MAX

    low = problem_from_table(sphere_table("auto", robustness=0.3), ".")
    assert low.task.hold == pytest.approx(0.3)
    high = problem_from_table(sphere_table("auto", robustness=1.4), ".")
    assert high.task.hold == pytest.approx(AUTO_HOLD_MAX)
    two = sphere_table("auto")
    two["sites"] = two["sites"][:2]
    assert problem_from_table(two, ".").task.hold == 0.0


@pytest.mark.parametrize("bad", [-1.0, "much", [0.5], float("nan")])
def test_bad_hold_is_one_input_error(bad):
    with pytest.raises(InputError, match="task.hold"):
        problem_from_table(sphere_table(bad), ".")


def perturbed_tetra_table(hold=1.5, robustness=0.3):
    """Four sites on the 3 cm sphere near a regular tetrahedron (normals TETRA + 0.3 N(0,
    I), seed 2): they meet the thresholds of robustness 0.3 but not a hold of 1.5 N per N
    (the regular tetrahedron's margin there is +0.086, these sites' -0.28)."""
    n = TETRA + 0.3 * np.random.default_rng(2).normal(size=(4, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    table = sphere_table(hold, robustness)
    table["planner"]["guidance"] = "off"
    table["sites"] = [{"name": f"s{i}", "start": (0.03 * v).tolist()} for i, v in enumerate(n)]
    return table


def start_state(problem):
    from dexqp.planning.starts import prepare
    from dexqp.planning.state import PlanContext, evaluate

    ctx = PlanContext.from_problem(problem)
    return ctx, evaluate(ctx, prepare(problem), None, ctx.thresholds, 1.0, "start")


def test_hold_gradient_agrees_with_independent_differences():
    ctx, state = start_state(problem_from_table(perturbed_tetra_table(), "."))
    assert state.thresholds_met and state.hold_deficient
    g = ctx.hold_gradient(state.sites, 1e-3)
    assert np.linalg.norm(g) > 0.1  # the margin does change with the sites
    # a second central difference at a third of the step
    np.testing.assert_allclose(ctx.hold_gradient(state.sites, 3e-4), g, atol=0.02 * np.abs(g).max())
    # the directional derivative along random moves of all four sites at once
    rng = np.random.default_rng(0)
    for _ in range(2):
        d = rng.normal(size=g.size)
        h = 5e-4 * ctx.rho
        up = ctx.hold_margin(ctx.move(state.sites, (h * d).reshape(-1, 2)))
        down = ctx.hold_margin(ctx.move(state.sites, (-h * d).reshape(-1, 2)))
        assert (up - down) / (2 * 5e-4) == pytest.approx(g @ d, abs=0.03 * np.abs(g).sum())


def test_hold_gradient_is_kept_for_the_same_sites(monkeypatch):
    """The context's hold gradient at sites it has seen is the one computed there (no
    SOCP), a new step or new sites are computed afresh, and a caller's change to the
    answer does not change the kept one."""
    from dexqp.planning import state as st

    ctx, state = start_state(problem_from_table(perturbed_tetra_table(), "."))
    g = ctx.hold_gradient(state.sites, 1e-3)
    fresh = st.PlanContext.from_problem(ctx.problem)._hold_gradient(state.sites, 1e-3)
    np.testing.assert_array_equal(g, fresh)
    solves = []
    margin = st.PlanContext.hold_margin
    monkeypatch.setattr(
        st.PlanContext, "hold_margin", lambda s, x: solves.append(1) or margin(s, x)
    )
    g[:] = 0.0
    np.testing.assert_array_equal(ctx.hold_gradient(state.sites, 1e-3), fresh)
    assert not solves
    ctx.hold_gradient(state.sites, 3e-4)
    assert len(solves) == 4 * int(ctx.free.sum())
    moved = ctx.move(state.sites, np.full((int(ctx.free.sum()), 2), 1e-4))
    ctx.hold_gradient(moved, 1e-3)
    assert len(solves) == 8 * int(ctx.free.sum())


def test_hold_margin_is_kept_for_the_same_sites(monkeypatch):
    """The context's hold margin at sites it has seen is the SOCP's answer there without
    a new SOCP; other sites solve their own."""
    from dexqp.grasp import internal_forces
    from dexqp.planning import state as st

    first, state = start_state(problem_from_table(perturbed_tetra_table(), "."))
    ctx = st.PlanContext.from_problem(first.problem)  # contexts that have seen no margin
    fresh = st.PlanContext.from_problem(first.problem)
    solves = []
    margin = internal_forces.passive_hold_margin
    monkeypatch.setattr(
        internal_forces,
        "passive_hold_margin",
        lambda *a, **k: solves.append(1) or margin(*a, **k),
    )
    m = ctx.hold_margin(state.sites)
    assert ctx.hold_margin(list(state.sites)) == m == fresh.hold_margin(state.sites)
    assert len(solves) == 2  # ctx once, fresh once
    moved = ctx.move(state.sites, np.full((int(ctx.free.sum()), 2), 1e-3))
    assert ctx.hold_margin(moved) != m and len(solves) == 3


def test_planner_climbs_the_hold_from_sites_that_meet_the_thresholds():
    problem = problem_from_table(perturbed_tetra_table(), ".")
    _, state = start_state(problem)
    assert state.thresholds_met and state.hold_margin < -0.1
    r = plan(problem)
    assert r.converged and r.iterations > 0
    js = r.to_json()
    p = np.array([s["position"] for s in js["sites"]])
    n = np.array([s["normal"] for s in js["sites"]])
    c = np.asarray(js["model"]["center_of_mass"])
    again = passive_hold_margin(p, n, 0.5, 1.5, c)
    assert again >= 0 and again == pytest.approx(js["hold"]["margin"], abs=1e-6)
    assert max(r.deficiency_plus.max(), r.deficiency_minus.max()) <= 1e-6


def test_a_hand_plan_climbs_an_explicit_hold(tmp_path):
    """With a hand, ``task.hold = "auto"`` is 0; set explicitly, the hold is climbed with
    the hand following the sites (inverse kinematics): the Utah/MIT sphere example,
    whose default grasp has no squeeze that carries its m g over a 2.2 N grip (0.9 N per
    N; it carries about 0.8; margin recomputed here),
    converges with the hold met, every joint within its limits, each fingertip's pad on
    its site."""
    from conftest import TASKS

    from dexqp.io.taskfile import load_task

    text = (TASKS / "utah_mit_sphere.toml").read_text()
    assert load_task(TASKS / "utah_mit_sphere.toml").task.hold == 0.0  # "auto" with a hand
    task = tmp_path / "hold.toml"
    load = 0.9  # the sphere's m g over a 2.2 N grip
    task.write_text(text.replace("[task]\n", f"[task]\nhold = {load}\n", 1))
    problem = load_task(task)
    assert problem.task.hold == load
    r = plan(problem)
    assert r.converged, r.message
    js = r.to_json()
    assert js["hold"]["met"] and js["hold"]["margin"] >= 0
    p = np.array([s["position"] for s in js["sites"]])
    n = np.array([s["normal"] for s in js["sites"]])
    c = np.asarray(js["model"]["center_of_mass"])
    assert passive_hold_margin(p, n, 0.5, load, c) == pytest.approx(js["hold"]["margin"], abs=1e-6)
    # once met, the hold stays met along the accepted steps (the polishing keeps it)
    margins = []
    for entry in js["history"]:
        x = np.asarray(entry["sites"])
        margins.append(passive_hold_margin(x, x / np.linalg.norm(x, axis=1)[:, None], 0.5, load, c))
    first = next(i for i, m in enumerate(margins) if m >= 0)
    assert min(margins[first:]) >= -1e-9
    hand = problem.hand.hand
    assert hand.within_limits(r.q, tol=1e-9)
    pads = hand.pad_centres(r.q)
    np.testing.assert_allclose(pads, hand.pad_targets(p, n), atol=2e-4)
    default = plan(load_task(TASKS / "utah_mit_sphere.toml"))
    js0 = default.to_json()
    p0 = np.array([s["position"] for s in js0["sites"]])
    n0 = np.array([s["normal"] for s in js0["sites"]])
    assert passive_hold_margin(p0, n0, 0.5, load, c) < 0


def test_contacts_in_closure_skip_the_support_lp_with_the_same_margin(monkeypatch):
    """passive_hold_margin(closed=True): hard contacts in closure with the inscribed
    pyramid all squeeze, so the support LP is not solved, and the margin is the same
    number; the closure is decided apart by its LP on the planner's primitive wrenches."""
    from dexqp.grasp import internal_forces as inf
    from dexqp.grasp.contact import pyramid_edges
    from dexqp.grasp.internal_forces import tangent_frames
    from dexqp.grasp.metrics import force_closure

    rng = np.random.default_rng(6)
    calls = []
    support = inf._support
    monkeypatch.setattr(inf, "_support", lambda S: calls.append(1) or support(S))
    closed = 0
    for _ in range(12):
        n = TETRA + 0.5 * rng.normal(size=(4, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        p = 0.03 * n
        t1, t2 = tangent_frames(n)
        f = pyramid_edges(n, t1, t2, 0.5, 4)  # (4, k, 3) forces on the object
        W = np.concatenate([f, np.cross(p[:, None, :], f) / 0.03], axis=2)
        if not force_closure(W, distance=False).force_closure:
            continue
        closed += 1
        calls.clear()
        exact = passive_hold_margin(p, n, 0.5, 0.5, np.zeros(3))
        assert len(calls) == 1
        calls.clear()
        known = passive_hold_margin(p, n, 0.5, 0.5, np.zeros(3), closed=True)
        assert not calls and known == exact
    assert closed >= 3
