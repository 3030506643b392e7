"""The fingers' workspace at a palm pose (dexqp.hand.workspace) and the seat started
there (dexqp.planning.workspace_start, ApproachSettings.workspace): the kept samples'
conditions recomputed with a separate Pinocchio model, a pose that only the workspace
start seats, determinism."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from conftest import TASKS

from dexqp.errors import InputError
from dexqp.geometry.analytic import Sphere
from dexqp.grasp.metrics import force_closure
from dexqp.hand.clearance import ClearanceSettings
from dexqp.hand.workspace import sample_workspace
from dexqp.io.taskfile import load_task
from dexqp.planning.approach import ApproachSettings, approach_search
from dexqp.planning.problem import GraspProblem, SiteSpec, Task
from dexqp.planning.state import PlanContext
from dexqp.planning.workspace_start import workspace_start

CENTRE = np.array([0.004, -0.003, 0.002])
RADIUS = 0.04


@pytest.fixture(scope="module")
def seated():
    """The Utah/MIT hand of the sphere example seated at the approach search's best pose
    on a 4 cm sphere (off the origin): (problem at the pose, its context, seated q)."""
    example = load_task(TASKS / "utah_mit_sphere.toml")
    setup = replace(example.hand, palm_position=None, approach="auto")
    sites = tuple(SiteSpec(f, (0.0, 0.0, 0.0)) for f in setup.fingers)
    problem = GraspProblem(
        surface=Sphere(RADIUS, center=tuple(CENTRE)), task=Task(robustness=0.5), sites=sites
    )
    problem = replace(problem, hand=setup, solver=example.solver)
    problem = problem.with_settings(max_start_distance=1.0)
    placed = approach_search(problem, count=1, settings=ApproachSettings(workspace="off"))
    placed = placed.problems[0]
    ctx = PlanContext.from_problem(placed)
    h = placed.hand
    points = [placed.surface.locate(np.array(s.start)) for s in placed.sites]
    seat = h.seat(h.approach_configuration(), points, placed.surface, ctx.free, 100)
    assert seat.converged
    return placed, ctx, seat.q


def test_kept_samples_touch_within_the_cone_recomputed(seated):
    """Every kept sample, recomputed with a fixed-base model of the URDF placed at the
    palm pose: the pad centre's distance to the sphere is rho within the reach, the gap
    reported is that distance's error, and the pad normal is within the cone."""
    problem, _, q = seated
    hand, setup = problem.hand.hand, problem.hand
    reach, cone = 0.01, 40.0
    ws = sample_workspace(
        hand, q, problem.surface, setup.fingers, ClearanceSettings(pad_cone=cone), 300, reach, 5
    )
    model = pin.buildModelFromUrdf(str(hand.description.urdf))
    data = model.createData()
    palm = pin.XYZQUATToSE3(q[:7])
    described = {f.name: f for f in hand.description.fingers}
    checked = 0
    for cands in ws.fingers:
        finger = hand.finger(cands.finger)
        local = np.asarray(described[cands.finger].pad_normal or (0.0, 0.0, 1.0), float)
        rho = described[cands.finger].pad_radius
        assert np.all(np.diff(cands.gaps) >= 0)  # smallest gap first
        for k in range(cands.count):
            theta = pin.neutral(model)
            theta[:] = q[7:]
            for name, value in zip(finger.joints, cands.joints[k]):
                theta[model.joints[model.getJointId(name)].idx_q] = value
            pin.framesForwardKinematics(model, data, theta)
            M = palm * data.oMf[model.getFrameId(finger.tip_frame)]
            a = M.rotation @ local
            c = M.translation - rho * a
            r = np.linalg.norm(c - CENTRE)
            n = (c - CENTRE) / r
            assert abs(r - RADIUS - rho) <= reach + 1e-12
            assert np.isclose(cands.gaps[k], abs(r - RADIUS - rho), atol=1e-9)
            assert -n @ a >= np.cos(np.radians(cone)) - 1e-12
            assert np.isclose(cands.cosines[k], -n @ a, atol=1e-9)
            assert np.allclose(cands.sites[k].position, CENTRE + RADIUS * n, atol=1e-9)
            checked += 1
    assert checked >= 2 * len(setup.fingers)  # the sample found candidates to check


