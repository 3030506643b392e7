"""Manipulation (paper section 4): the Utah/MIT hand turns a sphere 90 degrees about the
vertical axis (the base frame's z, gravity -z) with finger gaits; every state is checked
independently of the engine (force closure by the LP, fingertips by forward kinematics,
joint limits, the task at the end), plus small analytic checks of M and rule 2's pose."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import EXAMPLES

from dexqp.errors import InputError
from dexqp.manipulation import m_space
from dexqp.manipulation.motion import Motion, MSpaceWeights, rotation_matrix
from dexqp.manipulation.rules import palm_in_object, site_velocity, to_base

ROTATE_TASK = EXAMPLES / "tasks" / "utah_mit_rotate_sphere_point_contact.toml"


def sphere_problem():
    """The rotate-sphere example's grasp problem: the sphere example with point-contact
    fingertips (examples/hands/utah_mit_point_contact.toml) and the approach search's seed
    given in the file."""
    from dexqp.io.motion_file import load_manipulation

    return load_manipulation(ROTATE_TASK)[0]


def rotate_sphere_motion(**kw) -> Motion:
    """A quarter turn about the vertical (the base frame's z, against gravity), in 5 degree
    steps, with the default envelope (pi >= 0.1, directional joint margins >= 0.02 rad),
    without the link clearance (as the example: point contacts cannot turn the sphere with
    their links out of it)."""
    kw = {"rotation_axis": (0.0, 0.0, 1.0), "rotation_angle_deg": 90.0, "step_deg": 5.0,
          "clearance": False, **kw}  # fmt: skip
    return Motion(**kw)


@pytest.fixture(scope="module")
def planned():
    from dexqp.planning.planner import plan

    problem = sphere_problem()
    return problem, plan(problem)


@pytest.fixture(scope="module")
def run(planned):
    from dexqp import manipulate

    problem, grasp = planned
    events = []
    result = manipulate(
        problem, rotate_sphere_motion(), grasp=grasp, progress=lambda e, s: events.append(e)
    )
    return problem, result, events


# -- analytic: M and the pose ---------------------------------------------------------------


def test_coverage_and_stability_analytic():
    t, w = np.array([1.0, 2.0]), np.array([1.0, 1.0])
    assert m_space.coverage([0.0, 0.0], t, w) == 1.0
    assert m_space.coverage([0.5, 1.0], t, w) == pytest.approx(1.0 - 1.5 / 3.0)
    assert m_space.coverage([5.0, 5.0], t, w) == 0.0
    assert m_space.stability(False, [0, 0], t, w, 1.0) == 0.0
    assert m_space.stability(True, [0, 0], t, w, 0.05) == pytest.approx(0.05 / m_space.EPSILON_REF)
    assert m_space.stability(True, [0.5, 1.0], t, w, 1.0) == pytest.approx(0.5)


def test_directional_margins_analytic():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
    theta = np.array([0.2, 0.2, 0.0])
    g = m_space.directional_margins(theta, [1.0, -1.0, 0.0], lo, hi)
    # towards the upper limit 0.8, the lower 0.2; the unmoved joint at its limit: half range
    assert g == pytest.approx([0.8, 0.2, 0.5])
    assert m_space.margin_factor(g, lo, hi) == pytest.approx(0.4)
    c = m_space.finger_conditioning("f", 1.0, theta, [1.0, -1.0, 0.0], lo, hi)
    assert c.factor == pytest.approx(0.5 * 0.4) and c.margin == pytest.approx(0.2)
    assert m_space.proximity(0.25) == 0.25 and m_space.proximity(1.0) == 1.0
    assert m_space.point(1.0, 0.5, 0.25, MSpaceWeights(1, 2, 4)).T == pytest.approx(3.0)


def test_rule2_pose_moves_a_point_with_the_object():
    c = np.array([0.01, -0.02, 0.03])
    m = Motion(rotation_axis=(0, 0, 1), rotation_angle_deg=90.0, translation=(0.0, 0.0, 0.02))
    R, p = m.pose(1.0, c)
    x = c + np.array([0.035, 0.0, 0.0])  # a point of the object, object frame
    # a quarter turn about z through c takes c + r e_x to c + r e_y, then up by t
    assert to_base(R, p, x) == pytest.approx(c + np.array([0.0, 0.035, 0.02]), abs=1e-12)
    assert to_base(R, p, c) == pytest.approx(c + np.array([0.0, 0.0, 0.02]), abs=1e-12)
    # the palm, held in the base frame, seen from the object frame and back
    palm, Rp = np.array([-0.09, 0.01, -0.07]), rotation_matrix((1, 1, 0), 0.3)
    xo, Ro = palm_in_object(R, p, palm, Rp)
    assert to_base(R, p, xo) == pytest.approx(palm) and R @ Ro == pytest.approx(Rp)
    # dx/ds by finite differences of the pose, seen in the object frame
    s, h = 0.4, 1e-6
    Rs, ps = m.pose(s, c)
    fd = (to_base(*m.pose(s + h, c), x) - to_base(*m.pose(s - h, c), x)) / (2 * h)
    assert Rs.T @ fd == pytest.approx(site_velocity(m, c, x, Rs), rel=1e-6, abs=1e-9)


def test_bad_input_is_one_line():
    from dexqp import manipulate
    from dexqp.geometry.analytic import Sphere
    from dexqp.planning.problem import GraspProblem, SiteSpec

    problem = GraspProblem(Sphere(0.03), sites=(SiteSpec("a", (0.03, 0, 0)),))
    with pytest.raises(InputError, match="hand"):
        manipulate(problem, rotate_sphere_motion())
    with pytest.raises(InputError, match="motion"):
        manipulate(sphere_problem(), "turn it")


# -- the sphere, state by state -------------------------------------------------------------


def pad_contact(hand, q, finger, normal):
    """(3,) [m] the point of ``finger``'s pad whose outward normal is -normal, computed here
    from forward kinematics alone: the tip frame's position x and pad axis a (the
    description's pad_normal turned by the frame's rotation), the centre
    ``c = x - rho a`` and the contact ``c - rho n``; x itself when rho = 0."""
    import pinocchio as pin

    i = hand.finger_names.index(finger)
    desc = {fd.name: fd for fd in hand.description.fingers}[finger]
    rho = desc.pad_radius
    pin.forwardKinematics(hand.model, hand.data, q)
    pin.updateFramePlacements(hand.model, hand.data)
    M = hand.data.oMf[hand.fingers[i].frame_id]
    a = M.rotation @ np.asarray(desc.pad_normal, float)
    return M.translation - rho * a - rho * np.asarray(normal, float)


def contacts_of(state):
    from dexqp.grasp.contact import Contacts

    P = np.array([c.position for c in state.contacts])
    N = np.array([c.normal for c in state.contacts])
    T = np.array([c.tangents for c in state.contacts])
    return Contacts(P, N, T[:, 0], T[:, 1])


def closure_of(problem, state) -> bool:
    from dexqp.grasp.metrics import force_closure, wrench_points

    W = wrench_points(
        contacts_of(state), problem.contact.friction, problem.contact.cone_edges,
        problem.center, problem.rho,
    )  # fmt: skip
    return force_closure(W, distance=False).force_closure


def test_the_sphere_turns_90_degrees_with_gaits(run):
    problem, result, events = run
    assert result.status == "reached", result.message
    assert result.gaits() >= 1
    final = result.states[-1]
    R = final.object.matrix()
    angle = np.degrees(np.arctan2(R[1, 0], R[0, 0]))
    assert angle == pytest.approx(90.0, abs=3.0)
    assert R[:, 2] == pytest.approx([0, 0, 1], abs=1e-9)  # turned about z only
    assert [e.kind for e in events] == [e.kind for e in result.events]
    kinds = [e.kind for e in result.events]
    assert "lift" in kinds and "place" in kinds and "migrate" not in kinds
    for i, e in enumerate(result.events):
        if e.kind == "lift":
            assert [x.kind for x in result.events[i : i + 3]] == ["lift", "relocate", "place"]
    d = result.to_dict()
    assert d["schema"] == "dexqp.manipulation/1" and len(d["states"]) == len(result.states)


def test_every_state_in_force_closure(run):
    problem, result, _ = run
    for st in result.states:
        assert closure_of(problem, st), f"state {st.index}: not in force closure"


def test_every_lift_leaves_a_subset_that_holds(run):
    problem, result, _ = run
    for e in result.events:
        if e.kind == "lift":
            st = result.states[e.state]
            assert e.finger not in {c.site for c in st.contacts}
            assert len(st.contacts) == len(problem.hand.fingers) - 1
            assert closure_of(problem, st)


def assert_joints_in_limits_and_pads_on_sites(problem, st):
    """The state's joints within their limits, and each contact's pad point (its centre
    by forward kinematics less rho n, base frame) in the object frame on its site, the
    site on the surface (the fingertip itself when rho = 0)."""
    hand = problem.hand.hand
    theta = np.array([st.q[n] for n in hand.joint_names])
    assert np.all(theta >= hand.lower - 1e-9) and np.all(theta <= hand.upper + 1e-9)
    q = hand.configuration(st.palm_position, st.palm_quaternion_xyzw, theta)
    R, p = st.object.matrix(), st.object.position
    for c in st.contacts:
        x_obj = R.T @ (pad_contact(hand, q, c.site, R @ c.normal) - p)
        assert np.linalg.norm(x_obj - c.position) < 1e-4, (st.index, c.site)
        assert problem.surface.distance(c.position[None])[0] < 1e-6


def test_fingertips_on_the_surface_and_joints_within_limits(run):
    problem, result, _ = run
    for st in result.states:
        assert_joints_in_limits_and_pads_on_sites(problem, st)
    palms = {tuple(np.round(s.palm_position, 12)) for s in result.states}
    assert len(palms) == 1  # the palm is held fixed in the base frame


def test_final_state_meets_the_task(run):
    problem, result, _ = run
    assert_final_state_meets_the_task(problem, result)


def assert_final_state_meets_the_task(problem, result):
    """Every finger on the object in the last state, its wrench set meeting the twelve
    thresholds (an independent deficiency computation) and the contacts in closure."""
    from dexqp.grasp.metrics import wrench_points
    from dexqp.grasp.wrench_set import deficiency

    final = result.states[-1]
    assert len(final.contacts) == len(problem.hand.fingers)
    W = wrench_points(
        contacts_of(final), problem.contact.friction, problem.contact.cone_edges,
        problem.center, problem.rho,
    )  # fmt: skip
    dp, dm = deficiency(W, problem.task.t_plus, problem.task.t_minus)
    assert max(dp.max(), dm.max()) <= 1e-6
    assert closure_of(problem, final)


def test_m_space_in_range_and_zeta_monotone(run):
    _, result, _ = run
    zetas = []
    for st in result.states:
        for v in (st.m_space.xi, st.m_space.pi, st.m_space.zeta):
            assert 0.0 <= v <= 1.0
        assert st.m_space.zeta == pytest.approx(st.progress)
        zetas.append(st.m_space.zeta)
    assert all(b >= a - 1e-12 for a, b in zip(zetas, zetas[1:]))
    # states with all four contacts meet the task: xi is its epsilon factor alone
    assert all(s.m_space.xi > 0 for s in result.states)


def test_hold_refuses_a_subset_without_force_closure(run):
    """rule 1's hold check against the LP: on the final grip, the three fingers without
    the thumb are on one side of the sphere."""
    from dexqp.manipulation import rules

    problem, result, _ = run
    final = result.states[-1]
    ctx = rules.Context(
        problem, result.motion, result.weights,
        problem.hand.hand.configuration(final.palm_position, final.palm_quaternion_xyzw),
    )  # fmt: skip
    sites = {c.site: problem.surface.locate(c.position) for c in final.contacts}
    theta = np.array([final.q[n] for n in problem.hand.hand.joint_names])
    grip = rules.Grip(final.progress, sites, theta, {})
    for f in sites:
        rest = [g for g in sites if g != f]
        sub = type(final)(
            **{**final.__dict__, "contacts": tuple(c for c in final.contacts if c.site != f)}
        )
        h = rules.hold(ctx, grip, rest)
        assert h.closure == closure_of(problem, sub)
        assert not h.ok or h.closure


def test_a_lifted_subset_is_judged_by_the_lift_hold_not_the_tasks(run):
    """A finger may be lifted only if the contacts left meet the lift's passive hold
    ``m(motion.lift_hold) >= 0`` (computed here from the sites alone,
    :func:`dexqp.grasp.internal_forces.passive_hold_margin`), whatever ``task.hold`` asks
    of the full grips: with a task hold no squeeze of these contacts carries (2 N per N)
    and no lift hold, every lifted subset of the run is still liftable; with that load as
    the lift hold, every one is refused (in force closure, the key named); at the load
    the lifted states carry, the verdict is the margin's."""
    from dataclasses import replace

    from dexqp.grasp.internal_forces import passive_hold_margin
    from dexqp.manipulation import rules

    problem, result, _ = run
    hand = problem.hand.hand
    lifts = [result.states[e.state] for e in result.events if e.kind == "lift"]
    assert lifts
    verdicts = {}
    for task_hold, lift in ((2.0, 0.0), (0.0, 2.0), (2.0, 0.25)):
        held = replace(problem, task=replace(problem.task, hold=task_hold))
        motion = replace(result.motion, lift_hold=lift)
        for st in lifts:
            palm = hand.configuration(st.palm_position, st.palm_quaternion_xyzw)
            ctx = rules.Context(held, motion, result.weights, palm)
            sites = {c.site: problem.surface.locate(c.position) for c in st.contacts}
            theta = np.array([st.q[n] for n in hand.joint_names])
            h = rules.hold(ctx, rules.Grip(st.progress, sites, theta, {}), list(sites))
            assert h.closure, st.index
            if lift == 0:
                assert h.ok and h.passive is None, (st.index, h.reason)
                continue
            P = np.array([c.position for c in st.contacts])
            N = np.array([c.normal for c in st.contacts])
            m = passive_hold_margin(P, N, problem.contact.friction, lift, problem.center)
            assert h.ok == (m >= 0) and h.passive == (m >= 0), (lift, st.index, m)
            assert h.ok or "motion.lift_hold" in h.reason
            verdicts.setdefault(lift, []).append(h.ok)
    assert not any(verdicts[2.0]) and any(verdicts[0.25])


