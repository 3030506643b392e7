"""The hand model: the Utah/MIT URDF, hand descriptions, kinematics and Jacobians."""

from __future__ import annotations

import math
import runpy
import warnings
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from conftest import ROOT, THREE_FINGER_URDF, random_configuration

from dexqp.errors import InputError
from dexqp.hand.model import HandDescription, load_hand

URDF = ROOT / "robots" / "utah_mit_urdf" / "utah_mit_hand.urdf"
SHIPPED = ROOT / "dexqp" / "data" / "hands" / "utah_mit_hand.urdf"

DIGITS = ("index", "middle", "ring", "thumb")


# ------------------------------------------------------------------ the URDF file


def test_shipped_urdf_is_identical_to_robots_copy():
    assert SHIPPED.read_bytes() == URDF.read_bytes()


def test_generator_reproduces_the_urdf():
    gen = runpy.run_path(str(URDF.with_name("generate_urdf.py")))
    assert gen["urdf_text"]() == URDF.read_text()


@pytest.mark.parametrize("path", [URDF, THREE_FINGER_URDF])
def test_urdf_loads_in_pinocchio_without_warnings(path, capfd):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = pin.buildModelFromUrdf(str(path))
        ff = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
        collision = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.COLLISION)
        visual = pin.buildGeomFromUrdf(ff, str(path), pin.GeometryType.VISUAL)
    out, err = capfd.readouterr()
    assert caught == []
    assert out == "" and err == ""
    assert ff.nq == model.nq + 7
    assert collision.ngeoms > 0
    if path == URDF:
        assert visual.ngeoms == collision.ngeoms
        # palm box + 16 phalanx cylinders + 4 fingertip spheres
        assert collision.ngeoms == 1 + 16 + 4


def test_urdf_structure_limits_and_inertials():
    root = ET.parse(URDF).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {lk.get("name"): lk for lk in root.findall("link")}
    revolute = [j for j in joints.values() if j.get("type") == "revolute"]
    assert len(revolute) == 16
    for digit in DIGITS:
        names = [f"{digit}_abduction", f"{digit}_flex1", f"{digit}_flex2", f"{digit}_flex3"]
        axes = [tuple(float(x) for x in joints[n].find("axis").get("xyz").split()) for n in names]
        assert axes[0] == (0.0, 0.0, 1.0)  # abduction about the digit's z
        assert all(a == (0.0, -1.0, 0.0) for a in axes[1:])  # flexion about -y
        tip = joints[f"{digit}_tip_joint"]
        assert tip.get("type") == "fixed"
        assert tip.find("child").get("link") == f"{digit}_tip"
    for j in revolute:
        lim = j.find("limit")
        lo, hi = float(lim.get("lower")), float(lim.get("upper"))
        assert lo < hi
        assert float(lim.get("effort")) > 0 and float(lim.get("velocity")) > 0
    # every link with geometry has the inertia of its (solid) collision shape
    for name, link in links.items():
        coll = link.findall("collision")
        if not coll:
            assert link.find("inertial") is None, name  # fingertip frames are massless
            continue
        inertial = link.find("inertial")
        mass = float(inertial.find("mass").get("value"))
        inertia = inertial.find("inertia")
        diag = np.array([float(inertia.get(k)) for k in ("ixx", "iyy", "izz")])
        offdiag = [float(inertia.get(k)) for k in ("ixy", "ixz", "iyz")]
        assert mass > 0 and offdiag == [0.0, 0.0, 0.0]
        geom = coll[0].find("geometry")
        if geom.find("box") is not None:
            a, b, c = (float(x) for x in geom.find("box").get("size").split())
            expect = mass / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
            density = mass / (a * b * c)
        else:
            cyl = geom.find("cylinder")
            r, L = float(cyl.get("radius")), float(cyl.get("length"))
            expect = np.array([mass * r * r / 2, *(2 * [mass * (3 * r * r + L * L) / 12])])
            density = mass / (math.pi * r * r * L)
        np.testing.assert_allclose(diag, expect, rtol=1e-6, err_msg=name)
        assert density == pytest.approx(1350.0, rel=1e-6)


