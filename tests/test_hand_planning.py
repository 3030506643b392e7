"""Planning with a hand: the Utah/MIT examples, an independent forward-kinematics check,
joint limits along the history, the manipulability weight, a second hand, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import DATA, TASKS, THREE_FINGER, THREE_FINGER_URDF, example_task, run_python

from dexqp.io.cli import main
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import Planner, plan
from dexqp.planning.starts import project_starts
from dexqp.planning.state import evaluate
from dexqp.planning.step import build_step
from dexqp.planning.terms import TRACK_WEIGHT

EXAMPLES = ["utah_mit_sphere.toml", "utah_mit_mesh.toml"]


def independent_tips(urdf: str, joint_names, q_joints, palm_pos, palm_quat_xyzw, frames):
    """Fingertip positions from the URDF alone: a fresh Pinocchio model (fixed base), the
    palm placement applied by hand, the joints set by name; and each tip's pad, the
    collision sphere on the tip frame's link (its centre and radius, from the URDF's
    collision geometry)."""
    model = pin.buildModelFromUrdf(urdf)
    data = model.createData()
    geoms = pin.buildGeomFromUrdf(model, urdf, pin.GeometryType.COLLISION)
    q = pin.neutral(model)
    for name, value in zip(joint_names, q_joints):
        j = model.joints[model.getJointId(name)]
        q[j.idx_q] = value
    pin.framesForwardKinematics(model, data, q)
    x, y, z, w = palm_quat_xyzw
    R = pin.Quaternion(w, x, y, z).toRotationMatrix()
    pads = {}
    for f, frame in frames.items():
        joint = model.frames[model.getFrameId(frame)].parentJoint
        (sphere,) = [
            g
            for g in geoms.geometryObjects
            if g.parentJoint == joint and type(g.geometry).__name__ == "Sphere"
        ]
        centre = (data.oMi[joint] * sphere.placement).translation
        pads[f] = (R @ centre + np.asarray(palm_pos), float(sphere.geometry.radius))
    return (
        {
            f: R @ data.oMf[model.getFrameId(frame)].translation + np.asarray(palm_pos)
            for f, frame in frames.items()
        },
        model,
        pads,
    )


@pytest.fixture(scope="module", params=EXAMPLES)
def solved(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("hand") / "r.json"
    proc = run_python("-m", "dexqp.io.cli", "solve", TASKS / request.param, "--json", out)
    return request.param, proc, json.loads(out.read_text())


def test_example_converges_and_fingertips_reach_sites(solved):
    name, proc, r = solved
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert r["status"] == "converged"
    assert max(r["deficiency"]["positive"] + r["deficiency"]["negative"]) <= 1e-6
    hand = r["hand"]
    assert Path(hand["urdf"]).is_file()
    frames = {f: v["frame"] for f, v in hand["fingertips"].items()}
    tips, model, pads = independent_tips(
        hand["urdf"],
        hand["joint_names"],
        hand["q"],
        hand["palm"]["position"],
        hand["palm"]["quaternion_xyzw"],
        frames,
    )
    sites = {s["name"]: np.array(s["position"]) for s in r["sites"]}
    normals = {s["name"]: np.array(s["normal"]) for s in r["sites"]}
    assert set(sites) == set(tips)
    for f in sites:
        # the Utah/MIT pads roll: the pad is the distal link's end sphere (its collision
        # sphere), whose centre is one radius out along the site's normal, so the
        # sphere touches the site
        centre, radius = pads[f]
        assert radius == pytest.approx(0.01)
        assert np.linalg.norm(centre - (sites[f] + radius * normals[f])) < 1e-3, f
        np.testing.assert_allclose(hand["fingertips"][f]["position"], tips[f], atol=1e-9)
    # every joint within its limits (the URDF's, read independently)
    for jn, v in zip(hand["joint_names"], hand["q"]):
        j = model.joints[model.getJointId(jn)]
        lo, hi = model.lowerPositionLimit[j.idx_q], model.upperPositionLimit[j.idx_q]
        assert lo - 1e-9 <= v <= hi + 1e-9, jn
    # sites on the surface
    problem = example_task(name)
    for p in sites.values():
        assert problem.surface.distance(p[None])[0] < 1e-6
    assert r["manipulability"]["end"]["error"] < r["manipulability"]["start"]["error"]
    assert "manipulability error" in proc.stdout


def test_joint_limits_along_the_whole_history(solved):
    name, _, r = solved
    problem = example_task(name)
    hand = problem.hand.hand
    assert all("q" in h for h in r["history"])
    for h in r["history"]:
        theta = np.array(h["q"])[7:]
        assert np.all(theta >= hand.lower - 1e-9) and np.all(theta <= hand.upper + 1e-9)
        quat = np.array(h["q"])[3:7]
        assert abs(np.linalg.norm(quat) - 1) < 1e-9


def test_manipulability_weight_lowers_the_error():
    from dataclasses import replace

    # the clearance constraints off and the approach search's palm pose (the same for both:
    # its score does not use the weight): the weight alone decides (with the constraints
    # on, the pads' cone binds the polished fingers; from the example's given pose alone
    # the plan without the weight stalls, Fz+ deficient)
    problem = example_task("utah_mit_sphere.toml")
    problem = replace(problem, hand=replace(problem.hand, clearance=None))
    on = plan(problem)

    off = plan(replace(problem, hand=replace(problem.hand, manipulability_weight=0.0)))
    assert on.converged and off.converged
    assert on.manipulability["start"]["error"] == off.manipulability["start"]["error"]
    assert np.all(off.deficiency <= 1e-6) and np.all(on.deficiency <= 1e-6)
    assert on.manipulability["end"]["error"] < 0.8 * off.manipulability["end"]["error"]


def test_hand_terms_match_finite_differences():
    """The hand's QP rows predict the change of the fingertip tracking error (the pad
    centres against the sites moved out by the pads' radius) and of the manipulability
    residual for a small joint step and a small site step."""
    problem = example_task("utah_mit_sphere.toml")
    planner = Planner(problem)
    pts = project_starts(problem)
    q = planner.initial_configuration(pts)
    setup = problem.hand
    assert planner.context.free.all()
    state = evaluate(planner.context, pts, q, planner.context.thresholds, 0.01, "start")
    qp = build_step(state)  # qp.hand_A: the hand's least-squares rows over z = [y ; u]
    rng = np.random.default_rng(0)
    nz = qp.hand_A.shape[1]
    eps = 1e-6
    z = rng.normal(size=nz)
    y, u = z[: 2 * len(pts)], z[2 * len(pts) :]
    dq = qp.hand_scale * u
    q1 = setup.hand.integrate(q, eps * dq)
    pts1 = [
        problem.surface.move(p, eps * planner.rho * y[2 * i : 2 * i + 2]) for i, p in enumerate(pts)
    ]
    q0 = setup.hand.integrate(q, -eps * dq)  # central differences: second order
    pts0 = [
        problem.surface.move(p, -eps * planner.rho * y[2 * i : 2 * i + 2])
        for i, p in enumerate(pts)
    ]

    def residual_vector(qq, pp):
        """|A z - b| rows recomputed from the state: tracking, manipulability, damping."""
        kin = setup.hand.kinematics(qq)
        s_t = np.sqrt(TRACK_WEIGHT) / planner.rho
        # the pad centres against the sites moved out by the pad radius (hand.md)
        radii = setup.hand.pad_radii
        rows = [
            s_t * (kin.centres[i] - p.position - radii[i] * p.normal)
            for i, p in zip(setup.rows, pp)
        ]
        hm = setup.manipulability(qq, pp, planner.mu)
        rows.append(np.sqrt(setup.manipulability_weight) * hm.r)
        return np.concatenate(rows)

    r0 = residual_vector(q0, pts0)
    r1 = residual_vector(q1, pts1)
    n_rows = qp.hand_A.shape[0] - qp.nv  # the last nv rows are the damping
    lin = qp.hand_A[:n_rows] @ (eps * z)
    np.testing.assert_allclose(
        (r1 - r0) / 2, lin, atol=1e-5 * eps * np.abs(lin).max() + 1e-12, rtol=1e-3
    )


def test_second_hand_plans_from_its_own_description(tmp_path):
    task = tmp_path / "three.toml"
    desc = THREE_FINGER.as_posix()
    task.write_text(f"""
