"""The outcome of a manipulation: the states it passed through and the events between them.

Frames (docs/manipulation.md): the *base frame* is the object frame at state 0; the
palm's pose is given in it and is held fixed while the object moves. Each state gives the
object's pose in the base frame, ``x_base = R x_object + p``; contacts are given in the
object frame (they move with the object).

JSON ``dexqp.manipulation/1`` (docs/definitions.md): ``schema``, ``status``, ``goal``,
``settings`` (the motion's steps, envelope and tolerances), ``weights``, ``model``,
``task``, ``events``, ``states``, plus ``relax`` (the requirement to relax when
``status`` is ``"relax_task"``), ``message`` and ``timing``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from dexqp.manipulation.motion import Motion, MSpaceWeights

SCHEMA = "dexqp.manipulation/1"
#: how a manipulation ends
STATUSES = ("reached", "relax_task", "max_events")
#: what an event does: rule 2 "move"s the object; rule 1 "migrate"s every site (no contact
#: system yet), or "lift"s a redundant finger, "relocate"s its site and "place"s it
KINDS = ("move", "migrate", "lift", "relocate", "place")
#: the Motion's fields written under ``goal``; the others go under ``settings``
GOAL_FIELDS = ("rotation_axis", "rotation_angle_deg", "translation", "wrench")


def _floats(v) -> list[float]:
    return [float(x) for x in np.asarray(v, dtype=float).reshape(-1)]


@dataclass(frozen=True)
class ObjectPose:
    """The object's pose in the base frame: ``x_base = R x_object + position``.

    Attributes:
        position: (3,) p [m].
        quaternion_xyzw: (4,) the rotation R as a unit quaternion (x, y, z, w), w >= 0.
    """

    position: np.ndarray
    quaternion_xyzw: np.ndarray

    @classmethod
    def from_matrix(cls, R, p) -> ObjectPose:
        """From a rotation matrix (3, 3) and a position (3,) [m]."""
        from scipy.spatial.transform import Rotation

        q = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat()  # x, y, z, w
        if q[3] < 0:
            q = -q
        return cls(np.asarray(p, dtype=float).copy(), q)

    def matrix(self) -> np.ndarray:
        """R (3, 3)."""
        from scipy.spatial.transform import Rotation

        return Rotation.from_quat(self.quaternion_xyzw).as_matrix()

    def to_dict(self) -> dict:
        return {
            "position": _floats(self.position),
            "quaternion_xyzw": _floats(self.quaternion_xyzw),
        }


@dataclass(frozen=True)
class ContactState:
    """A site touching the object, in the object frame.

    Attributes:
        site: the site's (finger's) name.
        position: (3,) p_i [m]; normal: (3,) outward n_i; tangents: (2, 3) t1_i, t2_i.
    """

    site: str
    position: np.ndarray
    normal: np.ndarray
    tangents: np.ndarray

    def to_dict(self) -> dict:
        return {
            "site": self.site,
            "position": _floats(self.position),
            "normal": _floats(self.normal),
            "tangents": [_floats(t) for t in np.asarray(self.tangents, dtype=float)],
        }


@dataclass(frozen=True)
class MSpacePoint:
    """A state's coordinates in the manipulation space (dexqp.manipulation.m_space), each
    in [0, 1], 1 best: stability xi, manipulability pi, proximity to the goal zeta; and
    the task's rank ``T = A xi + B pi + C zeta``."""

    xi: float
    pi: float
    zeta: float
    T: float

    def to_dict(self) -> dict:
        return {
            "xi": float(self.xi),
            "pi": float(self.pi),
            "zeta": float(self.zeta),
            "T": float(self.T),
        }