# ------------------------------------------------------------------ the model


def test_utah_mit_model_layout(hand):
    assert hand.finger_names == DIGITS
    assert hand.m == 16 and hand.nq == 23 and hand.nv == 22
    assert hand.model.joints[1].shortname() == "JointModelFreeFlyer"
    assert hand.joint_names[:4] == ("index_abduction", "index_flex1", "index_flex2", "index_flex3")
    for i, f in enumerate(hand.fingers):
        assert f.tip_frame == f"{f.name}_tip"
        assert f.v_indices == tuple(range(6 + 4 * i, 10 + 4 * i))
        assert f.q_indices == tuple(range(7 + 4 * i, 11 + 4 * i))
    np.testing.assert_allclose(hand.effort[:4], [0.8, 1.2, 0.8, 0.4])
    np.testing.assert_allclose(hand.lower[:4], [-0.35, -0.26, 0.0, 0.0])
    np.testing.assert_allclose(hand.upper[:4], [0.35, 1.57, 1.75, 1.57])
    assert np.all(hand.velocity_limit == 10.0)


def test_frame_conventions(hand):
    """Fingers point along palm +x; positive flexion moves the tip to +z; abduction to +y."""
    q = hand.neutral()
    tips = hand.fingertip_positions(q)
    # 0.05 + 0.01 + 0.05 + 0.035 + 0.03 to the end sphere's centre, then 0.01 along the
    # pad normal (1, 0, 1)/sqrt(2)
    np.testing.assert_allclose(tips[:3, 0], 0.175 + 0.01 / math.sqrt(2))
    np.testing.assert_allclose(tips[:3, 1], [-0.03, 0.0, 0.03])
    np.testing.assert_allclose(tips[:3, 2], 0.01 / math.sqrt(2))  # on the end sphere
    for joint, axis in (("index_flex1", 2), ("index_flex3", 2), ("index_abduction", 1)):
        bent = hand.configuration(joints={joint: 0.2})
        assert hand.fingertip_position(bent, "index")[axis] > tips[0, axis] + 1e-3
    # the thumb rises out of the palmar face and flexes towards the fingers (+x)
    assert tips[3, 2] > 0.05
    bent = hand.configuration(joints={"thumb_flex1": 0.3})
    assert hand.fingertip_position(bent, "thumb")[0] > tips[3, 0] + 1e-3


def test_palm_pose_places_the_root_link(hand):
    rng = np.random.default_rng(0)
    q = random_configuration(hand, rng)
    pose = hand.palm_pose(q)
    np.testing.assert_allclose(pose.position, q[:3])
    np.testing.assert_allclose(np.abs(pose.quaternion_xyzw @ q[3:7]), 1.0, atol=1e-12)
    # fingertips move rigidly with the palm
    local = hand.fingertip_positions(hand.configuration(joints=hand.joints(q)))
    np.testing.assert_allclose(
        hand.fingertip_positions(q), local @ pose.rotation.T + pose.position, atol=1e-12
    )


def test_integrate_and_difference_round_trip(hand):
    rng = np.random.default_rng(1)
    q = random_configuration(hand, rng)
    dq = rng.normal(scale=0.1, size=hand.nv)
    q1 = hand.integrate(q, dq)
    np.testing.assert_allclose(hand.difference(q, q1), dq, atol=1e-10)
    np.testing.assert_allclose(q1[7:], q[7:] + dq[6:])
    lo, hi = hand.tangent_bounds(q)
    np.testing.assert_allclose(q[7:] + lo[6:], hand.lower)
    np.testing.assert_allclose(q[7:] + hi[6:], hand.upper)


