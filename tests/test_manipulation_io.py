"""The user-facing side of a manipulation (paper section 4): the task file's
``[motion]``, ``dexqp manipulate`` (exit 0 / 1 / 2, its summary), the JSON
``dexqp.manipulation/1`` read back and checked, the M-space figure and the animation.

The engine (:func:`dexqp.manipulation.manipulate`) is replaced here by a hand-made
sequence: the Utah/MIT hand of examples/tasks/utah_mit_rotate_sphere_point_contact.toml at its given
palm pose, its fingertips projected onto the sphere, the sphere turned about z by
``Motion.pose`` in four moves, with one finger gait (lift, relocate, place) between.
"""

from __future__ import annotations

import json
import re
from dataclasses import replace

import numpy as np
import pytest
from conftest import SPHERE_TASK, TASKS, cli, strict_json, write_task

import dexqp.manipulation as manipulation
from dexqp.errors import InputError
from dexqp.io.manipulate_cli import event_counts, reached_motion, rotation_about
from dexqp.io.manipulation_file import read_manipulation, result_from_dict
from dexqp.io.motion_file import load_manipulation, motion_from_table, task_and_motion
from dexqp.io.output import json_text, write_json_atomic
from dexqp.manipulation.motion import Motion, MSpaceWeights
from dexqp.manipulation.result import (
    ContactState,
    ManipulationEvent,
    ManipulationResult,
    ManipulationState,
    MSpacePoint,
    ObjectPose,
)

ROTATE = TASKS / "utah_mit_rotate_sphere_point_contact.toml"
#: the rotate-sphere task without its [motion] (a test appends its own)
#: the rotate-sphere task without its [motion]; its hand description's path made absolute
#: (the copies lie in tmp_path)
BASE = (
    ROTATE.read_text(encoding="utf-8")
    .split("\n# The commanded motion")[0]
    .replace(
        '"../hands/utah_mit_point_contact.toml"',
        '"' + (ROTATE.parent.parent / "hands" / "utah_mit_point_contact.toml").as_posix() + '"',
    )
)


def motion_task(tmp_path, motion: str, name="task.toml"):
    """The rotate-sphere task with ``motion`` (TOML lines) as its [motion]."""
    return write_task(tmp_path, BASE + "\n[motion]\n" + motion + "\n", name)


# -- [motion] ---------------------------------------------------------------------------------


def test_the_example_reads_as_a_quarter_turn_about_z():
    problem, motion, weights = load_manipulation(ROTATE)
    assert problem.hand is not None and problem.name == "utah_mit_rotate_sphere_point_contact"
    assert motion.rotation_axis == (0.0, 0.0, 1.0) and motion.rotation_angle_deg == 90.0
    assert motion.steps() == 18  # 90 / 5
    assert (weights.A, weights.B, weights.C) == (1.0, 1.0, 1.0)
    # the grasp problem is the grasp example's but for the passive hold of the full grips
    # (task.hold); the lifted ones keep motion.lift_hold; the [motion] adds nothing to it
    from dexqp.io.taskfile import load_task

    grasp = load_task(TASKS / "utah_mit_sphere.toml")
    assert problem.task.hold == 0.8 and motion.lift_hold == 0.4
    assert replace(problem.task, hold=grasp.task.hold) == grasp.task
    assert problem.contact == grasp.contact
    assert [s.name for s in problem.sites] == [s.name for s in grasp.sites]


def test_defaults_are_motions_and_keys_are_normalised(tmp_path):
    path = motion_task(tmp_path, "rotation_axis = [0, 0, 2]\nrotation_angle_deg = -30")
    _, motion, weights = load_manipulation(path)
    assert motion == Motion(rotation_axis=(0.0, 0.0, 1.0), rotation_angle_deg=-30.0)
    assert weights == MSpaceWeights()
    assert motion.rotation_axis == (0.0, 0.0, 1.0)  # normalised


