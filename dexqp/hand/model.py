"""The hand: a URDF on Pinocchio with a free-flying palm, described by a TOML file.

A *hand description* (TOML, see docs/hand.md) names a URDF (path relative to the
description file), the fingers, for each finger its fingertip frame and its
joints, and optionally a palm frame. Another hand is another file, not code.

The Pinocchio model gets a free-flyer root joint, so that the palm (the URDF's
root link) can be placed in the object frame. Configuration and tangent:

    q  = [p_palm (3) [m], quat_palm (4) (x, y, z, w), theta (m) [rad]]     (7 + m,)
    dq = [v_palm (3) [m], w_palm (3) [rad], dtheta (m) [rad]]              (6 + m,)

with Pinocchio's own conventions: ``integrate(q, dq)`` moves the palm placement
``oMp <- oMp exp6(dq[:6])`` (a twist in the *palm* frame) and the finger joints
``theta <- theta + dq[6:]``.

The fingertip point of finger f is ``p_f(q) = oMf(q).translation`` [m] in the object
(world) frame. Its position Jacobian is the linear part of the frame Jacobian in
LOCAL_WORLD_ALIGNED, ``J_f = d p_f / d dq`` (3, 6 + m): object-frame rows, one column
per tangent coordinate, so that ``p_f(integrate(q, dq)) = p_f(q) + J_f dq + O(|dq|^2)``.
The finger-only block ``J_f[:, cols_f]`` (3, m_f) keeps the columns of the finger's
own joints (the palm held still): it is the J of the paper's section 2.3.

Pinocchio is imported by the methods that call it (first when a :class:`Hand` is
built), so importing this module, or the planner above it, does not load it.
"""

from __future__ import annotations

import difflib
import os
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dexqp.errors import InputError

if TYPE_CHECKING:
    import pinocchio as pin

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "FingerDescription",
    "HandDescription",
    "Finger",
    "PalmPose",
    "HandKinematics",
    "Hand",
    "load_hand",
    "tip_frames",
    "utah_mit_hand",
    "UTAH_MIT_DESCRIPTION",
]

#: The description shipped with the package (the URDF lies beside it).
UTAH_MIT_DESCRIPTION = Path(__file__).resolve().parents[1] / "data" / "hands" / "utah_mit.toml"

_TOP_KEYS = ("name", "urdf", "palm_frame", "fingers")
_FINGER_KEYS = ("tip_frame", "joints", "pad_normal", "pad_radius")


# ------------------------------------------------------------------ description


@dataclass(frozen=True)
class FingerDescription:
    """One finger of a description.

    Attributes:
        name: the finger's name (``index``).
        tip_frame: the URDF frame (link or joint name) at the fingertip pad centre.
        joints: the finger's joints (URDF names), or ``None`` for every 1-DOF joint
            on the chain from the root link to ``tip_frame``.
        pad_normal: (3,) unit axis of ``tip_frame`` that points out of the pad (into
            the object when the pad presses on it); default +z (dexqp.hand.clearance).
        pad_radius: rho [m], the radius of curvature of the pad at ``tip_frame``: the
            pad is the surface at rho around the pad centre ``c = x_tip - rho a``
            (``a`` the pad normal in the object frame), and the fingertip touches a
            site p with outward normal n where ``c = p + rho n`` (the point of the pad
            whose normal is -n; :meth:`Hand.pad_centres`). 0 (default): the contact is
            the frame point itself, ``x_tip = p``.
    """

    name: str
    tip_frame: str
    joints: tuple[str, ...] | None = None
    pad_normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    pad_radius: float = 0.0

    def __post_init__(self):
        if self.joints is not None:
            object.__setattr__(self, "joints", tuple(self.joints))
        r = self.pad_radius
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not (0.0 <= r < np.inf):
            raise InputError(f"fingers.{self.name}.pad_radius", "a finite number >= 0 [m]", r)
        object.__setattr__(self, "pad_radius", float(r))
        a = np.asarray(self.pad_normal, dtype=float).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.linalg.norm(a) > 0:
            raise InputError(f"fingers.{self.name}.pad_normal", "a nonzero 3-vector", a.tolist())
        object.__setattr__(self, "pad_normal", tuple(float(x) for x in a / np.linalg.norm(a)))