def _fd_jacobian(hand, q, finger, eps=1e-6):
    cols = []
    for e in np.eye(hand.nv) * eps:
        plus = hand.fingertip_position(hand.integrate(q, e), finger)
        minus = hand.fingertip_position(hand.integrate(q, -e), finger)
        cols.append((plus - minus) / (2 * eps))
    return np.array(cols).T


@pytest.mark.parametrize("which", ["utah_mit", "three_finger"])
def test_fingertip_jacobians_match_finite_differences(which, hand, three):
    h = hand if which == "utah_mit" else three
    rng = np.random.default_rng(2)
    q = random_configuration(h, rng)
    kin = h.kinematics(q)
    for i, name in enumerate(h.finger_names):
        J = h.fingertip_jacobian(q, name)
        assert J.shape == (3, h.nv)
        np.testing.assert_allclose(J, _fd_jacobian(h, q, name), atol=1e-8)
        np.testing.assert_allclose(kin.jacobians[i], J)
        np.testing.assert_allclose(kin.positions[i], h.fingertip_position(q, name))
        f = h.finger(name)
        Jf = h.finger_jacobian(q, name)
        assert Jf.shape == (3, f.m)
        np.testing.assert_allclose(Jf, J[:, list(f.v_indices)])
        # the other fingers' joints do not move this fingertip
        others = [c for c in range(6, h.nv) if c not in f.v_indices]
        assert np.all(J[:, others] == 0.0)


def _distal_shapes():
    """{digit: (sphere centre (3,), sphere radius, cylinder length, cylinder radius)} of
    each distal link's collision shapes, read from the URDF (in the link's frame)."""
    root = ET.parse(URDF).getroot()
    out = {}
    for digit in DIGITS:
        link = next(lk for lk in root.findall("link") if lk.get("name") == f"{digit}_distal")
        sphere = cyl = None
        for c in link.findall("collision"):
            xyz = np.array([float(x) for x in c.find("origin").get("xyz").split()])
            g = c.find("geometry")
            if g.find("sphere") is not None:
                sphere = (xyz, float(g.find("sphere").get("radius")))
            else:
                cyl = g.find("cylinder")
                assert np.allclose(xyz, [float(cyl.get("length")) / 2, 0, 0])
                cyl = (float(cyl.get("length")), float(cyl.get("radius")))
        out[digit] = (*sphere, *cyl)
    return out


def test_pad_centres_lie_one_radius_below_the_pads_and_their_jacobians_match_fd(hand):
    """c_f = x_f - rho a_f: the centre of the Utah/MIT distal link's end sphere (its
    collision sphere, read from the URDF, radius rho = 0.01 m), and J_c = d c / d dq."""
    rng = np.random.default_rng(5)
    q = random_configuration(hand, rng)
    np.testing.assert_allclose(hand.pad_radii, 0.01)
    kin = hand.kinematics(q)
    centres = hand.pad_centres(q)
    np.testing.assert_allclose(kin.centres, centres)
    hand._forward(q, jacobians=False)
    shapes = _distal_shapes()
    for i, f in enumerate(hand.fingers):
        distal = hand.data.oMi[hand.model.frames[f.frame_id].parentJoint]
        local = distal.actInv(pin.SE3(np.eye(3), centres[i])).translation
        np.testing.assert_allclose(local, shapes[f.name][0], atol=1e-10)
        assert hand.pad_radii[i] == pytest.approx(shapes[f.name][1])
    eps = 1e-6
    for i in range(len(hand.finger_names)):
        cols = [
            (hand.pad_centres(hand.integrate(q, e))[i] - hand.pad_centres(hand.integrate(q, -e))[i])
            / (2 * eps)
            for e in np.eye(hand.nv) * eps
        ]
        np.testing.assert_allclose(kin.centre_jacobians[i], np.array(cols).T, atol=1e-8)
    sites, normals = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    np.testing.assert_allclose(hand.pad_targets(sites, normals), sites + 0.01 * normals)