BAD_MOTIONS = [
    ("rotation_angle_deg = 90\nstep_deg = 0", "motion.step_deg"),
    ("rotation_angle_deg = 90\nstep_deg = 91", "motion.step_deg"),
    ("translation = [0, 0, 0.01]\nstep_m = -1", "motion.step_m"),
    ("rotation_angle_deg = 90\nrotation_axis = [0, 0, 0]", "motion.rotation_axis"),
    ("rotation_angle_deg = 90\nrotation_axis = [1, 0]", "motion.rotation_axis"),
    ('rotation_angle_deg = "ninety"', "motion.rotation_angle_deg"),
    ("rotation_angle_deg = 1e9", "motion.rotation_angle_deg"),
    ("rotation_angle_deg = nan", "motion.rotation_angle_deg"),
    ("translation = [0, 0, 1e9]", "motion.translation[2]"),
    ("translation = 0.01", "motion.translation"),
    ("rotation_angle_deg = 90\nwrench = [0, 0, 1]", "motion.wrench"),
    ("rotation_angle_deg = 90\nwrench = [0, 0, 1, 0, 0, true]", "motion.wrench[5]"),
    ("rotation_angle_deg = 90\nmin_manipulability = 1.5", "motion.min_manipulability"),
    ("rotation_angle_deg = 90\nmin_joint_margin = -0.1", "motion.min_joint_margin"),
    ("rotation_angle_deg = 90\nlift_hold = -0.1", "motion.lift_hold"),
    ('rotation_angle_deg = 90\nlift_hold = "auto"', "motion.lift_hold"),
    ("rotation_angle_deg = 90\nlift_hold = true", "motion.lift_hold"),
    ("rotation_angle_deg = 90\nlift_hold = inf", "motion.lift_hold"),
    ("rotation_angle_deg = 90\nlift_hold = 2e6", "motion.lift_hold"),
    ("rotation_angle_deg = 90\nmax_events = 0", "motion.max_events"),
    ("rotation_angle_deg = 90\nmax_events = 2.5", "motion.max_events"),
    ("rotation_angle_deg = 90\nmax_events = 100000000000000000000000", "motion.max_events"),
    ("rotation_angle_deg = 90\ntolerance_deg = 0", "motion.tolerance_deg"),
    ("rotation_angle_deg = 90\ntolerance_m = 2", "motion.tolerance_m"),
    ("rotation_angle_deg = 90\nspin = 3", "motion.spin"),
    ("rotation_angle_deg = 90\ngrasp_candidates = -1", "motion.grasp_candidates"),
    ("rotation_angle_deg = 90\ngrasp_candidates = 65", "motion.grasp_candidates"),
    ("rotation_angle_deg = 90\ngrasp_candidates = 2.5", "motion.grasp_candidates"),
    ("rotation_angle_deg = 90\ngrasp_lookahead = -3", "motion.grasp_lookahead"),
    ('rotation_angle_deg = 90\ngrasp_velocities = "fast"', "motion.grasp_velocities"),
    ("rotation_angle_deg = 90\ngrasp_velocities = [1]", "motion.grasp_velocities"),
    ("rotation_angle_deg = 90\nweights = 3", "motion.weights"),
    ("rotation_angle_deg = 90\n[motion.weights]\nA = -1", "motion.weights.A"),
    ("rotation_angle_deg = 90\n[motion.weights]\nD = 1", "motion.weights.D"),
    ("rotation_angle_deg = 90\n[motion.weights]\nA = 0\nB = 0\nC = 0", "motion.weights"),
    ("rotation_angle_deg = 0", "motion"),
]


@pytest.mark.parametrize("text,key", BAD_MOTIONS, ids=[k for _, k in BAD_MOTIONS])
def test_each_bad_motion_key_gives_one_line_naming_file_and_key(tmp_path, text, key):
    path = motion_task(tmp_path, text)
    with pytest.raises(InputError) as exc:
        load_manipulation(path)
    message = str(exc.value)
    assert exc.value.key == key, message
    assert message.startswith(f"{path}: {key}: expected ") and "\n" not in message


@pytest.mark.parametrize("command", ["manipulate", "check", "solve"])
def test_a_bad_motion_exits_2_from_every_command(tmp_path, command):
    path = motion_task(tmp_path, "rotation_angle_deg = 90\nstep_deg = 0")
    status, out, err = cli(command, path)
    assert status == 2 and out == "", (status, out, err)
    assert err.count("\n") == 1 and err.startswith(f"dexqp: error: {path}: motion.step_deg: ")


def test_motion_needs_a_hand(tmp_path):
    path = write_task(tmp_path, SPHERE_TASK + "\n[motion]\nrotation_angle_deg = 90\n")
    from dexqp.io.taskfile import load_task

    for load in (load_task, load_manipulation):
        with pytest.raises(InputError, match=r"task.toml: motion: expected a \[hand\]"):
            load(path)
    status, out, err = cli("check", path)
    assert status == 2 and "[hand]" in err and err.count("\n") == 1
    with pytest.raises(InputError, match=r"motion: expected a \[hand\]"):
        motion_from_table({"motion": {"rotation_angle_deg": 90}})


