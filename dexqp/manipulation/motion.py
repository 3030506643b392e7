"""A commanded object motion and the weights of the manipulation space (paper section 4).

The motion is given in the *base frame*: the object frame at the start of the
manipulation (state 0), in which the hand's palm pose is expressed and held fixed while
the object moves (in-hand manipulation: the wrist does not move). The object's pose at
fraction ``s`` in [0, 1] of the motion is

    R(s) = Rot(a, s theta),       p(s) = c + s t - R(s) c

(``a`` the unit rotation axis, ``theta`` the angle [rad], ``t`` the translation [m],
``c`` the centre of mass in the object frame): a rotation about the axis through the
centre of mass, then the translation, so that the centre of mass moves along ``s t``.
A point ``x`` of the object (object frame) is at ``R(s) x + p(s)`` in the base frame.

Rule 2 advances ``s`` by at most ``step_deg`` of rotation and ``step_m`` of translation
per event. The *envelope* says how far the conditioning may fall before rule 1 fires:
the manipulability measure ``pi`` (:mod:`dexqp.manipulation.m_space`) below
``min_manipulability``, or a joint closer than ``min_joint_margin`` [rad] to a limit.

The manipulation space M (paper section 4): each state has a stability ``xi``, a
manipulability ``pi`` and a proximity to the goal ``zeta``, each in [0, 1] (1 best);
the task's weights rank states by ``T = A xi + B pi + C zeta``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexqp import limits as L
from dexqp.errors import InputError

#: the values of ``Motion.grasp_velocities`` (:mod:`dexqp.manipulation.initial_grasp`)
GRASP_VELOCITIES = ("auto", "motion", "task")


def _set(obj, name, value):
    object.__setattr__(obj, name, value)


def rotation_matrix(axis, angle_rad: float) -> np.ndarray:
    """Rodrigues: ``Rot(a, phi) = I + sin(phi) [a]x + (1 - cos(phi)) [a]x^2`` (3, 3), for a
    unit axis ``a``."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1.0 - np.cos(angle_rad)) * (K @ K)


