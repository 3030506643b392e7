"""Automatic hand approach (dexqp.planning.approach): poses, scores, determinism, planning
from the chosen poses with the Utah/MIT hand and with a hand written here, task files."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from conftest import TASKS, write_task

from dexqp.errors import InputError
from dexqp.geometry.analytic import Sphere
from dexqp.grasp.contact import wrenches_at
from dexqp.grasp.wrench_set import DIRECTIONS, support
from dexqp.hand.model import load_hand
from dexqp.hand.setup import HandSetup
from dexqp.io.taskfile import load_task
from dexqp.planning.approach import (
    ApproachSettings,
    approach_candidates,
    approach_search,
    fibonacci_directions,
    pose_rotation,
)
from dexqp.planning.planner import plan
from dexqp.planning.problem import GraspProblem, SiteSpec, Task

# ---------------------------------------------------------------- a hand of another shape

#: two fingers side by side on the +y edge of a plate, an opposed three-joint thumb on
#: the -y edge; every digit points along the plate's +z and closes towards the others
PINCER_URDF = """<?xml version="1.0"?>
<robot name="pincer">
  <link name="plate"><inertial><mass value="0.2"/>
    <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link>
{digits}
</robot>
"""


def _digit(name, xyz, axis, lengths, abduction=False):
    """A digit: optional abduction about +z at the mount, then flexion joints about
    ``axis`` with links of ``lengths`` [m] along +z; the pad 8 mm inside the last link."""
    out, parent = [], "plate"
    if abduction:
        out.append(
            f'<joint name="{name}_abd" type="revolute"><parent link="{parent}"/>'
            f'<child link="{name}_hub"/><origin xyz="{xyz}"/><axis xyz="0 0 1"/>'
            f'<limit lower="-0.6" upper="0.6" effort="1.0" velocity="4"/></joint>'
            f'<link name="{name}_hub"><inertial><mass value="0.01"/>'
            f'<inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>'
            f"</inertial></link>"
        )
        parent, xyz = f"{name}_hub", "0 0 0"
    for k, length in enumerate(lengths):
        link = f"{name}_l{k}"
        out.append(
            f'<joint name="{name}_flex{k}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{link}"/><origin xyz="{xyz}"/><axis xyz="{axis}"/>'
            f'<limit lower="-0.5" upper="1.6" effort="1.0" velocity="5"/></joint>'
            f'<link name="{link}"><inertial><origin xyz="0 0 {length / 2}"/>'
            f'<mass value="0.02"/><inertia ixx="4e-6" ixy="0" ixz="0" iyy="4e-6" iyz="0"'
            f' izz="1e-7"/></inertial></link>'
        )
        parent, xyz = link, f"0 0 {length}"
    inward = "-0.008" if axis.startswith("1") else "0.008"  # towards the opposite edge
    out.append(
        f'<joint name="{name}_pad_joint" type="fixed"><parent link="{parent}"/>'
        f'<child link="{name}_pad"/><origin xyz="0 {inward} {lengths[-1]}"/></joint>'
        f'<link name="{name}_pad"/>'
    )
    return "\n".join(out)


PINCER_DESCRIPTION = """name = "pincer"
urdf = "pincer.urdf"
[fingers.left]
tip_frame = "left_pad"
[fingers.right]
tip_frame = "right_pad"
[fingers.thumb]
tip_frame = "thumb_pad"
"""

#: flexion that opens the digits to about 4 cm apart
PINCER_PRESHAPE = {
    "left_flex0": 0.1,
    "left_flex1": 0.2,
    "right_flex0": 0.1,
    "right_flex1": 0.2,
    "thumb_flex0": 0.1,
    "thumb_flex1": 0.1,
    "thumb_flex2": 0.1,
}


@pytest.fixture(scope="module")
def pincer(tmp_path_factory):
    """The pincer hand, written to a temporary folder and loaded from its description."""
    folder = tmp_path_factory.mktemp("pincer")
    digits = "\n".join(
        [
            _digit("left", "0.025 0.05 0.01", "1 0 0", [0.05, 0.04], abduction=True),
            _digit("right", "-0.025 0.05 0.01", "1 0 0", [0.05, 0.04], abduction=True),
            _digit("thumb", "0 -0.05 0.01", "-1 0 0", [0.045, 0.035, 0.025], abduction=True),
        ]
    )
    (folder / "pincer.urdf").write_text(PINCER_URDF.format(digits=digits))
    (folder / "pincer.toml").write_text(PINCER_DESCRIPTION)
    return folder / "pincer.toml"


def hand_problem(setup: HandSetup, surface, robustness: float = 0.5) -> GraspProblem:
    """A grasp problem of ``setup`` on ``surface`` (starts: placeholders at the centre)."""
    sites = tuple(SiteSpec(f, (0.0, 0.0, 0.0)) for f in setup.fingers)
    problem = GraspProblem(surface=surface, task=Task(robustness=robustness), sites=sites)
    return replace(problem, hand=setup).with_settings(max_start_distance=1.0)


@pytest.fixture(scope="module")
def utah_sphere():
    """The Utah/MIT hand of the sphere example on a 4 cm sphere, approach auto."""
    example = load_task(TASKS / "utah_mit_sphere.toml")
    setup = replace(example.hand, palm_position=None, approach="auto")
    return replace(hand_problem(setup, Sphere(0.04)), solver=example.solver)


# ---------------------------------------------------------------- geometry of the poses


def test_fibonacci_directions_unit_and_balanced():
    D = fibonacci_directions(64)
    assert np.allclose(np.linalg.norm(D, axis=1), 1.0)
    assert np.linalg.norm(D.mean(axis=0)) < 0.02
    # nearly uniform: every direction's nearest neighbour within 2x the mean spacing
    G = D @ D.T
    np.fill_diagonal(G, -1)
    nearest = np.arccos(np.clip(G.max(axis=1), -1, 1))
    assert nearest.max() < 2.0 * nearest.mean()


@pytest.mark.parametrize("roll", [0.0, 0.7, 2.5])
def test_pose_rotation_points_the_axis_at_the_centre(roll):
    rng = np.random.default_rng(1)
    a, u = rng.normal(size=3), rng.normal(size=3)
    a, u = a / np.linalg.norm(a), u / np.linalg.norm(u)
    R = pose_rotation(a, u, roll)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R @ a, -u, atol=1e-12)
    # the roll turns the pose about u by exactly that angle
    R0 = pose_rotation(a, u, 0.0)
    # R = turn R0 with turn = exp(roll [w]x) about w = +-u (Rodrigues)
    turn = R @ R0.T
    w = -u
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    rodrigues = np.eye(3) + np.sin(roll) * K + (1 - np.cos(roll)) * K @ K
    assert np.allclose(turn, rodrigues, atol=1e-12)


def test_default_axis_is_the_mean_preshaped_fingertip(pincer):
    """The default approach axis, from a fresh fixed-base Pinocchio model of the URDF."""
    setup = HandSetup(load_hand(pincer), None, preshape=PINCER_PRESHAPE, approach="auto")
    model = pin.buildModelFromUrdf(str(pincer.parent / "pincer.urdf"))
    data = model.createData()
    q = pin.neutral(model)
    for name, value in PINCER_PRESHAPE.items():
        q[model.joints[model.getJointId(name)].idx_q] = value
    pin.framesForwardKinematics(model, data, q)
    tips = [data.oMf[model.getFrameId(f"{f}_pad")].translation for f in setup.fingers]
    g = np.mean(tips, axis=0)
    assert np.allclose(setup.axis(), g / np.linalg.norm(g), atol=1e-12)
    assert setup.axis()[2] > 0.9  # this hand reaches along its plate's +z
    given = replace(setup, approach_axis=(0.0, 0.0, 2.0))
    assert np.allclose(given.axis(), [0.0, 0.0, 1.0])


# ---------------------------------------------------------------- the search


def test_candidates_placed_scored_and_projected(utah_sphere):
    search = approach_search(utah_sphere, count=3)
    assert len(search.problems) == 3 and search.poses == 32 * 6 * 2
    assert search.total_s >= search.score_s > 0 and search.ik_checks >= 3
    setup = utah_sphere.hand
    axis = setup.axis()
    task = utah_sphere.task
    phi0 = float(task.weights @ task.thresholds**2)
    ell = float(np.max(np.linalg.norm(setup.palm_tips(), axis=1)))
    scores = [c.score for c in search.chosen]
    assert scores == sorted(scores) or all(c.closure for c in search.chosen)
    rays = set()
    for problem, cand in zip(search.problems, search.chosen):
        h = problem.hand
        assert h.approach == "given" and cand.reached
        q = h.approach_configuration()
        R = h.hand.palm_pose(q).rotation
        u = (np.asarray(h.palm_position) - utah_sphere.center) / np.linalg.norm(h.palm_position)
        assert np.allclose(R @ axis, -u, atol=1e-9)  # the axis points at the centre
        tips = h.fingertips(q)
        assert np.allclose(tips, cand.fingertips, atol=1e-12)
        expected = 0.04 * tips / np.linalg.norm(tips, axis=1, keepdims=True)  # radial
        starts = np.array([s.start for s in problem.sites])
        assert np.allclose(starts, expected, atol=1e-12)
        # the score, recomputed from the task's definitions
        pts = [problem.surface.locate(x) for x in starts]
        W, _ = wrenches_at(pts, 0.5, 4, utah_sphere.center, utah_sphere.rho, False)
        delta = np.maximum(0.0, task.thresholds - support(W, DIRECTIONS))
        phi = float(task.weights @ delta**2)
        reach = np.linalg.norm(tips - expected, axis=1).mean()
        assert np.isclose(cand.objective, phi, atol=1e-12)
        assert np.isclose(cand.score, phi + phi0 * (reach / ell) ** 2, atol=1e-12)
        rays.add(tuple(np.round(cand.ray, 9)))
    assert len(rays) == 3  # one pose per ray


def test_best_utah_candidate_converges_on_a_sphere(utah_sphere):
    best = approach_candidates(utah_sphere, count=1)[0]
    result = plan(best)
    assert result.status == "converged", result.message
    assert max(result.deficiency) <= 1e-6
    assert result.metrics.force_closure


def test_search_is_deterministic(utah_sphere):
    a = approach_search(utah_sphere, count=2, seed=3)
    b = approach_search(utah_sphere, count=2, seed=3)
    c = approach_search(utah_sphere, count=2, seed=4)
    for x, y in zip(a.chosen, b.chosen):
        assert np.array_equal(x.palm_position, y.palm_position)
        assert np.array_equal(x.palm_quaternion_xyzw, y.palm_quaternion_xyzw)
        assert np.array_equal(x.sites, y.sites)
    assert not np.allclose(a.chosen[0].palm_position, c.chosen[0].palm_position)


def test_given_pose_is_a_candidate_too(utah_sphere):
    example = load_task(TASKS / "utah_mit_sphere.toml")
    setup = replace(utah_sphere.hand, palm_position=example.hand.palm_position)
    search = approach_search(replace(utah_sphere, hand=setup), count=1)
    assert search.poses == 32 * 6 * 2 + 1
    given = [c for c in search.candidates if c.given]
    assert len(given) == 1
    assert np.allclose(given[0].palm_position, example.hand.palm_position)


def test_pincer_hand_converges_on_a_sphere(pincer):
    setup = HandSetup(
        load_hand(pincer), None, preshape=PINCER_PRESHAPE, approach="auto", ik_solver="daqp"
    )
    problem = hand_problem(setup, Sphere(0.03, center=(0.01, -0.02, 0.005)))
    result = plan(replace(problem, hand=replace(problem.hand, approach_candidates=4)))
    assert result.status == "converged", result.message
    assert result.metrics.force_closure
    assert 1 <= len(result.starts) <= 4
    assert [r["chosen"] for r in result.starts].count(True) == 1
    assert result.starts[0]["approach_search"]["poses"] == 32 * 6 * 2
    # the fingertips end on the sites
    tips = result.problem.hand.fingertips(result.q)
    assert np.allclose(tips, result.positions(), atol=1e-3)


def test_no_hand_and_bad_count_are_input_errors(utah_sphere):
    with pytest.raises(InputError, match="hand"):
        approach_search(replace(utah_sphere, hand=None))
    with pytest.raises(InputError, match="hand.approach_candidates"):
        approach_search(utah_sphere, count=0)
    with pytest.raises(InputError, match="approach.rolls"):
        ApproachSettings(rolls=0)
    with pytest.raises(InputError, match="approach.standoffs"):
        ApproachSettings(standoffs=(-1.0,))


# ---------------------------------------------------------------- task files

#: the sphere example's hand and task velocities (without them the manipulability polishing
#: can move sites that start in closure out of it), no palm pose
AUTO_TASK = """
name = "auto"
solver = "clarabel"
[object]
type = "sphere"
radius = 0.04
[task]
robustness = 0.5
[hand]
description = "utah_mit"
{extra}
[hand.preshape]
index_flex1 = 0.6
index_flex2 = 0.6
index_flex3 = 0.6
middle_flex1 = 0.6
middle_flex2 = 0.6
middle_flex3 = 0.6
ring_flex1 = 0.6
ring_flex2 = 0.6
ring_flex3 = 0.6
thumb_flex1 = 0.5
thumb_flex2 = 0.5
thumb_flex3 = 0.3
[hand.task_velocities]
index = [[0.0, 0.0, 0.05]]
middle = [[0.0, 0.0, 0.05]]
ring = [[0.0, 0.0, 0.05]]
thumb = [[0.0, 0.0, 0.05]]
[planner]
max_start_distance = 1.0
"""


def test_auto_task_file_loads_without_solving_and_plans(tmp_path, monkeypatch):
    path = write_task(tmp_path, AUTO_TASK.format(extra='approach = "auto"'))

    def no_ik(*args, **kwargs):
        raise AssertionError("inverse kinematics at load time")

    monkeypatch.setattr("dexqp.hand.setup.solve_ik", no_ik)
    problem = load_task(path)
    assert problem.hand.approach == "auto" and problem.hand.palm_position is None
    assert problem.hand.approach_candidates == 4
    with pytest.raises(InputError, match="hand.palm_position"):
        problem.hand.approach_configuration()
    monkeypatch.undo()
    result = plan(problem)
    assert result.status == "converged", result.message
    assert result.starts[0]["approach"]["reached"] is True
    out = json.loads(json.dumps(result.to_json()))  # the records are JSON-ready
    assert out["starts"][0]["approach_search"]["poses"] == 32 * 6 * 2
    assert out["hand"]["palm"]["position"] is not None


def test_auto_is_the_default_without_a_palm_position(tmp_path):
    problem = load_task(write_task(tmp_path, AUTO_TASK.format(extra="approach_candidates = 2")))
    assert problem.hand.approach == "auto" and problem.hand.approach_candidates == 2
    example = load_task(TASKS / "utah_mit_sphere.toml")
    # the Utah/MIT examples search from their given pose (the pads kept facing the object)
    assert example.hand.approach == "auto" and example.hand.approach_axis is None


@pytest.mark.parametrize(
    "extra, key",
    [
        ('approach = "sometimes"', "hand.approach"),
        ("approach = 1", "hand.approach"),
        ('approach = "given"', "hand.palm_position"),
        ("approach_axis = [0, 0, 0]", "hand.approach_axis"),
        ("approach_axis = [1, 0]", "hand.approach_axis"),
        ("approach_candidates = 0", "hand.approach_candidates"),
        ("approach_candidates = 1.5", "hand.approach_candidates"),
    ],
)
def test_bad_approach_keys_name_the_key(tmp_path, extra, key):
    path = write_task(tmp_path, AUTO_TASK.format(extra=extra))
    with pytest.raises(InputError) as info:
        load_task(path)
    msg = str(info.value)
    assert "\n" not in msg and f"{key}: expected" in msg and str(path) in msg


def test_a_pose_whose_hand_cannot_be_seated_is_passed_over(utah_sphere, monkeypatch):
    """approach_plan plans the next pose when one raises UnreachableSite (a palm fixed
    30 cm away here), and raises that error only when every pose does."""
    import dexqp.planning.approach as approach
    from dexqp.errors import UnreachableSite

    search = approach_search(utah_sphere, count=1)
    good = search.problems[0]
    far = replace(good, hand=replace(good.hand, palm_position=(-0.4, 0.0, -0.07), palm="fixed"))
    with pytest.raises(UnreachableSite):
        plan(far)
    two = replace(search, problems=(far, good), chosen=(search.chosen[0],) * 2)
    monkeypatch.setattr(approach, "approach_search", lambda *a, **k: two)
    result = plan(utah_sphere)
    assert result.converged, result.message
    assert len(result.starts) == 1  # the seated pose; the far one was passed over
    none = replace(search, problems=(far, far), chosen=(search.chosen[0],) * 2)
    monkeypatch.setattr(approach, "approach_search", lambda *a, **k: none)
    with pytest.raises(UnreachableSite):
        plan(utah_sphere)


def test_pincer_hand_seated_from_its_workspace_converges_on_a_sphere(pincer):
    """The seat started from the fingers' workspace (ApproachSettings.workspace = "first"),
    for a hand of another shape: the pose is reached from there and plans to closure."""
    setup = HandSetup(
        load_hand(pincer), None, preshape=PINCER_PRESHAPE, approach="auto", ik_solver="daqp"
    )
    problem = hand_problem(setup, Sphere(0.03, center=(0.01, -0.02, 0.005)))
    search = approach_search(problem, count=1, settings=ApproachSettings(workspace="first"))
    cand, placed = search.chosen[0], search.problems[0]
    assert cand.reached and cand.start == "workspace" and search.workspace_seats >= 1
    assert cand.record(0)["seat_start"] == "workspace"
    # the plan starts from the workspace start's joints, on its sites
    assert np.allclose(placed.hand.preshape_joints(), cand.joints, atol=0.0)
    assert np.array_equal(np.array([s.start for s in placed.sites]), cand.sites)
    result = plan(placed)
    assert result.status == "converged", result.message
    assert result.metrics.force_closure
    tips = result.problem.hand.fingertips(result.q)
    assert np.allclose(tips, result.positions(), atol=1e-3)


def test_workspace_last_seats_every_preshape_first(pincer, monkeypatch):
    """ApproachSettings.workspace = "last": the poses whose preshape seat fails are seated
    from the workspace only after every checked pose's preshape seat, and are planned
    after the preshape-seated poses. The best pose's preshape seat is made to fail."""
    setup = HandSetup(
        load_hand(pincer), None, preshape=PINCER_PRESHAPE, approach="auto", ik_solver="daqp"
    )
    problem = hand_problem(setup, Sphere(0.03, center=(0.01, -0.02, 0.005)))
    seat = HandSetup.seat
    calls = []

    def failing_first(self, q, points, surface, free=None, max_iterations=300):
        out = seat(self, q, points, surface, free, max_iterations)
        calls.append(self.preshape == setup.preshape)
        if len(calls) == 1:  # the best-scored pose, from its preshape
            return replace(out, converged=False)
        return out

    monkeypatch.setattr(HandSetup, "seat", failing_first)
    search = approach_search(problem, count=2, settings=ApproachSettings(workspace="last"))
    starts = [c.start for c in search.chosen]
    assert starts == ["preshape", "preshape", "workspace"]
    assert search.workspace_seats == 1
    # every preshape seat ran before the workspace start's seat
    assert calls[:3] == [True, True, True] and calls[-1] is False
    assert np.array_equal(search.chosen[2].ray, search.candidates[0].ray)