@dataclass(frozen=True)
class HandDescription:
    """What a hand description file says (paths resolved).

    Attributes:
        urdf: the URDF file (absolute, or relative to the working directory when
            built in Python).
        fingers: the fingers, in the order the file lists them.
        palm_frame: a frame that stands for the palm (default: the URDF's root link).
        name: a label (default: the URDF's robot name).
        file: the description file, or ``None`` if built in Python; error messages
            name it.
    """

    urdf: Path
    fingers: tuple[FingerDescription, ...]
    palm_frame: str | None = None
    name: str | None = None
    file: Path | None = None

    def __post_init__(self):
        object.__setattr__(self, "urdf", Path(self.urdf))
        object.__setattr__(self, "fingers", tuple(self.fingers))
        if self.file is not None:
            object.__setattr__(self, "file", Path(self.file))

    @classmethod
    def from_file(cls, path: str | Path) -> HandDescription:
        """Read a TOML hand description (docs/hand.md); raise InputError on bad input."""
        path = Path(path)
        if not path.is_file():
            raise InputError("", "an existing hand description file", str(path), file=str(path))
        try:
            with path.open("rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise InputError("", f"valid TOML ({exc})", file=str(path)) from None
        return cls.from_dict(data, base_dir=path.parent, file=path)

    @classmethod
    def from_dict(
        cls, data: Mapping, base_dir: str | Path = ".", file: str | Path | None = None
    ) -> HandDescription:
        """Build from a parsed description; ``urdf`` is resolved against ``base_dir``."""
        where = None if file is None else str(file)

        def bad(key, expected, got=None):
            return InputError(key, expected, got, file=where)

        if not isinstance(data, Mapping):
            raise bad("", "a table", data)
        for key in data:
            if key not in _TOP_KEYS:
                raise bad(key, f"one of the keys {', '.join(_TOP_KEYS)}", key)
        if "urdf" not in data:
            raise bad("urdf", "a path to a URDF file (relative to the description)")
        if not isinstance(data["urdf"], str) or not data["urdf"]:
            raise bad("urdf", "a path to a URDF file (a string)", data["urdf"])
        urdf = Path(base_dir) / data["urdf"]
        if not urdf.is_file():
            raise bad("urdf", "an existing URDF file (path relative to the description)", str(urdf))
        name = data.get("name")
        if name is not None and not isinstance(name, str):
            raise bad("name", "a string", name)
        palm = data.get("palm_frame")
        if palm is not None and (not isinstance(palm, str) or not palm):
            raise bad("palm_frame", "a frame name (a string)", palm)
        fingers_raw = data.get("fingers")
        if not isinstance(fingers_raw, Mapping) or not fingers_raw:
            raise bad("fingers", "a table of fingers ([fingers.NAME] with tip_frame)", fingers_raw)
        fingers = []
        for fname, entry in fingers_raw.items():
            key = f"fingers.{fname}"
            if not isinstance(entry, Mapping):
                raise bad(key, "a table with tip_frame and joints", entry)
            for k in entry:
                if k not in _FINGER_KEYS:
                    raise bad(f"{key}.{k}", f"one of the keys {', '.join(_FINGER_KEYS)}", k)
            tip = entry.get("tip_frame")
            if not isinstance(tip, str) or not tip:
                raise bad(f"{key}.tip_frame", "a frame name (a string)", tip)
            joints = entry.get("joints")
            if joints is not None:
                ok = isinstance(joints, list) and joints and all(isinstance(j, str) for j in joints)
                if not ok:
                    raise bad(f"{key}.joints", "a non-empty list of joint names", joints)
                joints = tuple(joints)
            pad = entry.get("pad_normal", (0.0, 0.0, 1.0))
            ok = isinstance(pad, (list, tuple)) and len(pad) == 3
            if not ok or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in pad
            ):
                raise bad(f"{key}.pad_normal", "3 numbers (a tip-frame axis)", pad)
            if not np.linalg.norm(np.asarray(pad, dtype=float)) > 0:
                raise bad(f"{key}.pad_normal", "a nonzero 3-vector", pad)
            radius = entry.get("pad_radius", 0.0)
            if (
                isinstance(radius, bool)
                or not isinstance(radius, (int, float))
                or not 0.0 <= radius < np.inf
            ):
                raise bad(f"{key}.pad_radius", "a finite number >= 0 [m]", radius)
            fingers.append(FingerDescription(str(fname), tip, joints, tuple(pad), float(radius)))
        return cls(urdf=urdf, fingers=tuple(fingers), palm_frame=palm, name=name, file=file)