@dataclass(frozen=True)
class Motion:
    """The commanded object motion of a manipulation task (the task file's ``[motion]``).

    Attributes:
        rotation_axis: (3,) axis through the centre of mass, base frame (normalised).
        rotation_angle_deg: theta [deg] about the axis (right-hand rule).
        translation: (3,) t [m] of the centre of mass, base frame.
        wrench: (6,) a commanded object wrench [N, N m] (force, then torque about the
            centre of mass, object frame) the contacts must also resist at every state,
            or None.
        step_deg: the most rotation one rule-2 event takes [deg].
        step_m: the most translation one rule-2 event takes [m].
        min_manipulability: the envelope: rule 1 fires when ``pi`` falls below it.
        min_joint_margin: the envelope: rule 1 fires when a joint comes closer than this
            to one of its limits [rad].
        min_hold_epsilon: the hold requirement of rule 1 beyond force closure: the contacts
            left when a finger is lifted must have a signed L1 epsilon of at least this
            [N per N of normal force] (:func:`dexqp.grasp.metrics.epsilon_l1`; 0: force
            closure alone).
        lift_hold: the passive-hold load L_lift [N per N] the contacts left when a finger
            is lifted must carry (their margin ``m(L_lift) >= 0``, docs/definitions.md,
            "Passive hold"; 0: not asked). The full-contact states keep the task's
            ``task.hold`` instead (rule 2's envelope and the placed grips).
        max_events: the most events (moves, lifts, migrations, places) before giving up
            (checked between rules: a gait's lift, relocate and place are not split).
        tolerance_deg, tolerance_m: the goal is reached when the remaining rotation and
            translation are within these [deg], [m].
        clearance: keep the hand's links out of the object (and its digits apart) while
            it moves, in every rule-2 step, relocation and hover (the task's
            ``hand`` clearance settings, :mod:`dexqp.hand.clearance`; nothing when the
            task turns them off). False: the fingers follow their sites whatever their
            links do (the states are then not a physically valid hand).
        grasp_candidates: N, the palm poses of the automatic approach the initial grasp
            is planned at and looked ahead from, the one rule 2 carries farthest taken
            (0: the planner's first converged pose;
            :mod:`dexqp.manipulation.initial_grasp`).
        grasp_lookahead: K, the rule-2 steps each initial grasp is looked ahead over
            (0: every step of the motion).
        grasp_velocities: the initial grasp's task velocities: "auto" (from the motion
            when the hand gives none), "motion" (always from the motion) or "task"
            (the hand's).
    """

    rotation_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    rotation_angle_deg: float = 0.0
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wrench: tuple[float, ...] | None = None
    step_deg: float = 5.0
    step_m: float = 0.005
    min_manipulability: float = 0.1
    min_joint_margin: float = 0.02
    min_hold_epsilon: float = 0.0
    lift_hold: float = 0.0
    max_events: int = 200
    tolerance_deg: float = 0.5
    tolerance_m: float = 5e-4
    clearance: bool = True
    grasp_candidates: int = 8
    grasp_lookahead: int = 0
    grasp_velocities: str = "auto"

    def __post_init__(self):
        axis = L.DIRECTION.vector("motion.rotation_axis", self.rotation_axis, 3)
        norm = float(np.linalg.norm(axis))
        if not norm > 0:
            raise InputError("motion.rotation_axis", "a nonzero 3-vector", self.rotation_axis)
        _set(self, "rotation_axis", tuple(float(x) for x in np.asarray(axis) / norm))
        _set(
            self,
            "rotation_angle_deg",
            L.ANGLE_DEG.check("motion.rotation_angle_deg", self.rotation_angle_deg),
        )
        _set(self, "translation", L.COORDINATE.vector("motion.translation", self.translation, 3))
        if self.wrench is not None:
            _set(self, "wrench", L.FORCE.vector("motion.wrench", self.wrench, 6))
        _set(self, "step_deg", L.STEP_DEG.check("motion.step_deg", self.step_deg))
        _set(self, "step_m", L.STEP_M.check("motion.step_m", self.step_m))
        _set(
            self,
            "min_manipulability",
            L.FRACTION.check("motion.min_manipulability", self.min_manipulability),
        )
        _set(
            self,
            "min_joint_margin",
            L.JOINT_MARGIN.check("motion.min_joint_margin", self.min_joint_margin),
        )
        _set(
            self,
            "min_hold_epsilon",
            L.THRESHOLD.check("motion.min_hold_epsilon", self.min_hold_epsilon),
        )
        _set(self, "lift_hold", L.THRESHOLD.check("motion.lift_hold", self.lift_hold))
        _set(self, "max_events", L.MAX_EVENTS.check("motion.max_events", self.max_events))
        _set(self, "tolerance_deg", L.STEP_DEG.check("motion.tolerance_deg", self.tolerance_deg))
        _set(self, "tolerance_m", L.STEP_M.check("motion.tolerance_m", self.tolerance_m))
        if not isinstance(self.clearance, (bool, np.bool_)):
            raise InputError("motion.clearance", "true or false", self.clearance)
        _set(self, "clearance", bool(self.clearance))
        _set(
            self,
            "grasp_candidates",
            L.GRASP_CANDIDATES.check("motion.grasp_candidates", self.grasp_candidates),
        )
        _set(
            self,
            "grasp_lookahead",
            L.GRASP_LOOKAHEAD.check("motion.grasp_lookahead", self.grasp_lookahead),
        )
        _set(
            self,
            "grasp_velocities",
            L.choice("motion.grasp_velocities", self.grasp_velocities, GRASP_VELOCITIES),
        )
        if self.rotation_angle_deg == 0.0 and not np.any(np.asarray(self.translation)):
            raise InputError("motion", "a nonzero rotation_angle_deg or translation", "no motion")

    @property
    def angle_rad(self) -> float:
        return float(np.deg2rad(self.rotation_angle_deg))

    def steps(self) -> int:
        """The fewest rule-2 events that cover the motion with the step limits:
        ``ceil(max(|theta| / step_deg, |t| / step_m))`` (at least 1)."""
        n_rot = abs(self.rotation_angle_deg) / self.step_deg
        n_tr = float(np.linalg.norm(self.translation)) / self.step_m
        return max(1, int(np.ceil(max(n_rot, n_tr) - 1e-9)))

    def pose(self, s: float, center_of_mass) -> tuple[np.ndarray, np.ndarray]:
        """``(R(s), p(s))``: the object's pose at fraction ``s`` of the motion (module
        docstring), (3, 3) and (3,) [m] in the base frame."""
        c = np.asarray(center_of_mass, dtype=float)
        R = rotation_matrix(self.rotation_axis, s * self.angle_rad)
        return R, c + s * np.asarray(self.translation) - R @ c

    def remaining(self, s: float) -> tuple[float, float]:
        """What is left of the motion at fraction s: ``(|1 - s| |theta|`` [deg],
        ``|1 - s| |t|`` [m])."""
        left = abs(1.0 - s)
        return left * abs(self.rotation_angle_deg), left * float(np.linalg.norm(self.translation))


@dataclass(frozen=True)
class MSpaceWeights:
    """The weights of ``T = A xi + B pi + C zeta`` (paper section 4), each >= 0, not all 0.

    Attributes:
        A: weight of the stability xi.
        B: weight of the manipulability pi.
        C: weight of the proximity to the goal zeta.
    """

    A: float = 1.0
    B: float = 1.0
    C: float = 1.0

    def __post_init__(self):
        for name in ("A", "B", "C"):
            _set(self, name, L.WEIGHT.check(f"motion.weights.{name}", getattr(self, name)))
        if self.A + self.B + self.C <= 0:
            raise InputError("motion.weights", "weights A, B, C not all zero", (0, 0, 0))

    def score(self, xi: float, pi: float, zeta: float) -> float:
        """``T = A xi + B pi + C zeta``."""
        return self.A * xi + self.B * pi + self.C * zeta