name = "three_finger_sphere"
[object]
type = "sphere"
radius = 0.03
center = [0.0, 0.0, 0.0]
[task]
robustness = 0.3
[hand]
description = "{desc}"
palm_position = [0.0, 0.0, -0.1]
clearance = false  # the description's kinematics are under test, not its pads' geometry
[hand.preshape]
a_flex_inner = 0.5
a_flex_outer = 0.5
b_flex_inner = 0.5
b_flex_outer = 0.5
c_flex_inner = 0.5
c_flex_outer = 0.5
[planner]
max_start_distance = 1.0
""")
    problem = load_task(task)
    assert len(problem.sites) == len(problem.hand.hand.finger_names) == 3
    r = plan(problem)
    assert r.converged, r.message
    assert r.manipulability["end"]["error"] < r.manipulability["start"]["error"]
    tips = problem.hand.hand.fingertip_positions(r.q)
    for i, f in enumerate(problem.hand.fingers):
        assert (
            np.linalg.norm(tips[problem.hand.hand.finger_names.index(f)] - r.sites[i].position)
            < 1e-3
        )
    assert r.to_json()["hand"]["joint_names"] == list(problem.hand.hand.joint_names)


BAD_DESCRIPTIONS = {
    "unknown frame": ('urdf = "{urdf}"\n[fingers.a]\ntip_frame = "no_such_frame"\n', "tip_frame"),
    "missing urdf": ('urdf = "nothere.urdf"\n[fingers.a]\ntip_frame = "x"\n', "urdf"),
}


def solve_with_description(tmp_path, capsys, desc):
    """`dexqp solve` on a sphere task whose hand is the description ``desc``: asserts exit
    status 2 and returns the lines written to stderr."""
    task = tmp_path / "task.toml"
    task.write_text(f"""