# ------------------------------------------------------------------ results


@dataclass(frozen=True)
class Finger:
    """A finger resolved against the model.

    Attributes:
        name: the finger's name.
        tip_frame: fingertip frame name; ``frame_id`` its Pinocchio frame index.
        joints: the finger's joint names, in model order.
        q_indices: their indices in q (7 + m,).
        v_indices: their indices in dq (6 + m,): the columns of the finger-only block.
        joint_indices: their indices in the finger-joint vector theta (m,).
    """

    name: str
    tip_frame: str
    frame_id: int
    joints: tuple[str, ...]
    q_indices: tuple[int, ...]
    v_indices: tuple[int, ...]
    joint_indices: tuple[int, ...]

    @property
    def m(self) -> int:
        """Number of the finger's joints."""
        return len(self.joints)


@dataclass(frozen=True)
class PalmPose:
    """Placement of the palm (the URDF root link) in the object frame.

    ``position`` (3,) [m], ``rotation`` (3, 3) (columns: palm axes in the object
    frame), ``quaternion_xyzw`` (4,).
    """

    position: np.ndarray
    rotation: np.ndarray
    quaternion_xyzw: np.ndarray


@dataclass(frozen=True)
class HandKinematics:
    """Fingertip positions and Jacobians at one configuration.

    Attributes:
        q: the configuration (7 + m,).
        positions: (n_f, 3) fingertip positions in the object frame [m].
        jacobians: (n_f, 3, 6 + m) fingertip position Jacobians [m per unit dq].
        fingers: finger names, the order of the leading axis.
        centres: (n_f, 3) [m] pad centres ``c_f = x_f - rho_f a_f``
            (:meth:`Hand.pad_centres`; the fingertips where rho_f = 0).
        centre_jacobians: (n_f, 3, 6 + m) ``J_c = J_f + rho_f [a_f]x J_w`` (J_w the
            fingertip frame's angular Jacobian): ``dc = J_c dq``.
    """

    q: np.ndarray
    positions: np.ndarray
    jacobians: np.ndarray
    fingers: tuple[str, ...]
    centres: np.ndarray | None = None
    centre_jacobians: np.ndarray | None = None

    def __post_init__(self):
        if self.centres is None:
            object.__setattr__(self, "centres", self.positions)
        if self.centre_jacobians is None:
            object.__setattr__(self, "centre_jacobians", self.jacobians)


# ------------------------------------------------------------------ the hand