def test_kept_links_are_outside_and_a_far_palm_keeps_nothing(seated):
    problem, _, q = seated
    setup = problem.hand
    st = ClearanceSettings()
    ws = sample_workspace(setup.hand, q, problem.surface, setup.fingers, st, 200, seed=2)
    for i, cands in enumerate(ws.fingers):
        for k in range(cands.count):
            qk = ws.configuration(setup.hand, [None] * i + [k] + [None] * (len(ws.fingers) - i - 1))
            normals = np.tile(cands.sites[k].normal, (len(ws.fingers), 1))
            report = setup.constraints(problem.surface, normals).report(qk)
            # the finger's links (its pad link by at most the allowance, max_dip) outside
            assert report["fingers"][cands.finger]["clearance_m"] >= -st.max_dip - 1e-12
    far = q.copy()
    far[:3] += 0.5  # no pad can reach the sphere
    ws = sample_workspace(setup.hand, far, problem.surface, setup.fingers, st, 200)
    assert all(c.count == 0 for c in ws.fingers)


def _curled(seated, finger="index"):
    """The seated palm pose, palm fixed, with ``finger`` curled to its flexion limits
    (its fingertip then 13 mm from the sphere, the pad 44 degrees off the normal)."""
    problem, ctx, q = seated
    hand = problem.hand.hand
    theta = hand.joints(q)
    idx = list(hand.finger(finger).joint_indices)[1:]  # the flexion joints
    theta[idx] = hand.upper[idx]
    setup = replace(
        problem.hand.at_pose(q[:3], q[3:7]),
        palm="fixed",
        preshape=dict(zip(hand.joint_names, theta.tolist())),
    )
    q0 = setup.approach_configuration()
    points = [problem.surface.locate(x) for x in setup.fingertips(q0)]
    return setup, q0, points


def test_workspace_start_seats_a_pose_the_preshape_cannot(seated):
    problem, ctx, _ = seated
    setup, q0, points = _curled(seated)
    index = setup.fingers.index("index")
    preshape = setup.seat(q0, points, problem.surface, ctx.free, 100)
    # the local seat cannot uncurl the finger with the palm held
    assert not preshape.converged and preshape.residuals[index] > 5e-3
    start = workspace_start(ctx, setup, problem.surface, q0, points, 1.0, 0.1, seed=0)
    assert start.choice[index] is not None
    assert np.array_equal(start.q[:7], q0[:7])  # the palm at the pose
    moved = replace(setup, preshape=dict(zip(setup.hand.joint_names, start.q[7:].tolist())))
    assert np.array_equal(moved.approach_configuration(), start.q)
    sites = [problem.surface.locate(p.position) for p in start.points]
    seat = moved.seat(start.q, sites, problem.surface, ctx.free, 100)
    assert seat.converged
    assert np.allclose(seat.q[:7], q0[:7], atol=1e-12)  # the palm stayed fixed
    # the pads on their sites, within the cone, as the clearance itself reports
    cons = moved.constraints(problem.surface, np.array([p.normal for p in seat.sites]))
    assert cons.violation(seat.q) <= 1e-5
    targets = moved.hand.pad_targets(
        [p.position for p in seat.sites], [p.normal for p in seat.sites], moved.fingers
    )
    assert np.allclose(moved.hand.pad_centres(seat.q), targets, atol=1e-5)
    # the choice scores by the approach's objective: Phi recomputed from the context
    d = np.maximum(0.0, ctx.thresholds - ctx.supports(list(start.points)))
    assert np.isclose(start.objective, float(ctx.weights @ d**2), atol=1e-12)
    closed = force_closure(ctx.wrenches(list(start.points))[0], distance=False).force_closure
    assert start.closure == (bool(closed) and start.objective <= 1e-9)