def test_pad_cone_admits_only_contacts_where_the_link_lies_behind_the_tangent_plane(hand):
    """The shipped pad: with the default cone (45 deg) about the pad normal a, every
    contact direction d lies on the end sphere's distal hemisphere (d . x >= 0, x the
    link's axis), and every point of the distal link's collision shapes (cylinder and
    end sphere) lies behind the tangent plane at c + r d: (y - c) . d <= r. Checked on
    the cone's boundary and inside it, against sampled points of the shapes."""
    from dexqp.hand.clearance import ClearanceSettings

    theta = math.radians(ClearanceSettings().pad_cone)
    shapes = _distal_shapes()
    rng = np.random.default_rng(3)
    for fd in hand.description.fingers:
        centre, r, length, r_cyl = shapes[fd.name]
        a = np.array(fd.pad_normal)
        # the cone about a: boundary (alpha = theta) and interior directions
        u = np.cross(a, [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(a, u)
        phi = np.linspace(0.0, 2 * math.pi, 721)
        alpha = np.concatenate([np.full(phi.size, theta), rng.uniform(0, theta, phi.size)])
        phi = np.concatenate([phi, phi])
        d = np.cos(alpha)[:, None] * a + np.sin(alpha)[:, None] * (
            np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
        )
        dx = d[:, 0]
        assert dx.min() >= -1e-12  # the distal hemisphere ...
        assert dx.min() == pytest.approx(0.0, abs=1e-6)  # ... which the cone's edge touches
        # sampled points of the collision shapes, in the distal link's frame
        t = rng.uniform(0.0, length, 4000)
        ang = rng.uniform(0.0, 2 * math.pi, 4000)
        cylinder = np.stack([t, r_cyl * np.cos(ang), r_cyl * np.sin(ang)], axis=1)
        w = rng.normal(size=(4000, 3))
        sphere = centre + r * w / np.linalg.norm(w, axis=1, keepdims=True)
        points = np.concatenate([cylinder, sphere])
        heights = (points - centre) @ d.T  # (points, directions)
        assert heights.max() <= r + 1e-12
        # the tip frame lies on the end sphere, along a
        finger = hand.finger(fd.name)
        frame = hand.model.frames[finger.frame_id]
        tip = np.asarray(frame.placement.translation)
        np.testing.assert_allclose(tip, centre + r * a, atol=1e-10)
        np.testing.assert_allclose(frame.placement.rotation, np.eye(3), atol=1e-12)
        # the alternative pad normal +z (the end sphere's palmar side) would admit the
        # contact 45 deg behind the equator, where the cylinder's proximal end reaches
        # L sin 45 + r cos 45 - r (18 mm) past the tangent plane
        behind = np.array([-math.sin(theta), 0.0, math.cos(theta)])
        reach = length * math.sin(theta) + r * math.cos(theta) - r
        past = ((points - centre) @ behind).max() - r  # samples: up to the analytic reach
        assert reach - 1e-3 < past <= reach + 1e-12


def test_point_pads_are_the_fingertips(three):
    """Without pad_radius (the default) the pad centre is the fingertip frame."""
    q = random_configuration(three, np.random.default_rng(6))
    kin = three.kinematics(q)
    np.testing.assert_array_equal(three.pad_radii, 0.0)
    np.testing.assert_array_equal(kin.centres, kin.positions)
    np.testing.assert_array_equal(kin.centre_jacobians, kin.jacobians)
    np.testing.assert_array_equal(three.pad_centres(q), three.fingertip_positions(q))


@pytest.mark.parametrize("which", ["utah_mit", "three_finger"])
def test_jacobian_derivatives_match_finite_differences(which, hand, three):
    h = hand if which == "utah_mit" else three
    rng = np.random.default_rng(3)
    q = random_configuration(h, rng)
    eps = 1e-6
    for name in h.finger_names:
        dJ = h.fingertip_jacobian_derivative(q, name)
        assert dJ.shape == (3, h.nv, h.nv)
        fd = np.zeros_like(dJ)
        for l, e in enumerate(np.eye(h.nv) * eps):
            plus = h.fingertip_jacobian(h.integrate(q, e), name)
            minus = h.fingertip_jacobian(h.integrate(q, -e), name)
            fd[:, :, l] = (plus - minus) / (2 * eps)
        np.testing.assert_allclose(dJ, fd, atol=1e-7)
        f = h.finger(name)
        np.testing.assert_allclose(
            h.finger_jacobian_derivative(q, name), dJ[:, list(f.v_indices), :]
        )


def test_neutral_is_within_limits_and_configuration_checks(hand):
    q = hand.neutral()
    assert q.shape == (hand.nq,) and hand.within_limits(q)
    assert not hand.within_limits(hand.configuration(joints={"index_flex2": -0.1}))
    with pytest.raises(InputError, match="joints"):
        hand.configuration(joints=np.zeros(3))
    with pytest.raises(InputError, match="joints"):
        hand.configuration(joints={"no_such_joint": 0.1})
    with pytest.raises(InputError, match="finger"):
        hand.finger("pinky")


def test_state_dict_follows_the_json_contract(hand):
    rng = np.random.default_rng(4)
    q = random_configuration(hand, rng)
    state = hand.state_dict(q, sites={"index": "s0", "thumb": "s3"})
    assert set(state) == {"urdf", "joint_names", "q", "q_by_joint", "palm", "fingertips"}
    assert state["joint_names"] == list(hand.joint_names)
    np.testing.assert_allclose(state["q"], q[7:])
    np.testing.assert_allclose(state["palm"]["position"], q[:3])
    assert set(state["fingertips"]) == {"s0", "middle", "ring", "s3"}
    np.testing.assert_allclose(
        state["fingertips"]["s3"]["position"], hand.fingertip_position(q, "thumb")
    )
    assert state["fingertips"]["s0"]["frame"] == "index_tip"


def test_collision_model(hand):
    assert hand.collision_model.ngeoms == 21


# ------------------------------------------------------------------ another hand


def test_three_finger_hand_from_its_description_only(three):
    assert three.name == "three_finger" and three.finger_names == ("a", "b", "c")
    assert three.m == 9 and three.nv == 15
    # finger c lists no joints: the chain from the base to c_pad is used
    assert three.finger("c").joints == ("c_twist", "c_flex_inner", "c_flex_outer")
    tips = three.fingertip_positions(three.neutral())
    np.testing.assert_allclose(np.linalg.norm(tips[:, :2], axis=1), 0.032)  # 0.04 - pad offset
    np.testing.assert_allclose(tips[:, 2], 0.135)
    assert three.palm_frame_id is None


def test_description_built_in_python(tmp_path):
    from dexqp.hand.model import FingerDescription

    desc = HandDescription(
        urdf=THREE_FINGER_URDF,
        fingers=[FingerDescription("a", "a_pad", ["a_flex_inner", "a_flex_outer"])],
    )
    h = load_hand(desc)
    assert h.finger_names == ("a",) and h.finger("a").m == 2
    assert h.m == 9  # the other joints stay in q, held by no finger


# ------------------------------------------------------------------ bad descriptions


def _write(tmp_path, text, urdf=True):
    if urdf:
        (tmp_path / "three_finger.urdf").write_bytes((THREE_FINGER_URDF).read_bytes())
    path = tmp_path / "hand.toml"
    path.write_text(text)
    return path


GOOD_A = '[fingers.a]\ntip_frame = "a_pad"\njoints = ["a_twist", "a_flex_inner"]\n'


BAD = {
    "unknown-frame": (
        'urdf = "three_finger.urdf"\n[fingers.a]\ntip_frame = "nope_pad"\n',
        "fingers.a.tip_frame",
        "a frame of the URDF",
    ),
    "joint-in-two-fingers": (
        'urdf = "three_finger.urdf"\n'
        + GOOD_A
        + '[fingers.a2]\ntip_frame = "a_outer"\njoints = ["a_twist"]\n',
        "fingers.a2.joints",
        "a joint in one finger only (also in a)",
    ),
    "missing-urdf": ('urdf = "missing.urdf"\n' + GOOD_A, "urdf", "an existing URDF file"),
    "no-urdf-key": (GOOD_A, "urdf", "a path to a URDF file"),
    "unknown-joint": (
        'urdf = "three_finger.urdf"\n[fingers.a]\ntip_frame = "a_pad"\njoints = ["a_wrist"]\n',
        "fingers.a.joints",
        "joints of the URDF",
    ),
    "joint-off-chain": (
        'urdf = "three_finger.urdf"\n[fingers.a]\ntip_frame = "a_pad"\njoints = ["b_twist"]\n',
        "fingers.a.joints",
        "joints on the chain to a_pad",
    ),
    "unknown-key": ('urdf = "three_finger.urdf"\ncolour = "red"\n' + GOOD_A, "colour", "one of"),
    "unknown-finger-key": (
        'urdf = "three_finger.urdf"\n[fingers.a]\ntip_frame = "a_pad"\ntip = 1\n',
        "fingers.a.tip",
        "one of the keys tip_frame, joints",
    ),
    "unknown-palm-frame": (
        'urdf = "three_finger.urdf"\npalm_frame = "wrist"\n' + GOOD_A,
        "palm_frame",
        "a frame of the URDF",
    ),
    "negative-pad-radius": (
        'urdf = "three_finger.urdf"\n[fingers.a]\ntip_frame = "a_pad"\npad_radius = -0.01\n',
        "fingers.a.pad_radius",
        "a finite number >= 0 [m]",
    ),
    "no-fingers": ('urdf = "three_finger.urdf"\n', "fingers", "a table of fingers"),
    "bad-toml": ('urdf = "three_finger.urdf"\n[fingers.a\n', "", "valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_descriptions_raise_one_line_input_error(tmp_path, case):
    text, key, expected = BAD[case]
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as info:
        load_hand(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    assert info.value.key == key
    assert expected in message
    if key:
        assert message.startswith(f"{path}: {key}: expected ")


def test_missing_description_file(tmp_path):
    with pytest.raises(InputError, match="hand description"):
        HandDescription.from_file(tmp_path / "nothing.toml")


def test_jacobian_derivative_agrees_with_pinocchio_kinematic_hessian(hand):
    """Cross-check the Lie-bracket derivative against Pinocchio's own kinematic Hessian.

    pin 4.1's binding hands the (6, nv, nv) tensor over with column-major data in a
    C-ordered array; either reading is accepted, so a fixed binding also passes.
    """
    rng = np.random.default_rng(13)
    q = random_configuration(hand, rng)
    model, data = hand.model, hand.data
    for name in ("index", "thumb"):
        f = hand.finger(name)
        joint = model.frames[f.frame_id].parentJoint
        ours = hand.fingertip_jacobian_derivative(q, name)  # (3, nv, nv)
        p = hand.fingertip_position(q, name)
        pin.computeJointJacobians(model, data, q)
        pin.computeJointKinematicHessians(model, data)
        raw = np.array(pin.getJointKinematicHessian(model, data, joint, pin.WORLD))
        JW = np.array(pin.getJointJacobian(model, data, joint, pin.WORLD))  # (6, nv)
        readings = [raw, raw.reshape(-1).reshape(raw.shape, order="F")]
        errors = []
        for H in readings:  # H[:, k, l] = d J^W_k / d dq_l
            Jp = JW[:3] - pin.skew(p) @ JW[3:]
            dJp = H[:3] - np.einsum("ij,jkl->ikl", pin.skew(p), H[3:])
            skews = np.array([pin.skew(c) for c in Jp.T])  # (nv, 3, 3): [J_f[:, l]]x
            dJp -= np.einsum("lij,jk->ikl", skews, JW[3:])
            errors.append(np.abs(dJp - ours).max())
        assert min(errors) < 1e-9, errors