def test_manipulate_needs_a_motion(tmp_path):
    path = write_task(tmp_path, BASE)
    with pytest.raises(InputError, match=r"task.toml: motion: expected a \[motion\] table"):
        load_manipulation(path)
    problem, motion, weights = task_and_motion(path)
    assert motion is None and weights is None and problem.hand is not None
    status, out, err = cli("manipulate", path)
    assert status == 2 and "[motion]" in err and err.count("\n") == 1


def test_check_checks_the_motion_and_says_who_carries_it_out(tmp_path):
    status, out, err = cli("check", ROTATE)
    assert status == 0, err
    assert out.splitlines()[0].endswith(": valid")
    assert "  motion: rotate 90 deg about [0, 0, 1] in at least 18 steps" in out
    assert out.rstrip().endswith("this command plans the grasp only")
    assert "`dexqp manipulate`" in out


def test_solve_plans_the_grasp_of_a_motion_task_and_says_so(tmp_path):
    """The rotate-sphere task from its given palm pose, two steps: solve runs (0 or 1),
    writes dexqp.result/1, and its last line names dexqp manipulate."""
    text = BASE.replace('approach = "auto"', 'approach = "given"').replace(
        "[planner]\n", '[planner]\nmax_iterations = 2\nguidance = "off"\n'
    )
    path = write_task(tmp_path, text + "\n[motion]\nrotation_angle_deg = 90\n")
    out_json = tmp_path / "r.json"
    status, out, err = cli("solve", path, "--json", out_json)
    assert status in (0, 1), err
    assert strict_json(out_json.read_text())["schema"] == "dexqp.result/1"
    assert out.rstrip().splitlines()[-1].strip().startswith("[motion] is carried out by")


# -- a hand-made manipulation -----------------------------------------------------------------


def hand_made(status="reached", angle=90.0):
    """A small sequence on the rotate-sphere task (module docstring): state 0, move,
    move, lift index, relocate index, place index, move, move."""
    problem, motion, weights = load_manipulation(ROTATE)
    motion = replace(motion, rotation_angle_deg=angle)
    setup = problem.hand
    q0 = setup.approach_configuration()
    joints = dict(zip(setup.hand.joint_names, map(float, q0[7:])))
    tips = setup.fingertips(q0)
    points = {f: problem.surface.locate(t) for f, t in zip(setup.fingers, tips)}
    c = problem.center
    plan = [  # (rule, kind, finger, progress s)
        (2, "move", None, 0.25),
        (2, "move", None, 0.5),
        (1, "lift", "index", 0.5),
        (1, "relocate", "index", 0.5),
        (1, "place", "index", 0.5),
        (2, "move", None, 0.75),
        (2, "move", None, 1.0 if status == "reached" else 0.8),
    ]

    def state(i, s, lifted=None, moved=False):
        R, p = motion.pose(s, c)
        contacts, fingertips = [], {}
        for f, sp in points.items():
            if moved and f == "index":  # relocated: a quarter of the way round
                sp = problem.surface.locate(
                    np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]) @ sp.position
                )
            x = R @ sp.position + p
            if f == lifted:
                fingertips[f] = x + 0.01 * (R @ sp.normal)
            else:
                fingertips[f] = x
                contacts.append(ContactState(f, sp.position, sp.normal, sp.tangents))
        xi, pi, zeta = 0.8 - 0.1 * (lifted is not None), 0.6 - 0.3 * s + 0.2 * moved, s
        return ManipulationState(
            index=i,
            progress=s,
            object=ObjectPose.from_matrix(R, p),
            contacts=tuple(contacts),
            q=joints,
            palm_position=np.asarray(setup.palm_position, dtype=float),
            palm_quaternion_xyzw=np.asarray(setup.palm_quaternion_xyzw, dtype=float),
            m_space=MSpacePoint(xi, pi, zeta, weights.score(xi, pi, zeta)),
            fingertips=fingertips,
        )

    states, events = [state(0, 0.0)], []
    lifted, moved = None, False
    for i, (rule, kind, finger, s) in enumerate(plan, start=1):
        if kind == "lift":
            lifted = finger
        if kind == "relocate":
            moved = True
        if kind == "place":
            lifted = None
        states.append(state(i, s, lifted, moved))
        events.append(ManipulationEvent(i - 1, rule, kind, finger, i, f"{kind} {i}"))
    result = ManipulationResult(
        status=status,
        motion=motion,
        weights=weights,
        model={
            "friction": problem.contact.friction,
            "cone_edges": problem.contact.cone_edges,
            "torque_scale": problem.rho,
            "center_of_mass": c,
        },
        task={"positive": problem.task.t_plus, "negative": problem.task.t_minus},
        events=tuple(events),
        states=tuple(states),
        relax="task.robustness 1.2 -> 0.9 N" if status == "relax_task" else None,
        message=f"hand-made: {status}",
        timing={"grasp": 0.5, "rules": 1.0, "total": 1.5},
    )
    return problem, result