def test_a_step_that_loses_the_tasks_hold_is_refused_and_rule_1_fires(run, planned, monkeypatch):
    """Rule 2's envelope keeps the task's passive hold of the full grip: with ``task.hold
    = L`` a step whose moved grip has ``m(L) < 0`` (the margin computed here from the sites
    alone) is refused with kind "hold" and rule 1 is asked for a gait; one with ``m(L) >=
    0`` is taken. From the state the run's first rule-2 step left (as a grasp of its own)
    at L = 2 N per N, which no squeeze of these contacts carries, the first step loses the
    hold; with no gait (rule 1 stubbed) the stop names ``task.hold``."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    from dexqp import manipulate
    from dexqp.grasp.internal_forces import passive_hold_margin
    from dexqp.manipulation import rules, sequence

    problem, result, _ = run
    _, grasp = planned
    hand = problem.hand.hand
    st = result.states[next(e.state for e in result.events if e.kind == "move") - 1]
    motion = rotate_sphere_motion()
    R, p = motion.pose(st.progress, problem.center)
    Rp = Rotation.from_quat(st.palm_quaternion_xyzw).as_matrix()
    x, Ro = palm_in_object(R, p, st.palm_position, Rp)
    theta = np.array([st.q[n] for n in hand.joint_names])
    located = {c.site: problem.surface.locate(c.position) for c in st.contacts}
    sites = {f: located[f] for f in problem.hand.fingers}
    # the state as a grasp at s = 0: its object frame is the base frame
    start = replace(
        grasp,
        sites=tuple(sites.values()),
        q=hand.configuration(x, joints=theta, palm_rotation=Ro),
    )
    P = np.array([sp.position for sp in sites.values()])
    N = np.array([sp.normal for sp in sites.values()])
    verdicts = {}
    for L in (2.0, 0.05):
        m = passive_hold_margin(P, N, problem.contact.friction, L, problem.center)
        held = replace(problem, task=replace(problem.task, hold=L))
        ctx = rules.Context(held, motion, MSpaceWeights(), start.q)
        trial = rules.move(ctx, rules.Grip(0.0, sites, theta, {}), 1.0 / motion.steps())
        assert trial.grip is not None
        why = sequence._envelope(ctx, trial)
        verdicts[L] = m >= 0
        if m >= 0:
            assert why is None, (L, m, why)
        else:
            assert why[0] == "hold" and "task.hold" in why[1], (L, m, why)
    assert verdicts == {2.0: False, 0.05: True}
    asked = []
    monkeypatch.setattr(sequence, "_rule1", lambda ctx, g, ds, t, why, p=None: asked.append(why))
    held = replace(problem, task=replace(problem.task, hold=2.0))
    stopped = manipulate(held, motion, grasp=start)
    assert asked and all(w[0] == "hold" for w in asked)
    assert stopped.status == "relax_task" and stopped.relax == "task.hold", stopped.message
    assert not [e for e in stopped.events if e.kind == "move"]


def test_without_a_grasp_rule_1_migrates_every_site(planned, monkeypatch):
    """No contact system yet: the planner's grasp (here the fixture's, as plan returns it)
    is the first state, recorded as a rule-1 "migrate" event."""
    import dexqp.planning.planner as planner
    from dexqp import manipulate

    problem, grasp = planned
    calls, real_plan = [], planner.plan

    def first_plan(p, **options):  # the initial grasp given; rule 1's relocations planned
        return real_plan(p, **options) if options else calls.append(p) or grasp

    monkeypatch.setattr(planner, "plan", first_plan)
    # a lift by 1 cm (along +x the grasp's ring finger, at its abduction limit, cannot
    # follow: rule 1 then finds no relocation that lets the step pass)
    # (grasp_candidates = 0: the planner's own choice of palm pose, plan(problem) once;
    # tests/test_manipulation_initial_grasp.py has the choice for the motion)
    motion = Motion(translation=(0.0, 0.0, 0.01), step_m=0.005, clearance=False,
                    grasp_candidates=0)  # fmt: skip
    result = manipulate(problem, motion)
    assert calls == [problem]
    assert (result.events[0].rule, result.events[0].kind) == (1, "migrate")
    assert result.states[0].progress == 0.0
    assert len(result.states) > 1, result.message
    # a commanded push: the centre of mass moves by s t, the object does not turn
    final = result.states[-1]
    assert final.progress > 0.0, result.message
    assert final.object.matrix() == pytest.approx(np.eye(3), abs=1e-12)
    assert final.object.position == pytest.approx([0, 0, 0.01 * final.progress], abs=1e-12)
    hand = problem.hand.hand
    for st in result.states:
        theta = np.array([st.q[n] for n in hand.joint_names])
        q = hand.configuration(st.palm_position, st.palm_quaternion_xyzw, theta)
        for c in st.contacts:  # the pads' contact points pushed along with the object
            tip = pad_contact(hand, q, c.site, c.normal)
            assert np.linalg.norm(tip - (c.position + st.object.position)) < 1e-4


def test_no_rule_improves_names_the_requirement(planned):
    """An envelope no grip meets (pi >= 1) ends with relax_task naming it."""
    from dexqp import manipulate

    problem, grasp = planned
    # a lowering along -z, which every finger of the grasp can follow (pi < 1 all the
    # same; along +z the ring finger, at its abduction limit, cannot)
    motion = Motion(translation=(0, 0, -0.01), step_m=0.001, min_manipulability=1.0,
                    clearance=False)  # fmt: skip
    result = manipulate(problem, motion, grasp=grasp)
    assert result.status == "relax_task" and not result.reached
    assert result.relax == "motion.min_manipulability"
    assert "no rule improves" in result.message
    assert all(s.m_space.pi < 1.0 for s in result.states)


def test_hold_resists_a_commanded_wrench_within_the_efforts(run):
    """With a commanded wrench the hold asks for contact forces in the cones and joint
    torques tau = J^T f within the URDF efforts (about 1 N m): a 1 N push is held, a
    1000 N push needs torques of the order of 1000 N x 0.05 m and is refused."""
    from dexqp.manipulation import rules

    problem, result, _ = run
    final = result.states[-1]
    hand = problem.hand.hand
    palm = hand.configuration(final.palm_position, final.palm_quaternion_xyzw)
    sites = {c.site: problem.surface.locate(c.position) for c in final.contacts}
    theta = np.array([final.q[n] for n in hand.joint_names])
    grip = rules.Grip(final.progress, sites, theta, {})
    verdicts = []
    for push in (1.0, 1000.0):
        motion = Motion(rotation_axis=(0, 0, 1), rotation_angle_deg=90.0,
                        wrench=(push, 0.0, 0.0, 0.0, 0.0, 0.0))  # fmt: skip
        ctx = rules.Context(problem, motion, result.weights, palm)
        verdicts.append(rules.hold(ctx, grip, list(sites)))
    assert verdicts[0].ok and verdicts[0].forces is True
    assert not verdicts[1].ok and verdicts[1].closure and verdicts[1].forces is False
    assert "efforts" in verdicts[1].reason


def test_max_events_stops_the_sequence(planned):
    from dexqp import manipulate

    problem, grasp = planned
    motion = rotate_sphere_motion(max_events=3)
    result = manipulate(problem, motion, grasp=grasp)
    # the loop stops at the first state with >= 3 events; a gait's three are not split
    assert result.status == "max_events" and 3 <= len(result.events) <= 3 + 2
    assert len(result.states) == len(result.events) + 1  # state 0 and one per event
    assert result.states[-1].progress < 1.0


def test_a_failed_initial_plan_is_reported(planned, monkeypatch):
    from dataclasses import replace

    import dexqp.planning.planner as planner
    from dexqp import manipulate
    from dexqp.errors import UnreachableSite

    problem, grasp = planned
    motion = rotate_sphere_motion(grasp_candidates=0)  # plan(problem) once

    def unreachable(p):
        raise UnreachableSite("site thumb (finger thumb) is unreachable")

    monkeypatch.setattr(planner, "plan", unreachable)
    result = manipulate(problem, motion)
    assert result.status == "relax_task" and result.states == ()
    assert "unreachable" in result.message and result.to_dict()["states"] == []
    monkeypatch.setattr(planner, "plan", lambda p: replace(grasp, status="stalled"))
    result = manipulate(problem, motion)
    assert (result.status, result.relax) == ("relax_task", "task.robustness")
    assert [e.kind for e in result.events] == ["migrate"] and len(result.states) == 1


def test_relax_names_the_joint_when_relocations_meet_the_task_but_do_not_help(planned, monkeypatch):
    """The index cannot follow any step and every relocation of it meets the task without
    changing anything: the stop names the index joint nearest its limit (not
    task.robustness, which is for relocations that do not meet the task)."""
    from dataclasses import replace

    from dexqp import manipulate
    from dexqp.manipulation import rules

    problem, grasp = planned
    hand = problem.hand.hand
    full = dict(zip(problem.hand.fingers, grasp.sites))

    stuck = rules.Move(None, ("index",), {"index": 1e-3})
    monkeypatch.setattr(rules, "move", lambda ctx, grip, ds: stuck)

    def relocate(ctx, grip, finger, start, *args, **kw):
        return rules.Relocation(replace(grip, sites=dict(full)), None, "")

    monkeypatch.setattr(rules, "relocate", relocate)
    result = manipulate(problem, rotate_sphere_motion(), grasp=grasp)
    theta = hand.joints(grasp.q)
    idx = list(hand.finger("index").joint_indices)
    gap = np.minimum(theta[idx] - hand.lower[idx], hand.upper[idx] - theta[idx])
    nearest = hand.joint_names[idx[int(np.argmin(gap))]]
    assert (result.status, result.relax) == ("relax_task", f"joint limit {nearest}")
    assert "relocations of index meet the task" in result.message
    assert [e.kind for e in result.events] == []


# -- the second example: a commanded push -----------------------------------------------------

PUSH_TASK = EXAMPLES / "tasks" / "utah_mit_push_sphere.toml"


@pytest.fixture(scope="module")
def push_run():
    from dexqp import manipulate
    from dexqp.io.motion_file import load_manipulation

    problem, motion, weights = load_manipulation(PUSH_TASK)
    return problem, manipulate(problem, motion, weights)


def test_the_sphere_is_pushed_1_cm(push_run):
    """examples/tasks/utah_mit_push_sphere.toml, the shipped hand with rolling pads (0.01 m):
    the centre of mass moves 1 cm along +y (within the file's 0.2 mm), the object does not
    turn, any gait a lift-relocate-place, and every state checked here: force
    closure by the LP, joints within limits, the pads' contact points (forward kinematics)
    on their sites, a lifted subset in force closure, the final grip meeting the task."""
    problem, result = push_run
    assert min(problem.hand.hand.pad_radii) == pytest.approx(0.01)  # the rolling pads
    assert result.status == "reached", result.message
    kinds = [e.kind for e in result.events]
    for i, k in enumerate(kinds):
        if k == "lift":
            assert kinds[i : i + 3] == ["lift", "relocate", "place"]
    final = result.states[-1]
    assert final.object.matrix() == pytest.approx(np.eye(3), abs=1e-12)
    assert np.linalg.norm(final.object.position - [0.0, 0.01, 0.0]) <= 2e-4
    hand = problem.hand.hand
    for st in result.states:
        assert closure_of(problem, st), f"state {st.index}: not in force closure"
        theta = np.array([st.q[n] for n in hand.joint_names])
        assert np.all(theta >= hand.lower - 1e-9) and np.all(theta <= hand.upper + 1e-9)
        q = hand.configuration(st.palm_position, st.palm_quaternion_xyzw, theta)
        for c in st.contacts:  # no rotation: object frame = base frame less the shift
            tip = pad_contact(hand, q, c.site, c.normal) - st.object.position
            assert np.linalg.norm(tip - c.position) < 1e-4, (st.index, c.site)
    for e in result.events:
        if e.kind == "lift":
            assert len(result.states[e.state].contacts) == len(problem.hand.fingers) - 1
    assert_final_state_meets_the_task(problem, result)


# -- the link clearance while the object moves, and the gait states in simulation -----------


def link_clearance(problem, state) -> float:
    """[m] the smallest link constraint value of ``state``'s hand (dexqp.hand.clearance: a
    sphere of the links' cover outside the object by its margin, the pad links by their
    allowance, the digits apart), computed here from the state alone: the palm turned into
    the object frame, ``(R^T (x_palm - p), R^T R_palm)``."""
    from scipy.spatial.transform import Rotation

    from dexqp.hand.clearance import HandClearance

    hand = problem.hand.hand
    R, p = state.object.matrix(), state.object.position
    Rp = Rotation.from_quat(state.palm_quaternion_xyzw).as_matrix()
    theta = np.array([state.q[n] for n in hand.joint_names])
    q = hand.configuration(R.T @ (state.palm_position - p), joints=theta, palm_rotation=R.T @ Rp)
    fingers = [c.site for c in state.contacts]
    cons = HandClearance(hand, problem.surface, fingers, None, problem.hand.clearance)
    return min(float(np.min(g)) for _, g in cons.values(q) if g.size)


def test_the_push_keeps_every_link_out_of_the_object(push_run):
    """motion.clearance (default true): every state of the push, lifted ones included, has
    its links outside the sphere within the planner's tolerance (hand.reach_tolerance)."""
    problem, result = push_run
    assert result.motion.clearance
    tol = problem.hand.reach_tolerance
    for st in result.states:
        assert link_clearance(problem, st) >= -tol, st.index


