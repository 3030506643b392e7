"""The initial grasp of a manipulation planned for the motion
(dexqp/manipulation/initial_grasp.py): the task velocities from the motion (checked against
omega x (x - c) + t by hand), the palm pose chosen by how far rule 2 alone carries the
motion (the look-ahead replaced by a stub to fix the answer, and the real one checked
against rule 2 stepped here), and manipulate() using it."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import EXAMPLES

from dexqp.manipulation import rules
from dexqp.manipulation.initial_grasp import (
    DEFAULT_SPEED,
    initial_grasp,
    motion_task_velocities,
    start_grip,
)
from dexqp.manipulation.motion import Motion, MSpaceWeights

ROTATE_TASK = EXAMPLES / "tasks" / "utah_mit_rotate_sphere_point_contact.toml"


@pytest.fixture(scope="module")
def problem():
    """The point-contact rotate-sphere example's problem (approach "auto", task velocities
    +z at 5 cm/s for every finger) with the approach seed 6 and without its passive hold,
    so that the approach's first two poses both converge (the tests below rely on it)."""
    from dataclasses import replace

    from dexqp.io.motion_file import load_manipulation

    problem = load_manipulation(ROTATE_TASK)[0]
    return replace(problem, task=replace(problem.task, hold=0.0)).with_settings(seed=6)


@pytest.fixture(scope="module")
def memo_plans():
    """dexqp.planning.planner.plan memoised on the palm pose and start sites for this
    module's tests (each plans the same approach poses of the example's seed)."""
    import dexqp.planning.planner as planner

    real, memo = planner.plan, {}

    def plan(p, **options):
        h = p.hand
        key = (h.approach, h.palm_position, h.palm_quaternion_xyzw,
               tuple(s.start for s in p.sites), tuple(sorted(options.items())))  # fmt: skip
        if key not in memo:
            memo[key] = real(p, **options)
        return memo[key]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(planner, "plan", plan)
        yield memo


def turn(**kw) -> Motion:
    kw = {"rotation_axis": (0.0, 0.0, 1.0), "rotation_angle_deg": 90.0, "clearance": False,
          **kw}  # fmt: skip
    return Motion(**kw)


def test_task_velocities_are_the_sites_velocities_under_the_motion(problem):
    """v_f = S (theta a x (x_f - c) + t) / max_g |...| at the sites (point contacts: the
    pad centre is the site), S the hand's largest task speed (0.05 m/s), or 0.05 m/s by
    default when the hand gives none; a site on the axis asks nothing."""
    c = np.asarray(problem.center, float)
    r = 0.035
    starts = c + r * np.array([[1.0, 0, 0], [0, 1.0, 0], [-0.6, 0.8, 0], [0, 0, 1.0]])
    fingers = problem.hand.fingers
    v = motion_task_velocities(problem, turn(), starts)
    theta = np.pi / 2
    for f, x in zip(fingers[:3], starts[:3]):
        expected = np.cross([0, 0, theta], x - c)
        expected = 0.05 * expected / (theta * r)  # every equator site is the fastest
        assert v[f] == pytest.approx(expected[None, :], abs=1e-9)
    assert fingers[3] not in v  # on the axis: the motion does not move it
    # a turn and a lift: the fastest (the equator's) at S, the top site at S |t| / |...|
    t = np.array([0.0, 0.0, 0.01])
    both = motion_task_velocities(problem, turn(translation=tuple(t)), starts)
    rate = {f: np.cross([0, 0, theta], x - c) + t for f, x in zip(fingers, starts)}
    fastest = max(np.linalg.norm(u) for u in rate.values())
    for f in fingers:
        assert both[f][0] == pytest.approx(0.05 * rate[f] / fastest, abs=1e-9)
    # no task velocities in the hand: the default speed
    bare = replace(problem, hand=replace(problem.hand, task_velocities={}))
    slow = motion_task_velocities(bare, turn(), starts)
    assert np.linalg.norm(slow[fingers[0]]) == pytest.approx(DEFAULT_SPEED)


#: what initial_grasp reads of a plan that did not converge
STALLED = SimpleNamespace(converged=False, status="stalled", minimised=1.0, iterations=0)