@pytest.fixture(scope="module")
def made():
    return hand_made()


def test_the_twist_of_a_quaternion_is_its_rotation_about_the_axis():
    from scipy.spatial.transform import Rotation

    for deg in (-170.0, -30.0, 0.0, 45.0, 90.0, 179.0):
        q = Rotation.from_rotvec(np.deg2rad(deg) * np.array([0, 0, 1.0])).as_quat()
        assert rotation_about(q, (0, 0, 1)) == pytest.approx(deg, abs=1e-9)
        assert rotation_about(-q, (0, 0, 1)) == pytest.approx(deg, abs=1e-9)  # same rotation
    q = Rotation.from_rotvec(np.deg2rad(40.0) * np.array([1.0, 0, 0])).as_quat()
    assert rotation_about(q, (0, 0, 1)) == pytest.approx(0.0, abs=1e-12)


def test_reached_motion_reads_the_final_pose(made):
    _, result = made
    rot, along = reached_motion(result)
    assert rot == pytest.approx(90.0, abs=1e-9)
    assert along == 0.0
    # a translation: the centre of mass's displacement along it
    m = Motion(translation=(0.0, 0.02, 0.0), rotation_angle_deg=30.0)
    c = np.array([0.001, 0.002, -0.003])
    R, p = m.pose(0.5, c)
    final = replace(result.states[-1], object=ObjectPose.from_matrix(R, p), progress=0.5)
    r2 = replace(
        result,
        motion=m,
        states=(*result.states[:-1], final),
        model={**result.model, "center_of_mass": c},
    )
    rot, along = reached_motion(r2)
    assert rot == pytest.approx(15.0, abs=1e-9) and along == pytest.approx(0.01, abs=1e-12)


def test_a_result_round_trips_through_its_json(made, tmp_path):
    _, result = made
    out = tmp_path / "m.json"
    write_json_atomic(out, result.to_dict())
    data = strict_json(out.read_text())
    assert data["schema"] == "dexqp.manipulation/1" and data["status"] == "reached"
    assert [e["kind"] for e in data["events"]] == [
        "move",
        "move",
        "lift",
        "relocate",
        "place",
        "move",
        "move",
    ]
    assert data["states"][3]["contacts"] and "index" not in {
        c["site"] for c in data["states"][3]["contacts"]
    }
    assert set(data["states"][0]["hand"]["q"]) == set(made[0].hand.hand.joint_names)
    back = read_manipulation(out)
    assert json_text(back.to_dict()) == json_text(result.to_dict())
    assert back.gaits() == result.gaits() == 1
    assert back.motion == result.motion and back.weights == result.weights


def test_a_file_without_the_clearance_setting_reads_as_kept(made):
    """motion.clearance came after dexqp.manipulation/1's first files: a file without it
    reads with the default (kept); one with it keeps its value, and a non-boolean is one
    line naming the key."""
    data = _document(made)
    assert data["settings"]["clearance"] is made[1].motion.clearance
    for value in (True, False):
        data["settings"]["clearance"] = value
        assert result_from_dict(data).motion.clearance is value
    del data["settings"]["clearance"]
    assert result_from_dict(data).motion.clearance is True
    data["settings"]["clearance"] = "no"
    with pytest.raises(InputError, match="motion.clearance"):
        result_from_dict(data)