def test_without_the_clearance_the_turn_puts_links_into_the_sphere(run):
    """The rotate example (motion.clearance = false): the point-contact fingers follow
    their sites by rolling their links into the sphere, by more than 1 mm beyond the pad
    links' allowance; the first state (the planned grasp, clearance enforced) is valid."""
    problem, result, _ = run
    assert not result.motion.clearance
    depths = [link_clearance(problem, st) for st in result.states]
    assert depths[0] >= -problem.hand.reach_tolerance
    assert min(depths) < -1e-3


def test_rule_2_refuses_a_step_that_puts_a_link_into_the_object(planned):
    """The first 1 mm step of a lowering along -z from the example's grasp (along +z its
    ring finger, at its abduction limit, cannot follow): without the
    clearance the fingers follow it with a link inside the object (beyond the planner's
    tolerance); with it, the step is refused (the fingers named), or taken with every link
    out within the tolerance."""
    from dexqp.manipulation import rules

    problem, grasp = planned
    tol = problem.hand.reach_tolerance
    sites = dict(zip(problem.hand.fingers, grasp.sites))
    theta = problem.hand.hand.joints(grasp.q)
    grip = rules.Grip(0.0, sites, theta, {f: sp.position for f, sp in sites.items()})
    lift = {"translation": (0.0, 0.0, -0.01), "step_m": 0.001}
    off = rules.Context(problem, Motion(clearance=False, **lift), MSpaceWeights(), grasp.q)
    on = rules.Context(problem, Motion(clearance=True, **lift), MSpaceWeights(), grasp.q)
    assert off.constraints(sites) is None
    free = rules.move(off, grip, 0.1)
    assert free.grip is not None and free.violation == 0.0
    q = off.q(free.grip.s, free.grip.theta)
    assert on.constraints(sites).violation(q) > tol  # the free step's links enter
    kept = rules.move(on, grip, 0.1)
    if kept.grip is None:
        assert kept.unreachable and set(kept.unreachable) <= set(sites)
        assert kept.violation > tol or max(kept.residuals.values()) > rules.TIP_TOLERANCE
    else:
        assert on.constraints(sites).violation(on.q(kept.grip.s, kept.grip.theta)) <= tol