[object]
type = "sphere"
radius = 0.03
[hand]
description = "{desc.as_posix()}"
palm_position = [0.0, 0.0, -0.08]
""")
    assert main(["solve", str(task)]) == 2
    return capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("label", sorted(BAD_DESCRIPTIONS))
def test_bad_hand_description_exits_2(tmp_path, capsys, label):
    text, key = BAD_DESCRIPTIONS[label]
    desc = tmp_path / "hand.toml"
    desc.write_text(text.format(urdf=THREE_FINGER_URDF.as_posix()))
    err = solve_with_description(tmp_path, capsys, desc)
    assert len(err) == 1 and key in err[0] and "Traceback" not in err[0]


def test_joint_in_two_fingers_exits_2(tmp_path, capsys):
    src = THREE_FINGER.read_text()
    import tomllib

    d = tomllib.loads(src)
    fingers = list(d["fingers"])
    joints = d["fingers"][fingers[0]].get("joints")
    if not joints:
        pytest.skip("the test hand's description lists no joints")
    d["fingers"][fingers[1]]["joints"] = list(d["fingers"][fingers[1]].get("joints", [])) + [
        joints[0]
    ]
    lines = [f'urdf = "{(DATA / d["urdf"]).as_posix()}"']
    for f, spec in d["fingers"].items():
        lines.append(f"[fingers.{f}]")
        lines.append(f'tip_frame = "{spec["tip_frame"]}"')
        if "joints" in spec:
            lines.append("joints = [" + ", ".join(f'"{j}"' for j in spec["joints"]) + "]")
    desc = tmp_path / "hand.toml"
    desc.write_text("\n".join(lines) + "\n")
    err = solve_with_description(tmp_path, capsys, desc)
    assert len(err) == 1 and "joints" in err[0]


def test_bad_hand_keys_exit_2(tmp_path, capsys):
    task = tmp_path / "task.toml"
    base = (
        '[object]\ntype = "sphere"\nradius = 0.035\n[hand]\npalm_position = [-0.09, 0.01, -0.07]\n'
    )
    for extra, key in (
        ("colour = 1\n", "hand.colour"),
        ("manipulability_weight = -1\n", "hand.manipulability_weight"),
        ("joint_margin = -0.1\n", "hand.joint_margin"),
        ('fingers = ["pinky"]\n', "hand.fingers"),
        ("[hand.preshape]\nno_joint = 0.1\n", "hand.preshape.no_joint"),
    ):
        task.write_text(base + extra)
        assert main(["solve", str(task)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and key in err[0], err


def test_unreachable_start_is_reported_not_crashed(tmp_path, capsys):
    """A palm fixed 30 cm from the sphere: the fingertips cannot reach their sites (with
    the palm free, the seating walks the palm in)."""
    task = tmp_path / "far.toml"
    text = (TASKS / "utah_mit_sphere.toml").read_text()
    text = text.replace(
        "palm_position = [-0.09, 0.01, -0.07]", "palm_position = [-0.4, 0.0, -0.07]"
    )
    text = text.replace("max_start_distance = 1.0", "max_start_distance = 20.0")
    text = text.replace('approach = "auto"', 'approach = "given"\npalm = "fixed"')
    task.write_text(text)
    assert main(["solve", str(task)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unreachable" in err[0] and " m away" in err[0]


def test_task_forces_rows_match_finite_differences():
    """A task force f adds phi = T^-1 J^T f to the residual; its rows of dr/dq against
    central differences through the hand's integrate."""
    from dexqp.hand.manipulability import FingerDemand, manipulability_residual

    problem = example_task("utah_mit_sphere.toml")
    hand = problem.hand.hand
    pts = project_starts(problem)
    q = Planner(problem).initial_configuration(pts)
    f_task = np.array([[0.0, 0.3, -0.2], [0.5, 0.0, 0.1]])  # [N]
    p = pts[0]
    demand = FingerDemand(p.normal, p.t1, p.t2, 0.5, task_forces=f_task)
    fin = hand.finger("index")
    idx = list(fin.joint_indices)

    def res(qq, dJ=None):
        return manipulability_residual(
            hand.finger_jacobian(qq, "index"),
            demand,
            dJ,
            hand.effort[idx],
            hand.velocity_limit[idx],
        )

    r0 = res(q, hand.finger_jacobian_derivative(q, "index"))
    m = fin.m
    rows = slice(3 * m, 5 * m)  # the two task-force blocks after the three contact ones
    J = hand.finger_jacobian(q, "index")
    np.testing.assert_allclose(r0.r[rows], (f_task @ (J / hand.effort[idx])).reshape(-1))
    h = 1e-6
    for i in range(hand.nv):
        e = np.zeros(hand.nv)
        e[i] = h
        fd = (res(hand.integrate(q, e)).r - res(hand.integrate(q, -e)).r) / (2 * h)
        np.testing.assert_allclose(fd[rows], r0.dr_dq[rows, i], atol=1e-6)
    assert r0.task_force_utilisation.shape == (2,)


def test_task_forces_in_a_task_file(tmp_path):
    text = (TASKS / "utah_mit_sphere.toml").read_text()
    task = tmp_path / "t.toml"
    task.write_text(text + "\n[hand.task_forces]\nthumb = [[0.0, 0.0, 0.5]]\n")
    problem = load_task(task)
    assert problem.hand.task_forces["thumb"].shape == (1, 3)
    r = plan(problem, analyse=False)
    assert r.converged
    end = r.manipulability["end"]["fingers"]["thumb"]
    assert len(end["task_force_utilisation"]) == 1
    task.write_text(text + '\n[hand.task_forces]\nthumb = "pull"\n')
    assert main(["solve", str(task)]) == 2


def test_unknown_ik_solver_is_found_when_planning_starts(tmp_path, capsys):
    """Loading keeps the name; `dexqp check` reports it as one line under hand.ik_solver."""
    text = (TASKS / "utah_mit_sphere.toml").read_text()
    text = text.replace("[hand]\n", '[hand]\nik_solver = "nosuch"\n', 1)
    task = tmp_path / "ik.toml"
    task.write_text(text)
    assert load_task(task).hand.ik_solver == "nosuch"
    assert main(["check", str(task)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"dexqp: error: {task}: hand.ik_solver: expected")