def test_a_file_without_the_lift_hold_reads_with_the_default(made):
    """motion.lift_hold came after dexqp.manipulation/1's first files: a file without it
    reads with the Motion default; one with it keeps its value."""
    data = _document(made)
    assert data["settings"]["lift_hold"] == made[1].motion.lift_hold
    data["settings"]["lift_hold"] = 0.3
    assert result_from_dict(data).motion.lift_hold == 0.3
    del data["settings"]["lift_hold"]
    default = manipulation.Motion.__dataclass_fields__["lift_hold"].default
    assert result_from_dict(data).motion.lift_hold == default
    data["settings"]["lift_hold"] = -1
    with pytest.raises(InputError, match="motion.lift_hold"):
        result_from_dict(data)


def _document(made):
    return json.loads(json_text(made[1].to_dict()))


BAD_DOCUMENTS = [
    (lambda d: d.update(schema="dexqp.result/1"), "schema"),
    (lambda d: d.update(status="done"), "status"),
    (lambda d: d["events"][0].update(kind="jump"), "events[0].kind"),
    (lambda d: d["events"][0].update(rule=1), "events[0].rule"),
    (lambda d: d["events"][2].update(rule=2), "events[2].rule"),
    (lambda d: d["events"][2].update(finger=None), "events[2].finger"),
    (lambda d: d["events"][1].update(state=99), "events[1].state"),
    (lambda d: d["events"][1].update(index=5), "events[1].index"),
    (lambda d: d["states"][2].update(index=0), "states[2].index"),
    (lambda d: d["states"][2].update(progress=1.5), "states[2].progress"),
    (
        lambda d: d["states"][1]["object"].update(quaternion_xyzw=[0, 0, 0, 2]),
        "states[1].object.quaternion_xyzw",
    ),
    (
        lambda d: d["states"][1]["contacts"][0].update(normal=[0, 0, 2]),
        "states[1].contacts[0].normal",
    ),
    (
        lambda d: d["states"][1]["contacts"][0]["tangents"].__setitem__(
            0, d["states"][1]["contacts"][0]["normal"]
        ),
        "states[1].contacts[0].tangents[0]",
    ),
    (
        lambda d: d["states"][1]["hand"]["q"].update(index_flex1="bent"),
        "states[1].hand.q.index_flex1",
    ),
    (lambda d: d["states"][1]["m_space"].update(pi=-0.1), "states[1].m_space.pi"),
    (lambda d: d["states"][1].pop("m_space"), "states[1].m_space"),
    (lambda d: d.update(states=[]), "states"),
    (lambda d: d.update(status="relax_task", relax=None), "relax"),
    (lambda d: d["goal"].update(rotation_axis=[0, 0]), "goal.rotation_axis"),
    (lambda d: d["settings"].update(step_deg=0), "motion.step_deg"),
]


@pytest.mark.parametrize("mutate,key", BAD_DOCUMENTS, ids=[k for _, k in BAD_DOCUMENTS])
def test_a_broken_document_names_its_key(made, mutate, key):
    data = _document(made)
    mutate(data)
    with pytest.raises(InputError) as exc:
        result_from_dict(data, "m.json")
    assert exc.value.key == key and str(exc.value).startswith(f"m.json: {key}: ")


def test_event_counts_by_rule_and_kind(made):
    counts = event_counts(made[1])
    assert counts == {(2, "move"): 4, (1, "lift"): 1, (1, "relocate"): 1, (1, "place"): 1}


# -- figures ----------------------------------------------------------------------------------


def test_the_m_space_figure_is_written(made, tmp_path):
    pytest.importorskip("matplotlib")
    from PIL import Image

    from dexqp.io.manipulation_plot import m_space_path, plot_m_space

    out = tmp_path / "m.png"
    plot_m_space(made[1], out, title="t")
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size == (1200, 520)
        assert len(set(np.asarray(im.convert("L")).reshape(-1).tolist())) > 50  # not blank
    path = m_space_path(made[1])
    assert path.shape == (8, 4)
    np.testing.assert_allclose(path[:, 3], path[:, :3].sum(1))  # A = B = C = 1


def test_the_animation_has_a_frame_per_state_shown(made, tmp_path):
    """At most max_frames frames, first and last state among them (the CLI's test checks
    a frame per state)."""
    pytest.importorskip("matplotlib")
    from PIL import Image

    from dexqp.io.manipulation_plot import animate_manipulation, frame_states

    assert frame_states(8, 4) == [0, 2, 5, 7] and frame_states(5, 10) == [0, 1, 2, 3, 4]
    problem, result = made
    out = tmp_path / "m.gif"
    assert animate_manipulation(result, problem, out, max_frames=4) == 4
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 4 and im.size == (480, 480)
        frames = []
        for k in (0, 2):  # state 0, and state 5 (the sphere turned, index relocated)
            im.seek(k)
            frames.append(np.asarray(im.convert("L"), dtype=float))
    assert np.abs(frames[0] - frames[1]).mean() > 0.5