def test_gait_states_are_the_states_around_each_lift_and_place(run):
    from dexqp.manipulation.simulation import gait_states

    _, result, _ = run
    rows = gait_states(result)
    lifts = [e for e in result.events if e.kind == "lift"]
    places = [e for e in result.events if e.kind == "place"]
    assert [i for r, _, i in rows if r == "before"] == [e.state - 1 for e in lifts]
    assert [i for r, _, i in rows if r == "lifted"] == [e.state for e in lifts]
    assert [i for r, _, i in rows if r == "after"] == [e.state for e in places]
    assert rows[0] == ("start", 0, 0) or rows[0][2] == 0
    last = len(result.states) - 1
    assert rows[-1][2] == last
    for role, _gait, i in rows:
        st = result.states[i]
        assert len(st.contacts) == (3 if role == "lifted" else 4), (role, i)


def test_the_push_states_in_mujoco(push_run):
    """check_gait_states: each state's clearance as computed here, and the fingertips
    validation's directions held (0-6, all 6 when held)."""
    pytest.importorskip("mujoco")
    from dexqp.manipulation.simulation import check_gait_states

    problem, result = push_run
    checks = check_gait_states(problem, result, ("fingertips",))
    assert checks and checks[0].state == 0 and checks[-1].state == len(result.states) - 1
    for c in checks:
        assert c.clearance.links == pytest.approx(link_clearance(problem, result.states[c.state]))
        assert 0 <= c.directions["fingertips"] <= 6
        assert not c.held["fingertips"] or c.directions["fingertips"] == 6
    with pytest.raises(InputError, match="validate"):
        check_gait_states(problem, result, ("both",))