@dataclass(frozen=True)
class ManipulationState:
    """One state of the manipulation.

    Attributes:
        index: its position in :attr:`ManipulationResult.states`.
        progress: s in [0, 1], the fraction of the commanded motion done.
        object: the object's pose in the base frame.
        contacts: the sites touching the object (a lifted finger's is absent).
        q: the hand's joint angles [rad] by joint name.
        palm_position: (3,) [m] and palm_quaternion_xyzw (4,): the palm in the base frame.
        m_space: the state in M.
        fingertips: (site name -> (3,) [m]) every site-making finger in the base frame,
            lifted or not (for drawing and checks): a finger in contact by its pad's contact
            point ``c - rho n`` (pad centre c, the site's normal n), a lifted one by its
            fingertip frame; with pad radius 0 both are the fingertip frame.
    """

    index: int
    progress: float
    object: ObjectPose
    contacts: tuple[ContactState, ...]
    q: dict
    palm_position: np.ndarray
    palm_quaternion_xyzw: np.ndarray
    m_space: MSpacePoint
    fingertips: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "index": int(self.index),
            "progress": float(self.progress),
            "object": self.object.to_dict(),
            "contacts": [c.to_dict() for c in self.contacts],
            "hand": {
                "q": {str(k): float(v) for k, v in self.q.items()},
                "palm": {
                    "position": _floats(self.palm_position),
                    "quaternion_xyzw": _floats(self.palm_quaternion_xyzw),
                },
                "fingertips": {str(k): _floats(v) for k, v in self.fingertips.items()},
            },
            "m_space": self.m_space.to_dict(),
        }


@dataclass(frozen=True)
class ManipulationEvent:
    """One event: which rule fired, what it did, to which finger, and the state it led to.

    Attributes:
        index: its position in :attr:`ManipulationResult.events`.
        rule: 1 (restore the conditioning) or 2 (move the object).
        kind: one of :data:`KINDS`.
        finger: the finger lifted, relocated or placed, else None.
        state: the index of the state after the event.
        note: one line: why the rule fired (e.g. ``pi 0.08 < 0.1``).
    """

    index: int
    rule: int
    kind: str
    finger: str | None
    state: int
    note: str = ""

    def to_dict(self) -> dict:
        return {
            "index": int(self.index),
            "rule": int(self.rule),
            "kind": self.kind,
            "finger": self.finger,
            "state": int(self.state),
            "note": self.note,
        }


@dataclass(frozen=True)
class ManipulationResult:
    """The outcome of :func:`dexqp.manipulation.manipulate`.

    Attributes:
        status: "reached", "relax_task" (no rule improves the state) or "max_events".
        motion: the commanded motion; weights: the M-space weights.
        model: ``{friction, cone_edges, torque_scale, center_of_mass}``.
        task: ``{positive, negative}`` (6,) each [N], as in dexqp.result/1.
        events, states: the sequence (states[0] the initial grasp).
        relax: with "relax_task", the requirement the task must relax (one line).
        message: one line: what happened.
        timing: wall times [s] by phase (``grasp``, ``rules``, ``total``).
    """

    status: str
    motion: Motion
    weights: MSpaceWeights
    model: dict
    task: dict
    events: tuple[ManipulationEvent, ...]
    states: tuple[ManipulationState, ...]
    relax: str | None = None
    message: str = ""
    timing: dict = field(default_factory=dict)

    @property
    def reached(self) -> bool:
        return self.status == "reached"

    def gaits(self) -> int:
        """How many lift-and-place gaits the sequence holds (``place`` events)."""
        return sum(e.kind == "place" for e in self.events)

    def to_dict(self) -> dict:
        m = self.motion
        return {
            "schema": SCHEMA,
            "status": self.status,
            "goal": {
                "rotation_axis": _floats(m.rotation_axis),
                "rotation_angle_deg": float(m.rotation_angle_deg),
                "translation": _floats(m.translation),
                "wrench": None if m.wrench is None else _floats(m.wrench),
            },
            "settings": {  # the rest of the Motion: steps, envelope, tolerances
                f.name: getattr(m, f.name) for f in fields(m) if f.name not in GOAL_FIELDS
            },
            "weights": {"A": self.weights.A, "B": self.weights.B, "C": self.weights.C},
            "model": {
                "friction": float(self.model["friction"]),
                "cone_edges": int(self.model["cone_edges"]),
                "torque_scale": float(self.model["torque_scale"]),
                "center_of_mass": _floats(self.model["center_of_mass"]),
            },
            "task": {
                "positive": _floats(self.task["positive"]),
                "negative": _floats(self.task["negative"]),
            },
            "events": [e.to_dict() for e in self.events],
            "states": [s.to_dict() for s in self.states],
            "relax": self.relax,
            "message": self.message,
            "timing": {k: float(v) for k, v in self.timing.items()},
        }