def _skews(x: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[x_i]x`` (n, 3, 3) of the rows of x (n, 3)."""
    S = np.zeros((x.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -x[:, 2], x[:, 1]
    S[:, 1, 0], S[:, 1, 2] = x[:, 2], -x[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -x[:, 1], x[:, 0]
    return S


def _parse_urdf(path: Path):
    """(Pinocchio model with a free-flyer root, None) or (None, the parser's reason).

    urdfdom, the parser under Pinocchio, prints its errors on the C-level stderr
    (``Error: ...`` and ``at line N in joint.cpp``) before Pinocchio raises; the file
    descriptor 2 is pointed at a temporary file around the parse, so that nothing but
    dexqp's one line reaches the terminal, and the first of those lines becomes the
    reason.
    """
    import pinocchio as pin

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as captured:
        os.dup2(captured.fileno(), 2)
        try:
            model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
            error = None
        except (RuntimeError, ValueError) as exc:
            model, error = None, exc
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        if model is not None:
            return model, None
        captured.seek(0)
        lines = captured.read().decode("utf-8", "replace").splitlines()
    said = [
        ln.strip().removeprefix("Error:").strip()
        for ln in lines
        if ln.strip() and not ln.strip().startswith("at line")
    ]
    own = str(error).splitlines()[0] if str(error) else type(error).__name__
    return None, own + (f": {said[0]}" if said else "")


def tip_frames(model) -> list[str]:
    """The frames at the leaves of the kinematic tree (no other frame has them as parent),
    e.g. the fingertips, in the model's order."""
    parents = {int(f.parentFrame) for f in model.frames}
    return [
        f.name
        for i, f in enumerate(model.frames)
        if i not in parents and f.name not in ("universe", "root_joint")
    ]


class Hand:
    """A hand model on Pinocchio with a free-flyer palm (see the module docstring).

    Built by :func:`load_hand`. ``model`` is the Pinocchio model; the hand keeps
    one ``pin.Data`` as scratch space, so a Hand must not be shared between threads.

    Attributes:
        description: the HandDescription it came from.
        model: ``pinocchio.Model`` with root joint ``root_joint`` (free-flyer).
        fingers: resolved :class:`Finger` s, in the description's order.
        joint_names: the m finger-joint (URDF) names in model order, which is the
            depth-first order of the URDF tree (the file order for our URDFs).
        lower, upper: (m,) joint limits [rad or m]; the free-flyer is unbounded.
        effort: (m,) torque limits [N m] (``inf`` where the URDF gives none).
        velocity_limit: (m,) joint-rate limits [rad/s] (``inf`` where none).
    """

    def __init__(self, description: HandDescription):

        self.description = description
        where = None if description.file is None else str(description.file)
        urdf = description.urdf
        if not urdf.is_file():
            raise InputError("urdf", "an existing URDF file", str(urdf), file=where)
        model, msg = _parse_urdf(urdf)
        if model is None:
            raise InputError("urdf", f"a URDF Pinocchio can read ({msg})", str(urdf), where)
        self.model = model
        self.data = model.createData()
        self.name = description.name or model.name
        for jid in range(2, model.njoints):
            if model.joints[jid].nq != 1 or model.joints[jid].nv != 1:
                raise InputError(
                    "urdf", "1-DOF joints only (revolute or prismatic)", model.names[jid], where
                )
        self.joint_names = tuple(model.names[2:])  # drop universe and root_joint
        self.m = len(self.joint_names)
        self.nq = model.nq
        self.nv = model.nv
        self.lower = np.array(model.lowerPositionLimit[7:], dtype=float)  # (m,)
        self.upper = np.array(model.upperPositionLimit[7:], dtype=float)  # (m,)
        inverted = np.flatnonzero(~(self.lower <= self.upper))  # NaN limits count too
        if inverted.size:
            i = int(inverted[0])
            raise InputError(
                "urdf",
                "joint limits with lower <= upper",
                f"joint {self.joint_names[i]}: lower {self.lower[i]:g} > upper "
                f"{self.upper[i]:g}"
                + (f" (and {inverted.size - 1} more)" if inverted.size > 1 else ""),
                where,
            )
        effort = np.array(model.effortLimit[6:], dtype=float)  # (m,) [N m]
        speed = np.array(model.velocityLimit[6:], dtype=float)  # (m,) [rad/s]
        self.effort = np.where(effort > 0, effort, np.inf)
        self.velocity_limit = np.where(speed > 0, speed, np.inf)
        self.palm_frame_id = self._frame_id(description.palm_frame, "palm_frame", where)
        self.fingers = self._resolve_fingers(where)
        self._by_name = {f.name: f for f in self.fingers}
        self.finger_names = tuple(f.name for f in self.fingers)

    # -------------------------------------------------------------- set-up

    def _frame_id(self, name: str | None, key: str, where: str | None) -> int | None:
        if name is None:
            return None
        if not self.model.existFrame(name):
            frames = sorted({f.name for f in self.model.frames} - {"universe", "root_joint"})
            closest = difflib.get_close_matches(name, frames, n=5, cutoff=0.0)
            tips = tip_frames(self.model)
            shown = ", ".join(tips[:12]) + (", ..." if len(tips) > 12 else "")
            raise InputError(
                key,
                f"a frame of the URDF (closest: {', '.join(closest)}; tip frames: {shown})",
                name,
                where,
            )
        return int(self.model.getFrameId(name))

    def _resolve_fingers(self, where: str | None) -> tuple[Finger, ...]:
        model = self.model
        owner: dict[str, str] = {}
        out = []
        for fd in self.description.fingers:
            key = f"fingers.{fd.name}"
            fid = self._frame_id(fd.tip_frame, f"{key}.tip_frame", where)
            chain = [j for j in model.supports[model.frames[fid].parentJoint] if j >= 2]
            chain_names = [model.names[j] for j in chain]
            if fd.joints is None:
                names = chain_names
                if not names:
                    raise InputError(
                        f"{key}.tip_frame",
                        "a frame moved by at least one joint",
                        fd.tip_frame,
                        where,
                    )
            else:
                names = list(fd.joints)
                for j in names:
                    if j not in self.joint_names:
                        shown = ", ".join(self.joint_names[:6]) + ", ..."
                        raise InputError(f"{key}.joints", f"joints of the URDF ({shown})", j, where)
                    if j not in chain_names:
                        raise InputError(
                            f"{key}.joints", f"joints on the chain to {fd.tip_frame}", j, where
                        )
                if len(set(names)) != len(names):
                    raise InputError(f"{key}.joints", "each joint once", names, where)
            for j in names:
                if j in owner:
                    raise InputError(
                        f"{key}.joints",
                        f"a joint in one finger only (also in {owner[j]})",
                        j,
                        where,
                    )
                owner[j] = fd.name
            ids = sorted(model.getJointId(j) for j in names)  # model order
            out.append(
                Finger(
                    name=fd.name,
                    tip_frame=fd.tip_frame,
                    frame_id=int(fid),
                    joints=tuple(model.names[j] for j in ids),
                    q_indices=tuple(int(model.joints[j].idx_q) for j in ids),
                    v_indices=tuple(int(model.joints[j].idx_v) for j in ids),
                    joint_indices=tuple(int(model.joints[j].idx_v) - 6 for j in ids),
                )
            )
        if len({f.name for f in out}) != len(out):
            raise InputError("fingers", "distinct finger names", [f.name for f in out], where)
        return tuple(out)

    # -------------------------------------------------------------- configuration

    def finger(self, name: str) -> Finger:
        """The finger called ``name`` (InputError listing the fingers if unknown)."""
        try:
            return self._by_name[name]
        except KeyError:
            raise InputError("finger", f"one of {', '.join(self.finger_names)}", name) from None

    def neutral(self) -> np.ndarray:
        """Palm at the origin, identity rotation, each joint at 0 clipped into its limits. (7+m,)"""
        import pinocchio as pin

        q = pin.neutral(self.model)
        q[7:] = np.clip(q[7:], self.lower, self.upper)
        return q

    def configuration(
        self,
        palm_position: Sequence[float] = (0.0, 0.0, 0.0),
        palm_quaternion_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
        joints: Sequence[float] | Mapping[str, float] | None = None,
        palm_rotation: np.ndarray | None = None,
    ) -> np.ndarray:
        """Assemble q (7 + m,) from a palm pose and joint values.

        Args:
            palm_position: (3,) [m] palm origin in the object frame.
            palm_quaternion_xyzw: (4,) palm orientation (normalised here).
            joints: (m,) values in ``joint_names`` order, or ``{name: value}`` (the
                others keep their neutral value), or None (neutral).
            palm_rotation: (3, 3) rotation matrix, used instead of the quaternion.
        """
        import pinocchio as pin

        q = self.neutral()
        q[:3] = np.asarray(palm_position, dtype=float).reshape(3)
        if palm_rotation is not None:
            quat = pin.Quaternion(np.asarray(palm_rotation, dtype=float).reshape(3, 3))
            q[3:7] = quat.coeffs()  # (x, y, z, w)
        else:
            qu = np.asarray(palm_quaternion_xyzw, dtype=float).reshape(4)
            norm = np.linalg.norm(qu)
            if not np.isfinite(norm) or norm == 0:
                raise InputError("palm.quaternion_xyzw", "a non-zero quaternion", qu.tolist())
            q[3:7] = qu / norm
        if isinstance(joints, Mapping):
            for name, value in joints.items():
                if name not in self.joint_names:
                    raise InputError("joints", f"joint names of {self.name}", name)
                q[7 + self.joint_names.index(name)] = float(value)
        elif joints is not None:
            theta = np.asarray(joints, dtype=float).reshape(-1)
            if theta.shape != (self.m,):
                raise InputError("joints", f"{self.m} joint values", theta.size)
            q[7:] = theta
        return q

    def joints(self, q: np.ndarray) -> np.ndarray:
        """The finger-joint values theta (m,) of q, in ``joint_names`` order."""
        return np.asarray(q, dtype=float)[7:].copy()

    def integrate(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``q (+) dq``: palm ``oMp exp6(dq[:6])`` (palm-frame twist), joints ``+ dq[6:]``."""
        import pinocchio as pin

        return pin.integrate(self.model, np.asarray(q, float), np.asarray(dq, float))

    def difference(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """The dq (6 + m,) with ``integrate(q0, dq) = q1``."""
        import pinocchio as pin

        return pin.difference(self.model, np.asarray(q0, float), np.asarray(q1, float))

    def within_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        """True if every finger joint lies in ``[lower - tol, upper + tol]``."""
        theta = np.asarray(q, float)[7:]
        return bool(np.all(theta >= self.lower - tol) and np.all(theta <= self.upper + tol))

    def tangent_bounds(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on dq (6 + m,) that keep ``integrate(q, dq)`` within the joint limits.

        ``lower - theta <= dq[6:] <= upper - theta``; the palm entries are +-inf.
        """
        theta = np.asarray(q, float)[7:]
        lo = np.concatenate([np.full(6, -np.inf), self.lower - theta])
        hi = np.concatenate([np.full(6, np.inf), self.upper - theta])
        return lo, hi

    # -------------------------------------------------------------- kinematics

    def _forward(self, q: np.ndarray, jacobians: bool) -> None:
        """Kinematics (and joint Jacobians) of q into ``self.data``; skipped when ``data``
        already holds them for the same q (the planner asks several times per step)."""
        import pinocchio as pin

        q = np.asarray(q, dtype=float)
        if q.shape != (self.nq,):
            raise InputError("q", f"a configuration of size {self.nq}", q.shape)
        last = getattr(self, "_last_q", None)
        if last is not None and (self._last_jac or not jacobians) and np.array_equal(last, q):
            return
        if jacobians:
            pin.computeJointJacobians(self.model, self.data, q)  # also does the kinematics
        else:
            pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        self._last_q, self._last_jac = q.copy(), jacobians

    def palm_pose(self, q: np.ndarray) -> PalmPose:
        """Placement of the palm frame (root link, or ``palm_frame``) in the object frame."""
        import pinocchio as pin

        self._forward(q, jacobians=False)
        if self.palm_frame_id is None:
            M = self.data.oMi[1]
        else:
            M = self.data.oMf[self.palm_frame_id]
        quat = pin.Quaternion(M.rotation).coeffs().copy()  # (x, y, z, w)
        return PalmPose(M.translation.copy(), M.rotation.copy(), quat)

    def fingertip_positions(self, q: np.ndarray) -> np.ndarray:
        """Fingertip positions p_f(q) in the object frame, (n_f, 3) [m]."""
        self._forward(q, jacobians=False)
        return np.array([self.data.oMf[f.frame_id].translation for f in self.fingers])

    def fingertip_position(self, q: np.ndarray, finger: str) -> np.ndarray:
        """Fingertip position of one finger, (3,) [m]."""
        return self.fingertip_positions(q)[self.finger_names.index(self.finger(finger).name)]

    def _tip_jacobian(self, f: Finger) -> np.ndarray:
        import pinocchio as pin

        J = pin.getFrameJacobian(self.model, self.data, f.frame_id, pin.LOCAL_WORLD_ALIGNED)
        return np.array(J[:3])  # (3, nv)

    def kinematics(self, q: np.ndarray) -> HandKinematics:
        """Fingertip positions (n_f, 3) [m] and Jacobians (n_f, 3, 6+m), and the pad
        centres with theirs (:class:`HandKinematics`), one pass."""
        import pinocchio as pin

        self._forward(q, jacobians=True)
        pos = np.array([self.data.oMf[f.frame_id].translation for f in self.fingers])
        jac = np.array([self._tip_jacobian(f) for f in self.fingers])
        rho = self.pad_radii
        if not np.any(rho > 0):
            return HandKinematics(np.array(q, float), pos, jac, self.finger_names)
        axes = self._pad_axes()
        cen, cjac = pos - rho[:, None] * axes, jac.copy()
        for i, f in enumerate(self.fingers):
            if rho[i] > 0:
                frame = pin.LOCAL_WORLD_ALIGNED
                Jw = np.array(pin.getFrameJacobian(self.model, self.data, f.frame_id, frame)[3:])
                cjac[i] += rho[i] * (_skews(axes[i : i + 1])[0] @ Jw)
        return HandKinematics(np.array(q, float), pos, jac, self.finger_names, cen, cjac)

    @cached_property
    def pad_radii(self) -> np.ndarray:
        """(n_f,) [m] rho_f of each finger (FingerDescription.pad_radius)."""
        radius = {fd.name: fd.pad_radius for fd in self.description.fingers}
        return np.array([radius.get(f.name, 0.0) for f in self.fingers], dtype=float)

    @cached_property
    def _pad_local(self) -> np.ndarray:
        local = {fd.name: fd.pad_normal for fd in self.description.fingers}
        return np.array([local.get(f.name, (0.0, 0.0, 1.0)) for f in self.fingers], dtype=float)

    def _pad_axes(self) -> np.ndarray:
        """(n_f, 3) pad normals a_f in the object frame at the last forward pass."""
        return np.array(
            [self.data.oMf[f.frame_id].rotation @ a for f, a in zip(self.fingers, self._pad_local)]
        )

    def pad_centres(self, q: np.ndarray) -> np.ndarray:
        """(n_f, 3) [m] the pad centres ``c_f = x_f - rho_f a_f`` at q: the fingertip
        touches a site p (outward normal n) on its pad when ``c_f = p + rho_f n``, at
        the pad's point ``c_f - rho_f n`` whose normal is -n (a pad of radius rho_f
        rolls on the object; FingerDescription.pad_radius). Where rho_f = 0 this is the
        fingertip."""
        pos = self.fingertip_positions(q)
        rho = self.pad_radii
        if not np.any(rho > 0):
            return pos
        return pos - rho[:, None] * self._pad_axes()

    def pad_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n_f, 3) [m] the pad centres ``c_f`` (:meth:`pad_centres`) and (n_f, 3) the pad
        normals ``a_f`` (object frame) at q, from one forward-kinematics pass."""
        pos = self.fingertip_positions(q)
        axes = self._pad_axes()
        return pos - self.pad_radii[:, None] * axes, axes

    def pad_targets(self, points, normals, fingers: Sequence[str] | None = None) -> np.ndarray:
        """(n, 3) [m] where the pad centres of ``fingers`` (default all) must be for
        their sites ``points`` (n, 3) with outward ``normals`` (n, 3): ``p + rho_f n``."""
        names = self.finger_names if fingers is None else tuple(fingers)
        rho = self.pad_radii[[self.finger_names.index(f) for f in names]]
        return np.asarray(points, dtype=float) + rho[:, None] * np.asarray(normals, dtype=float)

    def fingertip_jacobian(self, q: np.ndarray, finger: str) -> np.ndarray:
        """``J_f = d p_f / d dq`` (3, 6 + m), object-frame rows (LOCAL_WORLD_ALIGNED)."""
        f = self.finger(finger)
        self._forward(q, jacobians=True)
        return self._tip_jacobian(f)

    def finger_jacobian(self, q: np.ndarray, finger: str) -> np.ndarray:
        """Finger-only block ``J_f[:, v_indices]`` (3, m_f): palm held still."""
        f = self.finger(finger)
        return self.fingertip_jacobian(q, finger)[:, list(f.v_indices)]

    def fingertip_jacobian_derivative(self, q: np.ndarray, finger: str) -> np.ndarray:
        """``dJ[:, k, l] = d J_f[:, k] / d dq_l`` (3, 6 + m, 6 + m).

        Built from Pinocchio's joint Jacobian ``J^W = [A; B]`` of the tip's parent
        joint in the WORLD frame (spatial motions at the object origin). Its columns
        vary as ``d J^W_k / d dq_l = ad(J^W_l) J^W_k`` when joint(l) supports joint(k)
        (for the free-flyer, any pair of its own columns), else 0. The tip point has
        ``J_f = A - [p]x B``, so

            d J_f / d dq_l = dA_l - [p]x dB_l - [J_f[:, l]]x B.
        """
        import pinocchio as pin

        f = self.finger(finger)
        model = self.model
        self._forward(q, jacobians=True)
        joint = model.frames[f.frame_id].parentJoint
        JW = np.array(pin.getJointJacobian(model, self.data, joint, pin.WORLD))  # (6, nv)
        p = self.data.oMf[f.frame_id].translation.copy()  # [m]
        Jp = JW[:3] - pin.skew(p) @ JW[3:]  # (3, nv)
        cols, mask = self._chain_columns(joint)
        v, w = JW[:3, cols].T, JW[3:, cols].T  # (c, 3) linear and angular parts
        Sv, Sw, Sj = _skews(v), _skews(w), _skews(Jp[:, cols].T)  # (c, 3, 3)
        # ad(J_l) J_k = [w_l x v_k + v_l x w_k ; w_l x w_k], as [k, l, :]
        lin = np.einsum("lij,kj->kli", Sw, v) + np.einsum("lij,kj->kli", Sv, w)
        ang = np.einsum("lij,kj->kli", Sw, w)
        # d J_f[:, k] / d dq_l = dA - [p]x dB - [J_f[:, l]]x B_k
        sub = (lin - np.einsum("ij,klj->kli", pin.skew(p), ang)) * mask[..., None]
        sub -= np.einsum("lij,kj->kli", Sj, w)
        dJp = np.zeros((self.nv, self.nv, 3))
        dJp[np.ix_(cols, cols)] = sub
        return np.ascontiguousarray(dJp.transpose(2, 0, 1))  # (3, nv, nv)

    def _chain_columns(self, joint: int) -> tuple[np.ndarray, np.ndarray]:
        """(cols, mask) of the chain from the root to ``joint`` (memoised: the model's
        structure does not change): ``cols`` the tangent columns of the chain's joints,
        ``mask[k, l]`` whether column ``cols[k]`` varies with ``dq_cols[l]`` (joint(l)
        supports joint(k))."""
        memo = self.__dict__.setdefault("_chain_memo", {})
        hit = memo.get(joint)
        if hit is None:
            model = self.model
            owner = np.full(self.nv, -1)  # the joint each tangent column belongs to
            for j in model.supports[joint]:
                if j >= 1:
                    jm = model.joints[j]
                    owner[jm.idx_v : jm.idx_v + jm.nv] = j
            # only the chain's columns are nonzero: work on them, then scatter
            cols = np.flatnonzero(owner >= 0)
            own = owner[cols]
            hit = memo[joint] = (cols, own[:, None] >= own[None, :])
        return hit

    def finger_jacobian_derivative(self, q: np.ndarray, finger: str) -> np.ndarray:
        """``dJ[:, k, l] = d (J_f[:, v_indices])[:, k] / d dq_l``, (3, m_f, 6 + m).

        The derivative of the finger-only block along every tangent direction (palm
        rotation included: it turns the block in the object frame).
        """
        f = self.finger(finger)
        return self.fingertip_jacobian_derivative(q, finger)[:, list(f.v_indices), :]

    # -------------------------------------------------------------- output

    @cached_property
    def collision_model(self) -> pin.GeometryModel:
        """Collision geometry of the URDF (``pinocchio.buildGeomFromUrdf``)."""
        import pinocchio as pin

        urdf = str(self.description.urdf)
        return pin.buildGeomFromUrdf(self.model, urdf, pin.GeometryType.COLLISION)

    def state_dict(self, q: np.ndarray, sites: Mapping[str, str] | None = None) -> dict:
        """The ``hand`` block of the result JSON (docs/definitions.md).

        Args:
            q: configuration (7 + m,).
            sites: ``{finger: site name}``; fingers not named there are keyed by
                their own name.
        """
        pose = self.palm_pose(q)
        tips = self.fingertip_positions(q)
        sites = dict(sites or {})
        return {
            "urdf": str(self.description.urdf),
            "joint_names": list(self.joint_names),
            "q": [float(x) for x in self.joints(q)],
            "q_by_joint": dict(zip(self.joint_names, (float(x) for x in self.joints(q)))),
            "palm": {
                "position": [float(x) for x in pose.position],
                "quaternion_xyzw": [float(x) for x in pose.quaternion_xyzw],
            },
            "fingertips": {
                sites.get(f.name, f.name): {
                    "frame": f.tip_frame,
                    "finger": f.name,
                    "position": [float(x) for x in tips[i]],
                }
                for i, f in enumerate(self.fingers)
            },
        }

    def __repr__(self) -> str:
        return f"Hand({self.name!r}, fingers={list(self.finger_names)}, m={self.m})"


# ------------------------------------------------------------------ loading


def load_hand(description: HandDescription | str | Path) -> Hand:
    """A Hand from a HandDescription or from the path of a description file."""
    if not isinstance(description, HandDescription):
        description = HandDescription.from_file(description)
    return Hand(description)


def utah_mit_hand() -> Hand:
    """The Utah/MIT hand shipped with the package (``dexqp/data/hands/utah_mit.toml``)."""
    return load_hand(UTAH_MIT_DESCRIPTION)