def test_rolled_cone_is_the_largest_angle_a_pad_has_rolled_to(push_run, run):
    """rules.rolled_cone, the pad cone a relocation accepts for the fingers kept on their
    sites: the largest angle between a pad normal and the inward normal at its site,
    computed here from the pad's centre and apex in the base frame (forward kinematics,
    a_f = (x_f - c_f) / rho_f), plus the slack; 0 with point contacts (no pad rolls)."""
    from dexqp.manipulation import rules

    for (problem, result), point_contacts in ((push_run, False), (run[:2], True)):
        hand = problem.hand.hand
        for st in (result.states[0], result.states[-1]):
            palm = hand.configuration(st.palm_position, st.palm_quaternion_xyzw)
            ctx = rules.Context(problem, result.motion, result.weights, palm)
            sites = {c.site: problem.surface.locate(c.position) for c in st.contacts}
            theta = np.array([st.q[n] for n in hand.joint_names])
            grip = rules.Grip(st.progress, sites, theta, {})
            got = rules.rolled_cone(ctx, grip, list(sites))
            if point_contacts:
                assert got == 0.0
                continue
            q = hand.configuration(st.palm_position, st.palm_quaternion_xyzw, theta)
            X, C = hand.fingertip_positions(q), hand.pad_centres(q)
            R = st.object.matrix()
            angles = []
            for c in st.contacts:
                i = hand.finger_names.index(c.site)
                a = (X[i] - C[i]) / hand.pad_radii[i]
                angles.append(np.degrees(np.arccos(np.clip(-a @ (R @ c.normal), -1, 1))))
            assert got == pytest.approx(max(angles) + rules.ROLLED_CONE_SLACK, abs=1e-6)
            assert rules.rolled_cone(ctx, grip, []) == 0.0