# -- dexqp manipulate -------------------------------------------------------------------------


@pytest.fixture
def fake_engine(monkeypatch):
    """``dexqp.manipulation.manipulate`` replaced by one returning a hand-made result of
    the status set by the test (``calls`` records its arguments)."""
    calls = []

    def install(status):
        problem, result = hand_made(status)

        def manipulate(problem, motion, weights=None, *, grasp=None, progress=None):
            calls.append((problem, motion, weights))
            if progress is not None:
                for e in result.events:
                    progress(e, result.states[e.state])
            return result

        monkeypatch.setattr(manipulation, "manipulate", manipulate, raising=False)
        return result

    install.calls = calls
    return install


def test_manipulate_reached_exits_0_and_writes_its_files(fake_engine, tmp_path):
    pytest.importorskip("matplotlib")
    fake_engine("reached")
    out, png, gif = tmp_path / "m.json", tmp_path / "m.png", tmp_path / "m.gif"
    status, stdout, err = cli(
        "manipulate", ROTATE, "--json", out, "--plot", png, "--animate", gif, "--progress"
    )
    assert status == 0, err
    problem, motion, weights = fake_engine.calls[0]
    assert motion.rotation_angle_deg == 90.0 and problem.hand is not None
    lines = stdout.splitlines()
    assert sum(line.startswith("  event ") for line in lines) == 7  # --progress
    assert "utah_mit_rotate_sphere_point_contact: reached after 7 events (1.5 s)" in stdout
    assert "rotation 90.00 of 90 deg about [0, 0, 1]" in stdout
    assert "events: rule 2 move 4, rule 1 lift 1, rule 1 relocate 1, rule 1 place 1" in stdout
    assert "gaits: 1 (fingers index)" in stdout and "relax" not in stdout
    assert read_manipulation(out).status == "reached"
    from PIL import Image

    with Image.open(png) as im:
        assert im.format == "PNG"
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 8  # one frame per state


@pytest.mark.parametrize("status", ["max_events", "relax_task"])
def test_manipulate_not_reached_exits_1(fake_engine, tmp_path, status):
    fake_engine(status)
    out = tmp_path / "m.json"
    code, stdout, err = cli("manipulate", ROTATE, "--json", out)
    assert code == 1, err
    assert f": {status} after 7 events" in stdout
    assert ("  relax: task.robustness 1.2 -> 0.9 N" in stdout) == (status == "relax_task")
    assert "rotation 72.00 of 90 deg" in stdout  # s = 0.8 of the turn
    assert strict_json(out.read_text())["status"] == status
    code, stdout, _ = cli("manipulate", ROTATE, "--quiet")
    assert (
        code == 1 and stdout == f"utah_mit_rotate_sphere_point_contact: {status} after 7 events\n"
    )


def test_manipulate_checks_its_outputs_before_anything(fake_engine, tmp_path):
    fake_engine("reached")
    cases = [
        (("--animate", tmp_path / "m.png"), "--animate: expected a file ending in .gif"),
        (("--animate", ROTATE), "--animate: expected a path other than the input"),
        (("--json", ROTATE), "--json: expected a path other than the input"),
        (("--plot", tmp_path / "m.xyz"), "--plot: expected a file ending in one of"),
        (("--json", tmp_path / "no" / "m.json"), "--json: expected a path in an existing"),
    ]
    for args, text in cases:
        status, out, err = cli("manipulate", ROTATE, *args)
        assert status == 2 and out == "" and text in err and err.count("\n") == 1, err
    assert not fake_engine.calls


