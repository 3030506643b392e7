"""Hand mode of the validation (dexqp/validation/hand.py): the planned hand in MuJoCo.

Independent checks: MuJoCo's fingertip frames and Jacobians against Pinocchio's
(dexqp.hand.model), the squeeze's contact forces against the commanded ones with the
object held still, a link's penetration against the analytic depth.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import TASKS, THREE_FINGER, random_configuration

mujoco = pytest.importorskip("mujoco")

from dexqp.errors import InputError  # noqa: E402
from dexqp.validation.hand import Hand  # noqa: E402


def _scene(effector: Hand, static_spheres=(), timestep: float = 1e-3, free_sphere=None):
    """A gravity-free scene with the hand, static spheres ``(centre, radius)`` and
    optionally a free one (a body of its own: the palm, welded to the world, does not
    collide with the world's static geoms)."""
    spec = mujoco.MjSpec()
    spec.option.timestep = timestep
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    # without the no-slip pass MuJoCo's soft friction creeps under a steady tangential
    # load, and the squeeze's friction part fades within a second
    spec.option.noslip_iterations = 20
    for k, (centre, radius) in enumerate(static_spheres):
        geom = spec.worldbody.add_geom(
            name=f"object/{k}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[radius, 0.0, 0.0],
            pos=list(map(float, centre)),
        )
        geom.friction = [1.0, 0.0, 0.0]
        geom.solref = [0.004, 1.0]
        geom.solimp = [0.95, 0.99, 0.001, 0.5, 2.0]
    if free_sphere is not None:
        body = spec.worldbody.add_body(name="object", pos=list(map(float, free_sphere[0])))
        body.add_freejoint()
        body.add_geom(
            name="object/free", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[free_sphere[1], 0, 0]
        )
    effector.attach(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    effector.bind(model, data)
    return model, data


@pytest.fixture(scope="module")
def planned():
    """The utah_mit_sphere example planned once (global guidance off), as its JSON."""
    from dexqp import load_task, plan

    problem = load_task(TASKS / "utah_mit_sphere.toml")
    problem = replace(problem, settings=replace(problem.settings, guidance="off"))
    return json.loads(json.dumps(plan(problem, analyse=False).to_json()))


def test_planned_fingertips_and_jacobians_match_pinocchio(planned):
    from dexqp.hand.model import utah_mit_hand

    sites = [s["name"] for s in planned["sites"]]
    effector = Hand.from_result(planned, np.zeros((len(sites), 3)))
    model, data = _scene(effector)
    tips = np.array([planned["hand"]["fingertips"][s]["position"] for s in sites])
    assert np.abs(effector.fingertip_positions(data) - tips).max() < 1e-9
    # the squeeze's Jacobians: Pinocchio's finger columns of the same joints
    pin_hand = utah_mit_hand()
    block = planned["hand"]
    q = pin_hand.configuration(
        block["palm"]["position"], block["palm"]["quaternion_xyzw"], block["q"]
    )
    # the squeeze's Jacobians are the contact points' (the sites, on the pads of radius
    # 1 cm around the pad centres): v_site = v_tip + w x (site - tip)
    import pinocchio as pin

    centres = pin_hand.pad_centres(q)
    for i, site in enumerate(sites):
        finger = block["fingertips"][site]["finger"]
        f = pin_hand.finger(finger)
        point = np.array(planned["sites"][i]["position"])
        k = pin_hand.finger_names.index(finger)
        assert np.linalg.norm(point - centres[k]) == pytest.approx(0.01, abs=2e-5)
        Jtip = pin_hand.fingertip_jacobian(q, finger)
        Jw = pin.getFrameJacobian(
            pin_hand.model, pin_hand.data, f.frame_id, pin.LOCAL_WORLD_ALIGNED
        )[3:]
        r = point - tips[i]
        skew = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
        J = (Jtip - skew @ Jw)[:, 6:]
        assert np.abs(effector.jacobians[i] - J).max() < 1e-9


@pytest.mark.parametrize("which", ["utah_mit", "three_finger"])
def test_random_configurations_match_pinocchio(which):
    from dexqp.hand.model import load_hand, utah_mit_hand

    pin_hand = utah_mit_hand() if which == "utah_mit" else load_hand(THREE_FINGER)
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = random_configuration(pin_hand, rng)
        block = pin_hand.state_dict(q)
        sites = list(block["fingertips"])
        effector = Hand(block, sites, np.zeros((len(sites), 3)))
        model, data = _scene(effector)
        assert (
            np.abs(effector.fingertip_positions(data) - pin_hand.fingertip_positions(q)).max()
            < 1e-9
        )
        assert np.allclose(data.qpos[effector._qpos], pin_hand.joints(q))


def test_a_hand_block_that_does_not_match_the_urdf_is_refused(planned):
    sites = [s["name"] for s in planned["sites"]]
    block = json.loads(json.dumps(planned["hand"]))
    block["fingertips"][sites[2]]["position"][0] += 1e-4  # 0.1 mm off
    effector = Hand(block, sites, np.zeros((len(sites), 3)), file="r.json")
    with pytest.raises(InputError) as err:
        _scene(effector)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"r.json: hand.fingertips.{sites[2]}.position: expected")
    assert "0.0001 m away" in message


@pytest.mark.parametrize(
    ("change", "key"),
    [
        (lambda b: b.update(urdf="/nonexistent/hand.urdf"), "hand.urdf"),
        (lambda b: b.update(q=b["q"][:-1]), "hand.q"),
        (lambda b: b["palm"].update(quaternion_xyzw=[0, 0, 0]), "hand.palm.quaternion_xyzw"),
        (lambda b: b["fingertips"].clear(), "hand.fingertips."),
    ],
)
def test_bad_hand_blocks(planned, change, key):
    sites = [s["name"] for s in planned["sites"]]
    block = json.loads(json.dumps(planned["hand"]))
    change(block)
    with pytest.raises(InputError, match=f"^r.json: {key}"):
        Hand(block, sites, np.zeros((len(sites), 3)), file="r.json")


def _pads_and_normals(pin_hand, q):
    """Each fingertip's position and its pad normal (the description's ``pad_normal``, a
    tip-frame axis, turned by the frame's rotation: out of the pad, towards the object),
    from Pinocchio."""
    pin_hand.fingertip_positions(q)  # forward kinematics
    frames = [pin_hand.data.oMf[f.frame_id] for f in pin_hand.fingers]
    local = {fd.name: np.asarray(fd.pad_normal) for fd in pin_hand.description.fingers}
    axes = [M.rotation @ local[f.name] for M, f in zip(frames, pin_hand.fingers, strict=True)]
    return np.array([M.translation for M in frames]), np.array(axes)


def _pressing_forces(normals, seed: int) -> np.ndarray:
    """(n, 3) [N] per pad normal n: 2 N along n (into the sphere it touches) and 0.6 N
    along a random unit tangent (seeded), inside a friction cone of mu = 1."""
    rng = np.random.default_rng(seed)
    forces = []
    for n in normals:
        t = rng.normal(size=3)
        t -= (t @ n) * n
        forces.append(2.0 * n + 0.6 * t / np.linalg.norm(t))
    return np.array(forces)


def test_squeeze_through_the_fingers_realises_the_forces():
    """With the object held still, the joint targets q + Kp^-1 J^T f make each
    fingertip press with f (normal and friction parts), up to the contact's give."""
    from dexqp.hand.model import utah_mit_hand

    pin_hand = utah_mit_hand()
    joints = {n: 0.0 for n in pin_hand.joint_names}
    # every digit bent, the fingers (0.4, 0.8, 0.8), the thumb (0, 0.6, 0.6): a straight
    # finger's Jacobian loses the rank along the finger, and a nearly straight one gives
    # way along it; the pad normal a, 45 deg from the palmar side towards the tip, has a
    # component along the finger, so the realised force's error kp delta (J J^T)^-1 a for
    # a contact give delta (module docstring of dexqp.validation.hand) is about 20 times
    # larger at (0.4, 0.4, 0) than here
    for d in ("index", "middle", "ring"):
        joints.update({f"{d}_flex1": 0.4, f"{d}_flex2": 0.8, f"{d}_flex3": 0.8})
    joints.update({"index_abduction": -0.2, "ring_abduction": 0.2})
    joints.update({"thumb_flex1": 0.0, "thumb_flex2": 0.6, "thumb_flex3": 0.6})
    q = pin_hand.configuration(joints=joints)
    pads, normals = _pads_and_normals(pin_hand, q)
    radius = 0.012
    # a sphere per fingertip, touching the pad at its normal (the pad only)
    spheres = [(p + radius * n, radius) for p, n in zip(pads, normals, strict=True)]
    forces = _pressing_forces(normals, seed=0)
    block = pin_hand.state_dict(q)
    effector = Hand(block, list(block["fingertips"]), forces)
    model, data = _scene(effector, spheres)
    assert not [c for c in effector.contacts(model, data) if c.depth > 1e-6]  # at rest: touching
    steps = 600
    for k in range(steps):
        effector.control(model, data, min(1.0, k / 300))
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    contacts = effector.contacts(model, data)
    for i, finger in enumerate(pin_hand.finger_names):
        mine = [c for c in contacts if c.other.startswith("object/")]
        mine = [c for c in mine if c.body.startswith(finger)]
        assert {c.body for c in mine} == {f"{finger}_distal"}  # the pad, nothing else
        on_object = -sum(c.force for c in mine)
        assert np.linalg.norm(on_object - forces[i]) < 0.05 * np.linalg.norm(forces[i])
    # the squeeze is off at s = 0: the targets are the planned joints
    effector.control(model, data, 0.0)
    assert np.array_equal(data.ctrl[effector._actuators], np.asarray(block["q"]))


def test_a_link_that_penetrates_the_object_is_reported():
    """The palm box pushed 5 mm into a sphere: the contact reports 5 mm on the palm."""
    from dexqp.hand.model import utah_mit_hand

    pin_hand = utah_mit_hand()
    q = pin_hand.configuration()
    block = pin_hand.state_dict(q)
    radius, depth = 0.03, 0.005
    # the palm's palmar face is z = +0.015 in the palm frame (= object frame here); a
    # sphere below the wrist half of the palm, clear of the fingers and the thumb
    centre = np.array([0.0, 0.03, 0.015 + radius - depth])
    effector = Hand(block, list(block["fingertips"]), np.zeros((4, 3)))
    model, data = _scene(effector, free_sphere=(centre, radius))
    palm = [c for c in effector.contacts(model, data) if c.body == "palm"]
    assert palm, "the palm's penetration was not reported"
    assert abs(max(c.depth for c in palm) - depth) < 1e-6
    assert {c.other for c in effector.contacts(model, data)} == {"object/free"}
    assert {f"hand/{c.geom}" for c in palm} <= effector.contact_geoms()


@pytest.mark.parametrize("shift", [0.0, 0.003])
def test_a_pad_that_touches_off_its_site_is_measured(shift):
    """A 1 cm sphere (the object) pressed 0.2 mm into the middle of the index finger's
    distal cylinder, on its palmar side; the planned site ``shift`` along the cylinder's
    axis from where it really touches. The contact MuJoCo makes is the midpoint of the
    overlap, 0.1 mm below the cylinder's surface on the line to the sphere's centre:
    the realised squeeze finds it ``shift`` from the site (within 0.1 mm), on the distal
    link (not another body), with the planned normal, and calls the grasp the planned one
    only within the 1 mm tolerance."""
    from dexqp.hand.model import utah_mit_hand
    from dexqp.validation.realised import OFFSET_TOLERANCE, realised_squeeze

    pin_hand = utah_mit_hand()
    joints = {n: 0.0 for n in pin_hand.joint_names}
    joints.update({f"{d}_flex{k}": 0.4 for d in ("index", "middle", "ring") for k in (1, 2)})
    joints.update({"index_abduction": -0.2, "ring_abduction": 0.2})
    q = pin_hand.configuration(joints=joints)
    block = pin_hand.state_dict(q)
    sites = list(block["fingertips"])
    probe = Hand(block, sites, np.zeros((len(sites), 3)))
    model, data = _scene(probe)
    mujoco.mj_forward(model, data)
    distal = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand/index_distal")
    cylinder = next(
        g
        for g in np.flatnonzero(model.geom_bodyid == distal)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER
    )
    centre = data.geom_xpos[cylinder].copy()
    axis = data.geom_xmat[cylinder].reshape(3, 3)[:, 2]
    palmar = data.xmat[distal].reshape(3, 3)[:, 2]  # the digit's palmar side, across the axis
    palmar = palmar - (palmar @ axis) * axis
    palmar /= np.linalg.norm(palmar)
    rho, radius, depth = float(model.geom_size[cylinder][0]), 0.01, 2e-4
    touch = centre + rho * palmar  # where the sphere touches the cylinder
    hand = Hand(block, sites, np.zeros((len(sites), 3)))
    model, data = _scene(hand, free_sphere=(touch + (radius - depth) * palmar, radius))
    hand.control(model, data, 0.0)  # the servos hold q (no squeeze)
    mujoco.mj_forward(model, data)
    index = sites.index("index")
    site = touch + shift * axis
    normals = np.tile(-palmar, (len(sites), 1))  # the object's outward normal there
    forces = np.zeros((len(sites), 3))
    forces[index] = palmar  # the planned force on the object: away from the pad
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    distal = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand/index_distal")
    geoms = hand.site_geoms(model)
    assert geoms[index] == set(np.flatnonzero(model.geom_bodyid == distal).tolist())
    points = np.tile(site, (len(sites), 1))
    rest = realised_squeeze(model, data, body, geoms, sites, points, normals, forces, 0.5)
    mine = rest.sites[index]
    assert mine.contacts == 1 and rest.other == {}
    assert all(
        s.contacts == 0 and s.offset_m is None for k, s in enumerate(rest.sites) if k != index
    )
    expected = np.linalg.norm(touch - depth / 2 * palmar - site)  # shift and the 0.1 mm
    assert mine.offset_m == pytest.approx(expected, abs=2e-5)
    assert mine.normal_deviation_deg < 0.1
    force = mine.force / np.linalg.norm(mine.force)
    assert force @ palmar > 0.999  # the cylinder pushes the object off the pad
    assert rest.max_offset_m == mine.offset_m
    assert (mine.offset_m <= OFFSET_TOLERANCE) == (shift < OFFSET_TOLERANCE)


def test_rebased_joint_targets_take_the_give_out_of_the_squeeze():
    """The fingers pressing static spheres (the pads only) with 2 N into them and 0.6 N
    along them: with the targets q + Kp^-1 J^T f the fingers' give (the contacts'
    penetration, through the finger's stiffness) takes a little of each force; re-based
    twice on the settled joints (Hand.rebase) the contact forces are the commanded ones
    within 0.5 %, and closer than without."""
    from dexqp.hand.model import utah_mit_hand

    pin_hand = utah_mit_hand()
    joints = {n: 0.0 for n in pin_hand.joint_names}
    joints.update({f"{d}_flex{k}": 0.4 for d in ("index", "middle", "ring") for k in (1, 2, 3)})
    joints.update({"index_abduction": -0.2, "ring_abduction": 0.2})
    joints.update({"thumb_flex1": 0.3, "thumb_flex2": 0.3, "thumb_flex3": 0.3})
    q = pin_hand.configuration(joints=joints)
    block = pin_hand.state_dict(q)
    sites = list(block["fingertips"])
    centres = pin_hand.pad_centres(q)
    tips = pin_hand.fingertip_positions(q)
    normals = (tips - centres) / np.linalg.norm(tips - centres, axis=1, keepdims=True)
    if not np.all(np.isfinite(normals)) or np.any(pin_hand.pad_radii <= 0):
        pytest.skip("the hand's pads have no radius")
    radius = 0.012
    spheres = [(p + radius * n, radius) for p, n in zip(tips, normals, strict=True)]
    forces = _pressing_forces(normals, seed=1)
    errors = []
    for rebase in ((), (400, 500)):
        hand = Hand(block, sites, forces, contact_points=tips)
        model, data = _scene(hand, spheres)
        for k in range(700):
            if k in rebase:
                hand.rebase(model, data)
            hand.control(model, data, min(1.0, k / 300))
            mujoco.mj_step(model, data)
        mujoco.mj_forward(model, data)
        contacts = [c for c in hand.contacts(model, data) if c.other.startswith("object/")]
        worst = 0.0
        for i, finger in enumerate(pin_hand.finger_names):
            on_object = -sum(c.force for c in contacts if c.body.startswith(finger))
            worst = max(worst, np.linalg.norm(on_object - forces[i]) / np.linalg.norm(forces[i]))
        errors.append(worst)
    assert errors[1] < 0.005 and errors[1] < errors[0]