def test_motion_clearance_must_be_a_boolean():
    with pytest.raises(InputError, match="motion.clearance"):
        Motion(rotation_angle_deg=10.0, clearance="yes")
    assert Motion(rotation_angle_deg=10.0).clearance is True


@pytest.mark.parametrize("passes", [{"reset": 1, "current": 2, "margin": 3}, {"reset": 3}])
def test_rule_1_ranks_relocations_by_the_steps_they_let_pass(planned, monkeypatch, passes):
    """Rule 1's candidates for the blocking finger (the index): from its reset point, from
    its current site, and, only when neither lets the next LOOKAHEAD steps pass, from the
    reset point with hand.joint_margin = RELOCATION_JOINT_MARGIN. Each stub candidate lets
    a set number of steps pass; the one that lets the most pass is the gait taken."""
    from dataclasses import replace

    from dexqp.manipulation import rules, sequence

    problem, grasp = planned
    sites = dict(zip(problem.hand.fingers, grasp.sites))
    theta = problem.hand.hand.joints(grasp.q)
    grip = rules.Grip(0.0, sites, theta, {f: sp.position for f, sp in sites.items()})
    ctx = rules.Context(problem, rotate_sphere_motion(), MSpaceWeights(), grasp.q)
    reset = sites["index"].position + np.array([0.0, 0.0, 0.01])
    calls = []

    def relocate(ctx, lifted, finger, start, fingers=None, task=None, joint_margin=None, **kw):
        near = np.allclose(start, reset)
        tag = "margin" if joint_margin is not None else ("reset" if near else "current")
        calls.append((finger, tag, joint_margin))
        placed = {**lifted.placed, "tag": tag, "s0": lifted.s}
        return rules.Relocation(replace(lifted, sites=dict(sites), placed=placed), None, "")

    def move(ctx, g, ds):
        tag = g.placed.get("tag")
        taken = round((g.s - g.placed.get("s0", 0.0)) / ds)
        if tag is None or taken >= passes.get(tag, 0):
            return rules.Move(None, ("index",), {"index": 1e-3})
        return rules.Move(replace(g, s=g.s + ds), (), {})

    monkeypatch.setattr(rules, "relocate", relocate)
    monkeypatch.setattr(rules, "move", move)
    monkeypatch.setattr(rules, "reset_point", lambda ctx, g, f: reset)
    monkeypatch.setattr(rules, "hold", lambda ctx, g, fingers: rules.Hold(True, True, None))
    ds = 1.0 / 18
    gait = sequence._rule1(ctx, grip, ds, move(ctx, grip, ds), ("ik", "index cannot follow"))
    assert [k for k, *_ in gait] == ["lift", "relocate", "place"] and gait[0][1] == "index"
    best = max(passes, key=passes.get)
    assert gait[-1][2].placed["tag"] == best
    index_calls = [c for c in calls if c[0] == "index"]
    assert index_calls[:2] == [("index", "reset", None), ("index", "current", None)]
    margins = [c for c in index_calls if c[1] == "margin"]
    if max(passes.get("reset", 0), passes.get("current", 0)) >= sequence.LOOKAHEAD:
        assert not margins
    else:
        assert margins == [("index", "margin", sequence.RELOCATION_JOINT_MARGIN)]
    assert sequence._lookahead(ctx, gait[-1][2], ds) == min(passes[best], sequence.LOOKAHEAD)