def test_manipulate_validate_reports_every_gait_state(fake_engine):
    """--validate: one line per gait state (before, lifted, after each gait; the first and
    last states when no gait's) with its link clearance, the directions held and the rest
    offset, then the counts per role; a mode that is not one exits 2 before anything runs."""
    pytest.importorskip("mujoco")
    from dexqp.manipulation.simulation import gait_states

    result = fake_engine("reached")
    status, stdout, err = cli("manipulate", ROTATE, "--validate", "fingertips")
    assert status == 0, err
    rows = [
        line.split()
        for line in stdout.splitlines()
        if line.startswith("    state ") and " gait " in line
    ]
    expected = gait_states(result)
    assert [(int(r[1]), r[2]) for r in rows] == [(i, role) for role, _, i in expected]
    # the directions held after the mode's name, then the verdict and the rest offset
    assert all(re.fullmatch(r"[0-6]/6", r[r.index("fingertips") + 1]) for r in rows)
    assert all(re.search(r"\(rest offset \d+\.\d\d mm\)$", line) for line in (
        x for x in stdout.splitlines() if x.startswith("    state ") and " gait " in x
    ))  # fmt: skip
    assert "  held (fingertips): " in stdout
    calls = len(fake_engine.calls)
    status, _, err = cli("manipulate", ROTATE, "--validate", "squeeze")
    assert status == 2 and "--validate" in err and len(fake_engine.calls) == calls


def test_manipulate_validate_squeezes_with_the_grip(fake_engine, monkeypatch):
    """--grip N reaches every gait state's validation (dexqp validate's largest squeeze
    force) and is printed; a grip that is not a finite force > 0 exits 2 before anything
    is planned."""
    pytest.importorskip("mujoco")
    import dexqp.validation as validation
    from dexqp.manipulation.simulation import gait_states

    seen = []
    real = validation.validate

    def recording(result, mode=None, grip=validation.DEFAULT_GRIP, **kw):
        seen.append(grip)
        return real(result, mode=mode, grip=grip, **kw)

    monkeypatch.setattr(validation, "validate", recording)
    result = fake_engine("reached")
    status, stdout, err = cli("manipulate", ROTATE, "--validate", "fingertips", "--grip", "4.5")
    assert status == 0, err
    assert seen == [4.5] * len(gait_states(result))
    assert "squeezed with 4.5 N" in stdout
    calls = len(fake_engine.calls)
    for bad in ("0", "-1", "nan", "inf"):
        status, out, err = cli("manipulate", ROTATE, "--validate", "hand", "--grip", bad)
        assert status == 2 and out == "" and "--grip" in err and err.count("\n") == 1, err
    assert len(fake_engine.calls) == calls


def test_manipulate_end_to_end(tmp_path):
    """The real engine on the rotate-sphere task cut to a 10-degree turn (two rule-2
    steps, without the clearance as the example): exit 0 exactly when reached, the JSON
    read back and checked, the final pose turned by s theta about z (its quaternion's
    twist), as the summary says."""
    motion = "rotation_axis = [0, 0, 1]\nrotation_angle_deg = 10.0\nclearance = false"
    path = motion_task(tmp_path, motion)
    out, gif = tmp_path / "m.json", tmp_path / "m.gif"
    status, stdout, err = cli("manipulate", path, "--json", out, "--animate", gif)
    assert status in (0, 1), err
    result = read_manipulation(out)
    assert (status == 0) == (result.status == "reached")
    final = result.states[-1]
    rot, _ = reached_motion(result)
    assert rot == pytest.approx(10.0 * final.progress, abs=1e-6)
    assert f"rotation {rot:.2f} of 10 deg" in stdout
    if result.reached:
        assert abs(rot - 10.0) <= result.motion.tolerance_deg + 1e-6
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == len(result.states)


# -- the documents ----------------------------------------------------------------------------


def test_every_json_key_is_documented(made):
    """Each key dexqp.manipulation/1 writes (top level, events, states and their parts)
    is named in docs/definitions.md's section, and each [motion] key in
    docs/taskfile.md's."""
    from conftest import ROOT

    from dexqp.io.motion_file import MOTION_KEYS, WEIGHT_KEYS

    text = (ROOT / "docs" / "definitions.md").read_text()
    section = text.split("## Manipulation JSON: dexqp.manipulation/1")[1].split("\n## ")[0]
    data = made[1].to_dict()
    state = data["states"][0]
    keys = {*data, *data["goal"], *data["settings"], *data["model"], *data["events"][0]}
    keys |= {*state, *state["object"], *state["contacts"][0], *state["hand"]}
    keys |= {*state["hand"]["palm"], *state["m_space"]}
    missing = sorted(k for k in keys if not re.search(rf"(?<![\w.]){re.escape(k)}(?!\w)", section))
    assert not missing, missing
    taskfile = (ROOT / "docs" / "taskfile.md").read_text().split("## `[motion]`")[1]
    for key in (*MOTION_KEYS, *WEIGHT_KEYS):
        assert f"| `{key}`" in taskfile, key
