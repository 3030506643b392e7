"""Hand mode of ``dexqp validate``: the planned hand in MuJoCo, squeezing through its fingers.

The result's ``hand`` block (docs/definitions.md) gives the URDF, the joint names and
angles ``q`` (model order), the palm pose (the URDF root link in the object frame) and
the fingertip frame of each site. :class:`Hand` loads that URDF into MuJoCo, fixes its
root link to the world at the palm pose (the palm does not move), drives every 1-DOF
joint with a position actuator and starts the joints at ``q``.

Squeeze through the fingers. Each finger realises the internal force ``f_i`` [N] (the
force its fingertip exerts on the object, object frame) through the joint targets

    q_target(s) = q + s K_p^-1 sum_i J_i(q)^T f_i,        s = squeeze in [0, 1],

with ``J_i`` (3, m) the translational Jacobian, at the planned ``q``, of the point where
finger i touches the object: its site ``p_i`` (MuJoCo's ``mj_jac`` at ``p_i`` on the
fingertip's link; for a hand whose pads have a radius the site is the point of the pad
that faces the object, not the fingertip frame: dexqp.hand.model.Hand.pad_centres), and
``K_p = kp I`` [N m/rad] the joint stiffness (``q`` is replaced by the joints' angles
when the protocol re-bases the servos, :meth:`Hand.rebase`). A position actuator applies
``tau = kp (q_target - q_now) - kv dq``. At a static equilibrium in which the joints are
still at ``q`` and the object touches each finger only at its contact point,
``tau = s J^T f`` balances the contact force ``-f_c`` on the finger:
``J^T (f_c - s f) = 0``. For a finger whose fingertip Jacobian has full
row rank (3, as the Utah/MIT fingers away from singularities), ``J^T`` is injective,
so ``f_c = s f`` exactly. What this neglects, each an error of the realised force:

- the fingers move by the contacts' penetration (MuJoCo's contacts are soft) and by
  the object's motion: ``q_now != q`` changes the torque by ``kp (q - q_now)``, i.e. the
  fingertip force by the finger's stiffness ``(J K_p^-1 J^T)^-1`` times the fingertip's
  displacement, an error of about ``kp delta / sigma^2`` for a give ``delta`` along a
  singular value ``sigma`` of ``J``: which is why ``kp`` is small (:data:`DEFAULT_KP`);
- friction creep: MuJoCo's soft friction slides slowly under a steady tangential load
  unless the scene runs the no-slip pass (``noslip_iterations``); without it the
  friction part of the squeeze fades within a second;
- ``J`` is evaluated once, at the planned ``q`` (not at the current configuration);
- contacts other than at the fingertip (another link on the object) take part of the
  torque; a joint at its limit passes part of it to the limit;
- the joint torque is limited to the URDF ``effort`` (MuJoCo's URDF import sets the
  joint's ``actfrcrange`` from it), which caps the force a finger can apply;
- gravity: none (the validation scene has gravity off), so no compensation.

Contacts. The hand's collision shapes are the URDF's ``<collision>`` elements (for the
shipped Utah/MIT hand: the palm box, one cylinder per phalanx and a sphere closing
each distal phalanx, robots/utah_mit_urdf/README.md); every link's contact with the
object counts. The hand's geoms have ``priority = -1``, so a hand-object contact takes
the object's contact parameters (friction, solref, solimp, condim: the scene's
choice); their own ``friction`` is the result's ``mu`` for the hand-hand contacts.
Contacts between a body and its parent are off (MuJoCo's default); those between two
links of the same digit are excluded (the joint ranges keep a digit's links apart; a
simple cylinder model would only make them touch at the knuckles); between different
digits and between the palm and a digit's links beyond the second
(:data:`PALM_EXCLUDED_LINKS`) they are on.

Check. :meth:`Hand.bind` compares MuJoCo's fingertip frames at ``q`` with the result's
fingertip positions (computed by Pinocchio) and raises :class:`InputError` when one is
off by more than :data:`FINGERTIP_TOLERANCE`: then the URDF is not the one that was
planned with.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dexqp.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

#: [N m/rad] default joint stiffness of the position actuators. The realised force's
#: error grows as ``kp delta / sigma^2`` (``delta`` the contact's give, ``sigma`` the
#: fingertip Jacobian's singular value along the force): with the Utah/MIT hand's
#: singular values of 0.02-0.11 m and MuJoCo contacts that give 0.05 mm at 2 N
#: (solref 0.004 s), kp = 2 realises the squeeze within 1 % on the fingers and 3 % on a
#: nearly straight thumb (5: 1.4 % and 7 %). The fingertip stiffness is then
#: ``kp / sigma^2`` = 170-5000 N/m per finger, so the 1.5 N disturbance moves a
#: four-finger grasp by millimetres, well inside the 2 cm of the protocol.
DEFAULT_KP = 2.0

#: damping ratio of each position actuator, relative to the critical damping of its
#: joint's reflected inertia (MuJoCo ``dampratio``, computed at compile time).
DEFAULT_DAMPRATIO = 1.0

#: periods of the position loop resolved per step: the armature (rotor inertia) of
#: every joint is at least ``kp (LOOP_STEPS dt / 2 pi)^2``, so that the loop's natural
#: frequency ``sqrt(kp / armature)`` is resolved by LOOP_STEPS time steps ``dt`` even
#: for the lightest link. The armature does not change any static equilibrium.
LOOP_STEPS = 12

#: [m] largest distance between MuJoCo's and the result's fingertip positions.
FINGERTIP_TOLERANCE = 1e-6

#: links of each digit, counted from the palm, that do not collide with the palm: the
#: first link (the palm's child) and the next; the Utah/MIT thumb's proximal cylinder
#: overlaps the palm's box by about 2 mm at its mount in the URDF's simple shapes.
PALM_EXCLUDED_LINKS = 2

#: MuJoCo name prefix of everything the hand adds to the scene.
PREFIX = "hand/"


@dataclass(frozen=True)
class HandPlan:
    """The result JSON's ``hand`` block, checked.

    Attributes:
        urdf: the URDF file.
        joint_names: the m finger joints, model order.
        q: (m,) [rad] the planned joint angles.
        palm_position: (3,) [m] the URDF root link's origin in the object frame.
        palm_quaternion_xyzw: (4,) its orientation (unit).
        fingertips: per site, in the order of the forces: ``(site, frame, finger,
            position (3,) [m])``.
    """

    urdf: Path
    joint_names: tuple[str, ...]
    q: np.ndarray
    palm_position: np.ndarray
    palm_quaternion_xyzw: np.ndarray
    fingertips: tuple[tuple[str, str, str, np.ndarray], ...]

    @classmethod
    def from_json(cls, block: Mapping, sites: Sequence[str], file: str | None = None) -> HandPlan:
        """Read ``block`` (the result's ``hand``) for ``sites`` (site names, in order).

        Raises:
            InputError: a missing or malformed key, a URDF that does not exist, a site
                without a fingertip.
        """
        if not isinstance(block, Mapping):
            raise InputError("hand", "an object (a result planned with a hand)", block, file)
        urdf = Path(str(_key(block, "urdf", file)))
        if not urdf.is_file():
            raise InputError("hand.urdf", "an existing URDF file", str(urdf), file)
        names = _key(block, "joint_names", file)
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise InputError("hand.joint_names", "a list of joint names", names, file)
        q = _vector(block, "q", len(names), file, key="hand.q")
        palm = _key(block, "palm", file)
        position = _vector(palm, "position", 3, file, key="hand.palm.position")
        quaternion = _vector(palm, "quaternion_xyzw", 4, file, key="hand.palm.quaternion_xyzw")
        norm = float(np.linalg.norm(quaternion))
        if not norm > 0.5:
            raise InputError(
                "hand.palm.quaternion_xyzw", "a unit quaternion", list(quaternion), file
            )
        tips = _key(block, "fingertips", file)
        fingertips = []
        for site in sites:
            entry = tips.get(site) if isinstance(tips, Mapping) else None
            if not isinstance(entry, Mapping):
                raise InputError(f"hand.fingertips.{site}", "the site's fingertip", entry, file)
            where = f"hand.fingertips.{site}"
            frame = _key(entry, "frame", file, where)
            finger = _key(entry, "finger", file, where)
            tip = _vector(entry, "position", 3, file, key=f"{where}.position")
            fingertips.append((site, str(frame), str(finger), tip))
        return cls(
            urdf=urdf,
            joint_names=tuple(names),
            q=q,
            palm_position=position,
            palm_quaternion_xyzw=quaternion / norm,
            fingertips=tuple(fingertips),
        )


@dataclass(frozen=True)
class HandContact:
    """One active contact of a hand geom, after ``mj_forward``.

    Attributes:
        geom, body: the hand geom and its link (names without the prefix).
        other: the other geom's name (``""`` when unnamed).
        depth: [m] penetration (positive when the shapes overlap).
        force: (3,) [N] the force on the hand geom, object frame.
        position: (3,) [m] the contact point.
    """

    geom: str
    body: str
    other: str
    depth: float
    force: np.ndarray
    position: np.ndarray


class Hand:
    """The planned hand as a MuJoCo effector (``mode = "hand"``).

    Args:
        hand: the result's ``hand`` block (dict) or a :class:`HandPlan`.
        sites: the site names, in the order of ``forces``.
        forces: (n, 3) [N] internal force each fingertip exerts on the object (object
            frame), already scaled to the grip force.
        friction: mu of the hand's own geoms (hand-hand contacts; hand-object contacts
            take the object's parameters, see the module docstring).
        kp: [N m/rad] joint stiffness of the position actuators (> 0).
        dampratio: damping ratio of the actuators (MuJoCo ``dampratio``, >= 0).
        file: the result file, for error messages.
        contact_points: (n, 3) [m] where each finger touches the object (the sites,
            object frame), the points of the squeeze's Jacobians; None: the fingertip
            frames.
    """

    mode = "hand"

    def __init__(
        self,
        hand: Mapping | HandPlan,
        sites: Sequence[str],
        forces,
        *,
        friction: float = 0.5,
        kp: float = DEFAULT_KP,
        dampratio: float = DEFAULT_DAMPRATIO,
        file: str | None = None,
        contact=None,
        contact_points=None,
    ):
        self.contact = contact  # dexqp.validation.scene.ContactSettings, or None
        self.plan = hand if isinstance(hand, HandPlan) else HandPlan.from_json(hand, sites, file)
        forces = np.asarray(forces, dtype=float)
        if forces.shape != (len(self.plan.fingertips), 3) or not np.all(np.isfinite(forces)):
            raise InputError(
                "forces", f"finite ({len(self.plan.fingertips)}, 3) forces [N]", forces.shape, file
            )
        if not (kp > 0 and math.isfinite(kp)):
            raise InputError("kp", "a joint stiffness > 0 [N m/rad]", kp, file)
        if not dampratio >= 0:
            raise InputError("dampratio", "a damping ratio >= 0", dampratio, file)
        self.forces = forces
        if contact_points is not None:
            contact_points = np.asarray(contact_points, dtype=float)
            if contact_points.shape != forces.shape or not np.all(np.isfinite(contact_points)):
                raise InputError(
                    "sites", f"finite ({len(forces)}, 3) contact points [m]", None, file
                )
        self.contact_points = contact_points
        self.friction = float(friction)
        self.kp = float(kp)
        self.dampratio = float(dampratio)
        self.file = file
        self._geoms: list[str] = []
        self._link_of_frame = _frame_links(self.plan.urdf)
        self._bound = False

    @classmethod
    def from_result(cls, result: Mapping, forces, *, file: str | None = None, **options) -> Hand:
        """The hand of a ``dexqp.result/1`` dict; ``friction`` from ``result["model"]``, the
        contact points from its sites' positions."""
        sites = [s["name"] for s in result.get("sites", [])]
        if "contact_points" not in options:
            try:
                points = np.array([s["position"] for s in result["sites"]], dtype=float)
                options["contact_points"] = points.reshape(len(sites), 3)
            except (KeyError, TypeError, ValueError):
                pass  # the fingertip frames
        friction = float((result.get("model") or {}).get("friction", 0.5))
        options.setdefault("friction", friction)
        return cls(result.get("hand"), sites, forces, file=file, **options)

    # ------------------------------------------------------------------ Effector

    def attach(self, spec: mujoco.MjSpec) -> None:
        """Add the hand to ``spec.worldbody`` at the palm pose, with its actuators.

        Names are prefixed with ``hand/``; geoms are named ``hand/<link>/<k>``.
        """
        import mujoco

        try:
            child = mujoco.MjSpec.from_file(str(self.plan.urdf))
        except Exception as exc:  # MuJoCo raises ValueError with a multi-line text
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError("hand.urdf", "a URDF that MuJoCo reads", first, self.file) from None
        child.compiler.fusestatic = False  # keep the fingertip links as bodies
        roots = list(child.worldbody.bodies)
        if len(roots) != 1:
            raise InputError("hand.urdf", "one root link", [b.name for b in roots], self.file)
        dt = float(spec.option.timestep)
        armature = self.kp * (LOOP_STEPS * dt / (2 * math.pi)) ** 2
        root_name = roots[0].name
        digit_of = _digits(child, roots[0])
        self._geoms = []
        for body in child.bodies:
            if body.name == "world":
                continue
            for k, geom in enumerate(body.geoms):
                geom.name = f"{body.name}/{k}"
                geom.priority = -1
                geom.friction = [self.friction, 0.0, 0.0]
                geom.condim = 3
                if self.contact is not None:
                    from dexqp.validation.scene import hand_geom

                    hand_geom(geom, self.contact)
                self._geoms.append(PREFIX + geom.name)
        known = {j.name for j in child.joints}
        missing = [n for n in self.plan.joint_names if n not in known]
        if missing:
            raise InputError("hand.joint_names", "joints of the URDF", missing, self.file)
        for joint in child.joints:
            joint.armature = max(float(joint.armature), armature)
        frame = spec.worldbody.add_frame(
            pos=self.plan.palm_position.tolist(),
            quat=_wxyz(self.plan.palm_quaternion_xyzw).tolist(),
        )
        frame.attach_body(roots[0], PREFIX, "")
        # a digit's own links do not collide with each other (parents and children are
        # filtered by MuJoCo already)
        for links in digit_of.values():
            for a, first in enumerate(links):
                for second in links[a + 1 :]:
                    spec.add_exclude(bodyname1=PREFIX + first, bodyname2=PREFIX + second)
            # the palm is welded to the world, so MuJoCo's parent filter does not apply
            # to it: exclude the links mounted on it, and the next (the knuckles of a
            # simple-shape model overlap the palm's box where the digit is mounted)
            for link in links[:PALM_EXCLUDED_LINKS]:
                spec.add_exclude(bodyname1=PREFIX + root_name, bodyname2=PREFIX + link)
        for name in self.plan.joint_names:
            actuator = spec.add_actuator(name=PREFIX + name, target=PREFIX + name)
            actuator.trntype = mujoco.mjtTrn.mjTRN_JOINT
            actuator.set_to_position(kp=self.kp, dampratio=self.dampratio)

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Put the joints at ``q``, check the fingertips, compute the squeeze offsets.

        Raises:
            InputError: a fingertip frame of MuJoCo farther than FINGERTIP_TOLERANCE from
                the result's (the URDF does not match the result).
        """
        import mujoco

        obj = mujoco.mjtObj
        self._qpos = np.array(
            [
                model.jnt_qposadr[_id(model, obj.mjOBJ_JOINT, PREFIX + n)]
                for n in self.plan.joint_names
            ]
        )
        self._dof = np.array(
            [
                model.jnt_dofadr[_id(model, obj.mjOBJ_JOINT, PREFIX + n)]
                for n in self.plan.joint_names
            ]
        )
        self._actuators = np.array(
            [_id(model, obj.mjOBJ_ACTUATOR, PREFIX + n) for n in self.plan.joint_names]
        )
        self._tip_bodies = []
        for site, frame, _finger, _p in self.plan.fingertips:
            link = self._link_of_frame.get(frame)
            if link is None:
                raise InputError(
                    f"hand.fingertips.{site}.frame", "a link or joint of the URDF", frame, self.file
                )
            self._tip_bodies.append(_id(model, obj.mjOBJ_BODY, PREFIX + link))
        data.qpos[self._qpos] = self.plan.q
        data.qvel[self._dof] = 0.0
        mujoco.mj_forward(model, data)
        for (site, _frame, _finger, planned), body in zip(
            self.plan.fingertips, self._tip_bodies, strict=True
        ):
            gap = float(np.linalg.norm(data.xpos[body] - planned))
            if not gap <= FINGERTIP_TOLERANCE:
                raise InputError(
                    f"hand.fingertips.{site}.position",
                    f"MuJoCo's fingertip within {FINGERTIP_TOLERANCE:g} m (the planned URDF)",
                    f"{gap:.3g} m away",
                    self.file,
                )
        self.jacobians = self.fingertip_jacobians(model, data, self.contact_points)
        torque = sum(J.T @ f for J, f in zip(self.jacobians, self.forces, strict=True))
        self.squeeze_offset = np.asarray(torque) / self.kp
        self._base = np.asarray(self.plan.q, dtype=float).copy()
        self._bound = True

    def rebase(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """The joint targets' base ``q_b`` becomes the joints' current angles, so that the
        servos apply the torques ``squeeze J^T f`` at the configuration where the contacts'
        give and the object's settling have put the fingers, not ``J^T f`` less ``K_p``
        times that give (dexqp.validation.protocol, step 2)."""
        self._base = data.qpos[self._qpos].copy()

    def control(self, model: mujoco.MjModel, data: mujoco.MjData, squeeze: float) -> None:
        """``data.ctrl = q_b + squeeze K_p^-1 J^T f`` for the hand's actuators (``q_b`` the
        planned q until :meth:`rebase`)."""
        s = min(max(float(squeeze), 0.0), 1.0)
        data.ctrl[self._actuators] = self._base + s * self.squeeze_offset

    def contact_geoms(self) -> set[str]:
        """Every hand geom (each link's contact with the object counts)."""
        return set(self._geoms)

    def site_geoms(self, model: mujoco.MjModel) -> list[set[int]]:
        """Per site, the geom ids of its fingertip's link: the link of the fingertip
        frame, or, when that link has no collision shape (a massless tip link on a fixed
        joint), its nearest ancestor that has one (the distal phalanx)."""
        out = []
        for body in self._tip_bodies:
            b = int(body)
            while b > 0 and model.body_geomnum[b] == 0:
                b = int(model.body_parentid[b])
            out.append(set(np.flatnonzero(model.geom_bodyid == b).tolist()) if b > 0 else set())
        return out

    # ------------------------------------------------------------------ diagnostics

    def fingertip_positions(self, data: mujoco.MjData) -> np.ndarray:
        """(n, 3) [m] MuJoCo's fingertip frames, site order (after a forward pass)."""
        return np.array([data.xpos[b] for b in self._tip_bodies])

    def fingertip_jacobians(
        self, model: mujoco.MjModel, data: mujoco.MjData, points=None
    ) -> np.ndarray:
        """(n, 3, m) translational Jacobians of points on the fingertips' links on the m
        planned joints (``mj_jac`` at ``points`` (n, 3) [m], world frame, default the
        fingertip frames' origins; at the current configuration)."""
        import mujoco

        out = np.zeros((len(self._tip_bodies), 3, len(self._dof)))
        jacp = np.zeros((3, model.nv))
        for i, body in enumerate(self._tip_bodies):
            point = data.xpos[body] if points is None else np.asarray(points[i], dtype=float)
            mujoco.mj_jac(model, data, jacp, None, point, body)
            out[i] = jacp[:, self._dof]
        return out

    def contacts(self, model: mujoco.MjModel, data: mujoco.MjData) -> list[HandContact]:
        """The active contacts that involve a hand geom (after ``mj_forward``/``mj_step``)."""
        import mujoco

        ours = self.contact_geoms()
        found = []
        wrench = np.zeros(6)
        for k in range(data.ncon):
            c = data.contact[k]
            names = [
                mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
                for g in (c.geom1, c.geom2)
            ]
            for side in (0, 1):
                if names[side] not in ours:
                    continue
                mujoco.mj_contactForce(model, data, k, wrench)
                # the contact frame's rows: normal (from geom1 to geom2), two tangents;
                # the force acts on geom2 along +normal, on geom1 against it
                force = c.frame.reshape(3, 3).T @ wrench[:3]
                force = -force if side == 0 else force
                geom = names[side][len(PREFIX) :]
                found.append(
                    HandContact(
                        geom=geom,
                        body=geom.rsplit("/", 1)[0],
                        other=names[1 - side],
                        depth=float(-c.dist),
                        force=force,
                        position=np.array(c.pos),
                    )
                )
        return found


# ---------------------------------------------------------------------- helpers


def _key(block: Mapping, key: str, file: str | None, where: str = "hand"):
    if not isinstance(block, Mapping) or key not in block:
        raise InputError(
            f"{where}.{key}", "a value", None if not isinstance(block, Mapping) else "nothing", file
        )
    return block[key]


def _vector(block: Mapping, name: str, size: int, file: str | None, *, key: str) -> np.ndarray:
    value = block.get(name) if isinstance(block, Mapping) else None
    try:
        out = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        out = None
    if out is None or out.shape != (size,) or not np.all(np.isfinite(out)):
        raise InputError(key, f"{size} finite numbers", value, file)
    return out


def _wxyz(xyzw: np.ndarray) -> np.ndarray:
    return np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])