def _stub_grip(planned, clearance=False):
    """The planned sphere grasp as rule 1's grip at s = 0, with its context."""
    from dexqp.manipulation import rules

    problem, grasp = planned
    sites = dict(zip(problem.hand.fingers, grasp.sites))
    theta = problem.hand.hand.joints(grasp.q)
    grip = rules.Grip(0.0, sites, theta, {f: sp.position for f, sp in sites.items()})
    motion = rotate_sphere_motion(clearance=clearance)
    return rules.Context(problem, motion, MSpaceWeights(), grasp.q), grip


def _limit_move(limit):
    """A rule-2 stub: a step passes when it ends at most ``limit(grip)`` beyond the s at
    which the grip was placed (``grip.placed["s0"]``, 0 when absent)."""
    from dataclasses import replace

    from dexqp.manipulation import rules

    def move(ctx, g, ds):
        if g.s + ds - g.placed.get("s0", 0.0) > limit(g) + 1e-12:
            return rules.Move(None, ("middle", "ring"), {"middle": 2e-3, "ring": 1e-3})
        return rules.Move(replace(g, s=g.s + ds), (), {})

    return move


def test_lookahead_counts_the_halved_steps(planned, monkeypatch):
    """A grip that can follow the motion 1.3 steps far: one whole step passes, the next
    whole and half steps do not, a quarter step does (the sequence's halvings), and then
    none: the look-ahead is 1.25 steps (a whole-step count would say 1)."""
    from dexqp.manipulation import rules, sequence

    ctx, grip = _stub_grip(planned)
    ds = 1.0 / 18
    monkeypatch.setattr(rules, "move", _limit_move(lambda g: 1.3 * ds))
    monkeypatch.setattr(sequence, "_envelope", lambda ctx, t: None if t.grip else ("ik", ""))
    assert sequence.HALVINGS == 2
    assert sequence._lookahead(ctx, grip, ds) == pytest.approx(1.25)
    assert sequence._lookahead(ctx, grip, ds, steps=1) == pytest.approx(1.0)


def _rule1_with(planned, monkeypatch, candidates, clearance=False):
    """Rule 1 on the planned grip with stub relocations: ``candidates[finger] = (shift
    [m] of its site, T of the placed grip, steps [of ds] the placed grip can follow)`` (a
    finger not listed has no relocation); the middle and ring block the step; every
    finger is liftable. Returns the gait and the relocate calls."""
    from dataclasses import replace
    from types import SimpleNamespace

    from dexqp.manipulation import rules, sequence

    ctx, grip = _stub_grip(planned, clearance)
    ds = 1.0 / 18
    calls = []

    def relocate(ctx, lifted, finger, start, fingers=None, task=None, **kw):
        calls.append((finger, kw.get("joint_margin"), kw.get("clearance_margin")))
        if finger not in candidates:
            return rules.Relocation(None, None, "no")
        shift, T, steps = candidates[finger]
        sites = dict(grip.sites)
        sp = sites[finger]
        sites[finger] = replace(sp, position=sp.position + shift * np.asarray(sp.t1))
        placed = {**lifted.placed, "T": T, "steps": steps, "s0": lifted.s}
        return rules.Relocation(replace(lifted, sites=sites, placed=placed), None, "")

    point = lambda g: SimpleNamespace(T=g.placed.get("T", 0.5), pi=1.0)  # noqa: E731
    monkeypatch.setattr(ctx, "evaluate", lambda g: (point(g), []))
    monkeypatch.setattr(ctx, "hold_margin", lambda points, load=None: None)  # stub rule 2
    monkeypatch.setattr(rules, "relocate", relocate)
    monkeypatch.setattr(rules, "move", _limit_move(lambda g: g.placed.get("steps", 0) * ds))
    monkeypatch.setattr(rules, "hold", lambda ctx, g, fingers: rules.Hold(True, True, None))
    trial = rules.move(ctx, grip, ds)
    why = ("ik", "middle, ring cannot follow")
    return sequence._rule1(ctx, grip, ds, trial, why), calls


def test_rule_1_takes_the_gait_that_gets_the_motion_farthest(planned, monkeypatch):
    """Two fingers block the step, so no single gait lets a whole step pass: the ring's
    relocation lets half a step pass, the middle's none (at a higher T). The ring's gait
    is taken (ranked by T alone, the middle's was)."""
    candidates = {"middle": (5e-3, 2.0, 0.0), "ring": (5e-3, 1.0, 0.5)}
    gait, _ = _rule1_with(planned, monkeypatch, candidates)
    assert gait is not None and gait[0][1] == "ring"
    assert gait[-1][2].placed["steps"] == 0.5


def test_rule_1_takes_no_gait_that_leaves_the_site_where_it_is(planned, monkeypatch):
    """The blocking middle's only relocation raises T but moves its site by less than
    MIN_RELOCATION and lets no step pass: no gait (it would be taken again and again);
    moved by 5 mm it is taken, as before."""
    from dexqp.manipulation import sequence

    still = 0.2 * sequence.MIN_RELOCATION
    gait, _ = _rule1_with(planned, monkeypatch, {"middle": (still, 2.0, 0.0)})
    assert gait is None
    gait, _ = _rule1_with(planned, monkeypatch, {"middle": (5e-3, 2.0, 0.0)})
    assert gait is not None and gait[0][1] == "middle"