def test_workspace_start_is_deterministic(seated):
    problem, ctx, _ = seated
    setup, q0, points = _curled(seated)
    a = workspace_start(ctx, setup, problem.surface, q0, points, 1.0, 0.1, seed=(3, 1))
    b = workspace_start(ctx, setup, problem.surface, q0, points, 1.0, 0.1, seed=(3, 1))
    c = workspace_start(ctx, setup, problem.surface, q0, points, 1.0, 0.1, seed=(4, 1))
    assert np.array_equal(a.q, b.q) and a.choice == b.choice
    assert all(np.array_equal(x.position, y.position) for x, y in zip(a.points, b.points))
    for fa, fb in zip(a.workspace.fingers, b.workspace.fingers):
        assert np.array_equal(fa.joints, fb.joints) and np.array_equal(fa.samples, fb.samples)
    assert not np.array_equal(a.q, c.q)


def test_sampler_and_settings_check_their_input(seated):
    problem, _, q = seated
    setup = problem.hand
    with pytest.raises(InputError, match="approach.workspace_samples"):
        sample_workspace(setup.hand, q, problem.surface, setup.fingers, samples=0)
    with pytest.raises(InputError, match="approach.workspace_reach"):
        sample_workspace(setup.hand, q, problem.surface, setup.fingers, reach=-1.0)
    with pytest.raises(InputError, match="approach.workspace"):
        ApproachSettings(workspace="sometimes")
    with pytest.raises(InputError, match="approach.workspace_samples"):
        ApproachSettings(workspace_samples=1.5)
    with pytest.raises(InputError, match="approach.workspace_reach"):
        ApproachSettings(workspace_reach=0.0)


def test_approach_falls_back_to_the_workspace_start(seated):
    """The automatic approach with the palm held and the index curled: no pose of the
    four tried is seated from the preshape; with the fallback, the workspace starts seat
    one, and its placed problem starts from that start's joints and sites."""
    problem, _, _ = seated
    setup, _, _ = _curled(seated)
    auto = replace(problem, hand=replace(setup, approach="auto", palm_position=None))
    off = approach_search(auto, count=1, settings=ApproachSettings(ik_checks=4, workspace="off"))
    assert not any(c.reached for c in off.chosen) and off.workspace_seats == 0
    fallback = ApproachSettings(ik_checks=4, workspace="fallback")
    search = approach_search(auto, count=1, settings=fallback)
    cand, placed = search.chosen[0], search.problems[0]
    assert cand.reached and cand.start == "workspace"
    assert 1 <= search.workspace_seats <= search.ik_checks <= 4
    assert np.array_equal(placed.hand.preshape_joints(), cand.joints)
    assert np.array_equal(np.array([s.start for s in placed.sites]), cand.sites)


def test_a_centre_the_surface_cannot_locate_is_not_kept(seated):
    """A surface that raises NumericalError locating a pad centre (a mesh's offset does
    for a centre projected onto the mesh itself): that candidate is dropped, no error."""
    from dexqp.errors import NumericalError

    problem, _, q = seated
    setup = problem.hand

    class Refusing(Sphere):
        def locate(self, x):
            raise NumericalError("a fingertip centre on the mesh itself: no contact normal")

    ws = sample_workspace(setup.hand, q, problem.surface, setup.fingers, samples=200, seed=2)
    assert sum(c.count for c in ws.fingers) > 0
    refusing = Refusing(RADIUS, center=tuple(CENTRE))
    ws = sample_workspace(setup.hand, q, refusing, setup.fingers, samples=200, seed=2)
    assert all(c.count == 0 for c in ws.fingers)