@pytest.mark.parametrize("mode,from_motion", [("motion", True), ("task", False), ("auto", False)])
def test_each_pose_is_planned_with_the_velocities_of_its_start_sites(
    problem, monkeypatch, mode, from_motion
):
    """Every palm pose's plan gets the task velocities from the motion at that pose's
    start sites ("motion"; "auto" with a hand that gives its own keeps them, as "task")."""
    import dexqp.planning.planner as planner

    seen = []

    def record(p, **options):
        seen.append(p)
        return STALLED

    monkeypatch.setattr(planner, "plan", record)
    motion = turn(grasp_candidates=2, grasp_velocities=mode)
    out = initial_grasp(problem, motion, MSpaceWeights(), lambda *a: 0)
    assert len(seen) == 2 and out.velocities is from_motion and out.chosen is None
    for p in seen:
        v = p.hand.task_velocities
        if from_motion:
            expected = motion_task_velocities(p, motion, [s.start for s in p.sites])
            assert set(v) == set(expected)
            for f in v:
                assert np.asarray(v[f]) == pytest.approx(expected[f])
                assert abs(float(np.asarray(v[f])[0, 2])) < 1e-12  # about z: horizontal
        else:
            assert v is problem.hand.task_velocities
    # "auto" without the hand's velocities: from the motion
    bare = replace(problem, hand=replace(problem.hand, task_velocities={}))
    out = initial_grasp(bare, turn(grasp_candidates=1), MSpaceWeights(), lambda *a: 0)
    assert out.velocities is True
    # a given palm pose: its one plan, with the velocities at its start sites
    given = replace(bare, hand=replace(bare.hand, approach="given"))
    seen.clear()
    out = initial_grasp(given, turn(grasp_velocities=mode), MSpaceWeights(), lambda *a: 0)
    assert len(seen) == 1 and out.candidates == () and out.velocities is (mode != "task")
    starts = [s.start for s in given.sites]
    expected = motion_task_velocities(given, turn(), starts) if mode != "task" else {}
    assert set(seen[0].hand.task_velocities) == set(expected)


def test_the_palm_pose_is_the_one_rule_2_carries_farthest(problem, memo_plans):
    """With a look-ahead that passes 1 and 3 steps from the two poses in turn the
    second is taken (the planner alone takes the first converged); one that passes all K
    from the first stops the search there."""
    passes = iter([1, 3])
    asked = []

    def carried(ctx, grip, ds, K):
        asked.append((ctx, grip, ds, K))
        return next(passes)

    motion = turn(grasp_candidates=2, grasp_lookahead=4)
    out = initial_grasp(problem, motion, MSpaceWeights(), carried)
    assert [c.steps for c in out.candidates] == [1, 3], out.note()
    assert all(c.status == "converged" for c in out.candidates)
    assert out.chosen == 1 and out.lookahead == 4
    assert {(a[2], a[3]) for a in asked} == {(1.0 / motion.steps(), 4)}
    # the grasp taken is the second pose's plan: its palm where that look-ahead started
    ctx1, grip1 = asked[1][:2]
    ctx = rules.Context(problem, motion, MSpaceWeights(), out.grasp.q)
    assert ctx.palm_position == pytest.approx(ctx1.palm_position, abs=1e-12)
    assert ctx.hand.joints(out.grasp.q) == pytest.approx(grip1.theta, abs=1e-12)
    assert out.grasp.converged and "palm pose 1 of 2" in out.note()
    # the planner alone (plan(problem)) takes the first converged pose, the first here
    early = initial_grasp(problem, motion, MSpaceWeights(), lambda ctx, grip, ds, K: K)
    assert len(early.candidates) == 1 and early.chosen == 0


def test_the_look_ahead_is_rule_2_alone_in_the_envelope(problem, memo_plans):
    """The manipulation loop's look-ahead from each converged pose counts the rule-2 steps
    that pass the envelope (the fingers follow, pi >= min_manipulability, every directional
    joint margin >= min_joint_margin): stepped here with rules.move and the envelope's
    definition."""
    from dexqp.manipulation.sequence import _lookahead

    motion = turn(grasp_candidates=2, grasp_lookahead=3)
    w = MSpaceWeights()
    out = initial_grasp(problem, motion, w, _lookahead)
    ctx = rules.Context(problem, motion, w, out.grasp.q)
    grip, steps = start_grip(ctx, out.grasp), 0
    while steps < 3:
        trial = rules.move(ctx, grip, 1.0 / motion.steps())
        if trial.grip is None:
            break
        point, fingers = ctx.evaluate(trial.grip)
        if point.pi < motion.min_manipulability:
            break
        if min(f.margin for f in fingers) < motion.min_joint_margin:
            break
        grip, steps = trial.grip, steps + 1
    assert out.candidates[out.chosen].steps == steps
    assert steps == max(c.steps for c in out.candidates)


def test_manipulate_plans_its_grasp_for_the_motion(problem, memo_plans):
    """manipulate() without a grasp: the "migrate" event names the pose taken and the
    steps rule 2 passes from each."""
    from dexqp import manipulate

    motion = turn(grasp_candidates=2, grasp_lookahead=1, max_events=1)
    result = manipulate(problem, motion)
    ev = result.events[0]
    assert (ev.rule, ev.kind) == (1, "migrate")
    assert "palm pose" in ev.note and "of 1 steps" in ev.note, ev.note
    assert result.timing["grasp"] > 0