def _id(model, kind, name: str) -> int:
    import mujoco

    index = mujoco.mj_name2id(model, kind, name)
    if index < 0:
        raise InputError(
            "hand", f"the hand's {kind.name[6:].lower()} {name!r} in the MuJoCo model", "nothing"
        )
    return index


def _frame_links(urdf: Path) -> dict[str, str]:
    """Every URDF frame name (link or joint) -> the link whose origin it is.

    A URDF joint's frame is its child link's frame, so a joint name maps to its child.
    """
    try:
        root = ET.parse(urdf).getroot()
    except ET.ParseError as exc:
        raise InputError("hand.urdf", "a URDF (XML)", str(exc), str(urdf)) from None
    links = {link.get("name"): link.get("name") for link in root.iter("link")}
    for joint in root.iter("joint"):
        child = joint.find("child")
        if child is not None and joint.get("name"):
            links.setdefault(joint.get("name"), child.get("link"))
    return links


def _digits(spec, root) -> dict[str, list[str]]:
    """The root's child chains: {first link: [its links, root to leaf order]}."""
    digits: dict[str, list[str]] = {}
    for first in root.bodies:
        chain = []
        stack = [first]
        while stack:
            body = stack.pop()
            chain.append(body.name)
            stack.extend(body.bodies)
        digits[first.name] = chain
    return digits