def test_rule_1_relocates_a_blocking_finger_with_a_clearance_margin(planned, monkeypatch):
    """With the link clearance kept and no relocation letting the next LOOKAHEAD steps
    pass, a blocking finger is relocated last with the clearance margin
    RELOCATION_CLEARANCE_MARGIN (a finger that does not block, and the turn without the
    clearance, never)."""
    from dexqp.manipulation import sequence

    margin = sequence.RELOCATION_CLEARANCE_MARGIN
    candidates = {f: (5e-3, 1.0, 0.0) for f in ("index", "middle", "ring")}
    _, calls = _rule1_with(planned, monkeypatch, candidates, clearance=True)
    with_margin = sorted({f for f, _, c in calls if c is not None})
    assert with_margin == ["middle", "ring"]
    assert all(c == pytest.approx(margin) for _, _, c in calls if c is not None)
    _, calls = _rule1_with(planned, monkeypatch, candidates, clearance=False)
    assert all(c is None for _, _, c in calls)


def test_relocate_plans_with_the_clearance_margin(planned, monkeypatch):
    """rules.relocate hands its clearance margin to the planner (the larger of it and the
    hand's), and leaves the hand's margin without one."""
    from dataclasses import replace

    import dexqp.planning.planner as planner
    from dexqp.errors import DexqpError
    from dexqp.manipulation import rules

    ctx, grip = _stub_grip(planned, clearance=True)
    seen = []

    def plan(problem, **kw):
        seen.append(problem.hand.clearance.margin)
        raise DexqpError("stub")

    monkeypatch.setattr(planner, "plan", plan)
    lifted = replace(grip, sites={f: sp for f, sp in grip.sites.items() if f != "index"})
    start = grip.sites["index"].position
    own = ctx.clearance.margin
    for margin in (None, 3e-3, 0.5 * own):
        rel = rules.relocate(ctx, lifted, "index", start, clearance_margin=margin)
        assert rel.grip is None and "stub" in rel.note
    assert seen == pytest.approx([own, max(own, 3e-3), own])


# -- the turn with the rolling pads and the link clearance kept --------------------------------

PAD_TURN_TASK = EXAMPLES / "tasks" / "utah_mit_rotate_sphere.toml"


@pytest.fixture(scope="module")
def pad_turn():
    """examples/tasks/utah_mit_rotate_sphere.toml as a user runs it: the initial grasp
    planned for the motion, then the rules."""
    from dexqp import manipulate
    from dexqp.io.motion_file import load_manipulation

    problem, motion, weights = load_manipulation(PAD_TURN_TASK)
    return problem, manipulate(problem, motion, weights)


def test_the_pads_turn_the_sphere_90_degrees_with_the_links_out(pad_turn):
    """The issue's turn on a physical hand: the shipped rolling pads (0.01 m), the link
    clearance kept; 90 degrees (within 3) about z with at least one lift-relocate-place
    gait, and every state checked here: joints within limits, the pads' contact points
    (forward kinematics) on their sites on the surface, the contacts in force closure
    (the lifted subsets too), every link outside the object by its margin (a lifted
    finger, whose joints have not moved yet, still as a finger in contact; likewise at a
    relocate state for which no hover was found, which keeps the lifted joints) and the
    final grip meeting the task."""
    problem, result = pad_turn
    hand = problem.hand.hand
    assert min(hand.pad_radii) == pytest.approx(0.01) and result.motion.clearance
    assert result.status == "reached", result.message
    R = result.states[-1].object.matrix()
    assert np.degrees(np.arctan2(R[1, 0], R[0, 0])) == pytest.approx(90.0, abs=3.0)
    assert R[:, 2] == pytest.approx([0, 0, 1], abs=1e-9)
    kinds = [e.kind for e in result.events]
    assert kinds.count("lift") >= 1
    for i, k in enumerate(kinds):
        if k == "lift":
            assert kinds[i : i + 3] == ["lift", "relocate", "place"]
    lifted = {e.state: (e.finger, e.state) for e in result.events if e.kind == "lift"}
    for e in result.events:  # a relocate state without a hover keeps the lifted joints
        if e.kind == "relocate" and result.states[e.state].q == result.states[e.state - 1].q:
            lifted[e.state] = (e.finger, e.state - 1)
    tol = problem.hand.reach_tolerance
    for st in result.states:
        assert_joints_in_limits_and_pads_on_sites(problem, st)
        assert closure_of(problem, st), st.index
        if st.index in lifted:  # the finger just lifted: its pad still on its site
            f, i = lifted[st.index]
            site = next(c for c in result.states[i - 1].contacts if c.site == f)
            st = dataclasses.replace(st, contacts=(*st.contacts, site))
        assert link_clearance(problem, st) >= -tol, st.index
    assert_final_state_meets_the_task(problem, result)


def test_every_relocate_state_has_the_finger_off_the_object(pad_turn):
    """At each relocate state the lifted finger hovers: its joints are not the lifted
    state's, its pad centre (forward kinematics, in the object frame) is at least
    rho + HOVER_CLEAR outside the sphere (analytic: |c - centre| - radius) and within
    HOVER of its target above the new site, ``p + (rho + HOVER) n``. (Gait 3's middle
    cannot reach the full HOVER along the normal: a joint limit.)"""
    from dexqp.manipulation import rules

    problem, result = pad_turn
    hand = problem.hand.hand
    radius = 0.035
    for e in result.events:
        if e.kind != "relocate":
            continue
        st, lifted = result.states[e.state], result.states[e.state - 1]
        assert st.q != lifted.q, e.index
        placed = next(c for c in result.states[e.state + 1].contacts if c.site == e.finger)
        theta = np.array([st.q[n] for n in hand.joint_names])
        q = hand.configuration(st.palm_position, st.palm_quaternion_xyzw, theta)
        R, p = st.object.matrix(), st.object.position
        c = R.T @ (hand.pad_centres(q)[hand.finger_names.index(e.finger)] - p)
        rho = hand.pad_radii[hand.finger_names.index(e.finger)]
        centre = np.asarray(problem.center, float)
        assert np.linalg.norm(c - centre) - radius >= rho + rules.HOVER_CLEAR - 1e-9, e.index
        target = placed.position + (rho + rules.HOVER) * placed.normal
        assert np.linalg.norm(c - target) <= rules.HOVER + 1e-9, e.index
