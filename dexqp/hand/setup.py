"""The hand in a grasp problem: its start, its kinematics for the step QP, its relaxation.

A :class:`HandSetup` places a hand (a :class:`dexqp.hand.model.Hand`) at an approach
pose in a preshape; its fingertips, projected onto the object, are the initial
sites (paper section 1, Figure 1-1), one per finger, named after the finger.
Inverse kinematics then puts each fingertip on its site.

In every migration step the hand contributes its terms to the step QP (the paper's
"linear superposition" of the manipulator's prerogative with the object's, section
2.4): fingertip coupling, manipulability residual, damping, joint and torque limits.
They are built in :mod:`dexqp.planning.terms` (``FingertipCoupling``,
``ManipulabilityResidual``, ``HandDamping``, ``JointLimits``, ``TorqueLimits``) from
what this module provides: the fingers, their kinematics and the manipulability
error of :mod:`dexqp.hand.manipulability`. The coupling there is a heavily weighted
penalty rather than an equality: at a joint limit an equality can make the QP
infeasible, and the relaxation below restores the contact exactly anyway.

Approach. With ``approach = "given"`` the palm pose is the user's. With ``"auto"``
(:mod:`dexqp.planning.approach` picks the pose) the palm pose may be left out
(``palm_position = None``); the sampler places the palm on rays from the object's
centre with its *approach axis* (:meth:`HandSetup.axis`, palm frame) pointing at the
centre. The axis is ``approach_axis`` when given, else the direction from the palm
frame to the mean preshaped fingertip, ``g / |g|`` with ``g = mean_f p_f`` in the palm
frame (:meth:`HandSetup.palm_tips`): the way the preshaped fingers reach, for any hand.

After an accepted step the hand frame relaxes (paper 2.0: "the relaxation of the
hand frame following a planned excursion"): inverse kinematics with the palm free
(:func:`dexqp.hand.ik.solve_ik`) re-solves palm and joints onto the new sites; a
step whose sites the hand cannot reach within ``reach_tolerance`` is rejected.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from dexqp import limits as L
from dexqp.errors import InputError, SingularJacobian
from dexqp.hand.clearance import ClearanceSettings, HandClearance, Seating, seat_hand
from dexqp.hand.ik import DEFAULT_IK_SOLVER, IKResult, solve_ik
from dexqp.hand.joint_margin import joint_margin_residual
from dexqp.hand.manipulability import (
    FingerDemand,
    HandManipulability,
    ManipulabilityResidual,
    hand_manipulability,
    manipulability_residual,
)
from dexqp.hand.model import Hand

#: the values of ``HandSetup.approach``
APPROACHES = ("given", "auto")


#: site sets whose clearance constraints :meth:`HandSetup.constraints` keeps
CONSTRAINT_MEMO = 4
#: seatings :meth:`HandSetup.seat` keeps: the automatic approach seats each pose it
#: chooses, and the plan from that pose starts by seating the hand there again
SEAT_MEMO = 8
_SEATS: dict = {}


def clear_seat_memo() -> None:
    """Forget the seatings :meth:`HandSetup.seat` keeps (for timings that must not reuse
    another run's seats)."""
    _SEATS.clear()


def _point_key(p) -> tuple:
    """Everything of a SurfacePoint that :func:`seat_hand` reads (the frame, its
    derivatives, the patch a move starts from), as bytes."""
    arrays = (p.position, p.normal, p.t1, p.t2, p.curvatures, p.dp, p.dn, p.dt1, p.dt2)
    patch = p.patch if isinstance(p.patch, tuple) else (p.patch,)
    return tuple(np.asarray(a, dtype=float).tobytes() for a in arrays) + tuple(
        np.asarray(v).tobytes() if isinstance(v, np.ndarray) else repr(v) for v in patch
    )


def _seat_key(setup, q, points, surface, free) -> tuple:
    """The inputs of one :func:`seat_hand` call of :meth:`HandSetup.seat`."""
    return (
        id(setup.hand),
        id(surface),
        np.asarray(q, dtype=float).tobytes(),
        tuple(_point_key(p) for p in points),
        None if free is None else np.asarray(free, dtype=bool).tobytes(),
        setup.fingers,
        setup.clearance,
        setup.ik_solver,
        float(setup.reach_tolerance),
        setup.palm,
    )


@dataclass(frozen=True)
class HandSetup:
    """A hand, its approach and what the planner asks of it.

    Attributes:
        hand: the hand model.
        palm_position: (3,) [m] approach position of the palm in the object frame, or
            None (only with ``approach = "auto"``: the approach search picks it).
        palm_quaternion_xyzw: (4,) approach orientation of the palm.
        preshape: finger joint values, by name (missing joints: 0, clipped to limits).
        fingers: the fingers that make sites (default: all); site i is finger i.
        manipulability_weight: lambda_m of the step objective (>= 0; 0 switches the
            manipulator's prerogative off).
        task_priority: kappa of the exact penalty ``kappa sum_j w_j delta_j`` added to the
            merit (and ``kappa sum_j w_j sigma_j`` to the QP): with kappa above the
            manipulability's marginal gain the task is met exactly, not traded away.
        contact_force: F [N], the nominal normal force of each fingertip (> 0).
        task_velocities: ``{finger: (K, 3)}`` [m/s] fingertip velocities the task asks
            for (object frame): direction ``v / |v|``, speed ``|v|``.
        task_forces: ``{finger: (L, 3)}`` [N] fingertip forces the task asks for (object
            frame), on top of the contact's own directions.
        palm: "free" (the hand frame moves and relaxes) or "fixed".
        reach_tolerance: [m] a fingertip farther than this from its site is unreachable.
        ik_solver: QP backend of the inverse kinematics (default
            :data:`dexqp.hand.ik.DEFAULT_IK_SOLVER`, clarabel, whatever else is installed).
        urdf: the URDF path as given (for the result); default the description's.
        approach: "given" (plan from the palm pose above) or "auto" (sample palm poses
            around the object and plan from the best: :mod:`dexqp.planning.approach`;
            a given pose is one more candidate there).
        approach_axis: (3,) the palm-frame direction that points at the object, or None
            for the direction to the mean preshaped fingertip (:meth:`axis`).
        approach_candidates: with ``"auto"``, how many palm poses (best score first)
            planning tries at most before it reports the best failure (>= 1).
        clearance: what a valid configuration keeps (pads facing the object, links
            outside it: :mod:`dexqp.hand.clearance`), or None to plan with the fingertip
            frames only.
        joint_margin: g [rad] of :mod:`dexqp.hand.joint_margin` (>= 0, default 0: off):
            each finger's manipulability residual gets the rows
            ``max(0, g - d_k) / g`` of its joints (d_k the distance to the nearer limit),
            so that the planner keeps the joints at least g off their limits where it can.
    """

    hand: Hand
    palm_position: tuple[float, float, float] | None = None
    palm_quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    preshape: Mapping[str, float] = field(default_factory=dict)
    fingers: tuple[str, ...] | None = None
    manipulability_weight: float = 1.0
    task_priority: float = 1.0
    contact_force: float = 1.0
    task_velocities: Mapping[str, np.ndarray] = field(default_factory=dict)
    task_forces: Mapping[str, np.ndarray] = field(default_factory=dict)
    palm: str = "free"
    reach_tolerance: float = 1e-4
    ik_solver: str = DEFAULT_IK_SOLVER
    urdf: str | None = None
    approach: str = "given"
    approach_axis: tuple[float, float, float] | None = None
    approach_candidates: int = 4
    clearance: ClearanceSettings | None = field(default_factory=ClearanceSettings)
    joint_margin: float = 0.0

    def __post_init__(self):
        fingers = self.hand.finger_names if self.fingers is None else tuple(self.fingers)
        for f in fingers:
            if f not in self.hand.finger_names:
                raise InputError("hand.fingers", f"finger names of {self.hand.finger_names}", f)
        if len(set(fingers)) != len(fingers) or not fingers:
            raise InputError("hand.fingers", "distinct finger names, at least one", fingers)
        object.__setattr__(self, "fingers", fingers)
        for name in self.preshape:
            if name not in self.hand.joint_names:
                raise InputError(f"hand.preshape.{name}", f"a joint of {self.hand.name}", name)
        if self.palm not in ("free", "fixed"):
            raise InputError("hand.palm", '"free" or "fixed"', self.palm)
        if self.approach not in APPROACHES:
            raise InputError("hand.approach", '"auto" or "given"', self.approach)
        n = self.approach_candidates
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise InputError("hand.approach_candidates", "an integer >= 1", n)
        if self.palm_position is None and self.approach != "auto":
            raise InputError(
                "hand.palm_position",
                'the palm\'s approach position [x, y, z] [m] (or approach = "auto")',
                None,
            )
        if self.palm_position is not None:
            pos = np.asarray(self.palm_position, dtype=float).reshape(-1)
            if pos.shape != (3,) or not np.all(np.isfinite(pos)):
                raise InputError("hand.palm_position", "3 finite numbers [m]", self.palm_position)
            object.__setattr__(self, "palm_position", tuple(float(x) for x in pos))
        if self.approach_axis is not None:
            a = np.asarray(self.approach_axis, dtype=float).reshape(-1)
            if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.linalg.norm(a) > 0:
                raise InputError(
                    "hand.approach_axis", "a nonzero 3-vector (palm frame)", self.approach_axis
                )
            object.__setattr__(
                self, "approach_axis", tuple(float(x) for x in a / np.linalg.norm(a))
            )
        for key in ("manipulability_weight", "task_priority", "joint_margin"):
            v = getattr(self, key)
            if not np.isfinite(v) or v < 0:
                raise InputError(f"hand.{key}", "a finite number >= 0", v)
        object.__setattr__(
            self, "contact_force", L.CONTACT_FORCE.check("hand.contact_force", self.contact_force)
        )
        v = self.reach_tolerance
        if not np.isfinite(v) or v <= 0:
            raise InputError("hand.reach_tolerance", "a finite number > 0", v)
        for f, vel in self.task_velocities.items():
            if f not in fingers:
                raise InputError(f"hand.task_velocities.{f}", f"one of {fingers}", f)
            V = np.asarray(vel, dtype=float).reshape(-1, 3)
            if not np.all(np.isfinite(V)) or np.any(np.linalg.norm(V, axis=1) == 0):
                raise InputError(f"hand.task_velocities.{f}", "nonzero velocities [m/s]", vel)
        for f, forces in self.task_forces.items():
            if f not in fingers:
                raise InputError(f"hand.task_forces.{f}", f"one of {fingers}", f)
            if not np.all(np.isfinite(np.asarray(forces, dtype=float))):
                raise InputError(f"hand.task_forces.{f}", "finite forces [N]", forces)

    @property
    def rows(self) -> list[int]:
        """Indices of :attr:`fingers` in the hand's finger order."""
        return [self.hand.finger_names.index(f) for f in self.fingers]

    def preshape_joints(self) -> np.ndarray:
        """theta (m,) [rad] of the preshape (missing joints 0, clipped to the limits)."""
        theta = np.zeros(self.hand.m)
        for name, value in self.preshape.items():
            theta[self.hand.joint_names.index(name)] = value
        return np.clip(theta, self.hand.lower, self.hand.upper)

    def approach_configuration(self) -> np.ndarray:
        """q (7 + m,) of the approach pose in the preshape (joints clipped to limits).

        Raises :class:`InputError` (key ``hand.palm_position``) when no pose is set
        (``approach = "auto"`` before the approach search has picked one)."""
        if self.palm_position is None:
            raise InputError(
                "hand.palm_position",
                'a palm pose: with approach = "auto" dexqp.plan searches for one '
                "(dexqp.planning.approach.approach_candidates lists the poses)",
                None,
            )
        return self.configuration(self.palm_position, self.palm_quaternion_xyzw)

    def configuration(self, palm_position, palm_quaternion_xyzw) -> np.ndarray:
        """q (7 + m,) with the palm at a pose [m] and the fingers in the preshape."""
        return self.hand.configuration(palm_position, palm_quaternion_xyzw, self.preshape_joints())

    def palm_tips(self) -> np.ndarray:
        """(n, 3) [m] the site-making fingertips in the palm frame, in the preshape."""
        return self.fingertips(self.configuration((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))

    def axis(self) -> np.ndarray:
        """(3,) unit approach axis in the palm frame: ``approach_axis`` if given, else
        ``g / |g|`` with ``g`` the mean of :meth:`palm_tips` (the preshaped fingers'
        reach). Raises :class:`InputError` (``hand.approach_axis``) when ``g = 0``."""
        if self.approach_axis is not None:
            return np.asarray(self.approach_axis, dtype=float)
        g = self.palm_tips().mean(axis=0)
        norm = float(np.linalg.norm(g))
        if not norm > 1e-9:
            raise InputError(
                "hand.approach_axis",
                "a palm-frame direction (the mean preshaped fingertip is at the palm origin)",
                None,
            )
        return g / norm

    def at_pose(self, palm_position, palm_quaternion_xyzw) -> HandSetup:
        """A copy placed at a given palm pose (``approach = "given"``)."""
        return replace(
            self,
            palm_position=tuple(float(x) for x in palm_position),
            palm_quaternion_xyzw=tuple(float(x) for x in palm_quaternion_xyzw),
            approach="given",
        )

    def fingertips(self, q: np.ndarray) -> np.ndarray:
        """(n, 3) [m] positions of the site-making fingertips at q."""
        return self.hand.fingertip_positions(q)[self.rows]

    def constraints(self, surface, normals) -> HandClearance | None:
        """The clearance constraints on ``surface`` for sites with outward ``normals``
        (n, 3), or None (``clearance`` off, or no surface given).

        Memoised on (surface, normals) for the last :data:`CONSTRAINT_MEMO` site sets:
        the relaxation onto new sites and the next step's QP terms at those sites ask for
        the same constraints, and the object's memo of its last values
        (:meth:`HandClearance._parts`) then serves both (the values are functions of q,
        so the answers are the same)."""
        if self.clearance is None or surface is None:
            return None
        normals = np.array(normals, dtype=float).reshape(-1, 3)
        key = (id(surface), normals.tobytes())
        memo = self.__dict__.setdefault("_constraint_memo", {})
        hit = memo.get(key)
        if hit is not None and hit.surface is surface:
            memo[key] = memo.pop(key)  # the most recent last
            return hit
        cons = HandClearance(self.hand, surface, self.fingers, normals, self.clearance)
        if len(memo) >= CONSTRAINT_MEMO:
            memo.pop(next(iter(memo)))
        memo[key] = cons
        return cons

    def relax(
        self,
        q: np.ndarray,
        sites: np.ndarray,
        max_iterations: int = 100,
        surface=None,
        normals: np.ndarray | None = None,
    ) -> IKResult:
        """Inverse kinematics from q that puts each fingertip on its site (n, 3) [m]; with
        the object's ``surface`` and the sites' outward ``normals`` (n, 3) (located on the
        surface when None) under the :meth:`constraints` as well. Pads with a radius
        (``pad_radius``) touch their sites: their centres go to ``p + rho n``
        (:meth:`dexqp.hand.model.Hand.pad_targets`; without normals, to the sites)."""
        pads = bool(np.any(self.hand.pad_radii > 0))
        if surface is not None and normals is None and (self.clearance is not None or pads):
            normals = np.array([surface.locate(p).normal for p in np.asarray(sites)])
        centres = np.asarray(sites, dtype=float)
        if pads and normals is not None:  # the pads' centres off the sites (ik docstring)
            centres = self.hand.pad_targets(sites, normals, self.fingers)
        targets = {f: centres[i] for i, f in enumerate(self.fingers)}
        return solve_ik(
            self.hand,
            q,
            targets,
            palm=self.palm,
            solver=self.ik_solver,
            tolerance=0.1 * self.reach_tolerance,
            max_iterations=max_iterations,
            constraints=self.constraints(surface, normals),
            pads=pads,
        )

    def seat(self, q: np.ndarray, points, surface, free=None, max_iterations: int = 300) -> Seating:
        """The hand on the sites ``points`` (SurfacePoints) from q: with ``clearance``, in a
        valid configuration with the ``free`` sites sliding along ``surface``
        (:func:`dexqp.hand.clearance.seat_hand`); without, the plain :meth:`relax`."""
        if self.clearance is None:
            ik = self.relax(
                q,
                np.stack([p.position for p in points]),
                max_iterations,
                normals=np.stack([p.normal for p in points]),
            )
            return Seating(ik.q, tuple(points), ik.residuals, 0.0, ik.iterations, ik.converged)
        key = _seat_key(self, q, points, surface, free)
        hit = _SEATS.get(key)
        if hit is not None:
            seat, cap, (hand, surf) = hit
            # a run that stopped before its cap is the run of any cap that lets it finish
            if (
                hand() is self.hand
                and surf() is surface
                and (
                    max_iterations == cap
                    or (seat.iterations < cap and seat.iterations <= max_iterations)
                )
            ):
                return replace(seat, q=seat.q.copy())
        seat = seat_hand(
            self.hand,
            q,
            points,
            surface,
            self.fingers,
            free=free,
            settings=self.clearance,
            solver=self.ik_solver,
            tolerance=0.1 * self.reach_tolerance,
            max_iterations=max_iterations,
            palm=self.palm,
        )
        if len(_SEATS) >= SEAT_MEMO:
            _SEATS.pop(next(iter(_SEATS)))
        # weak references: the memo must not keep a batch's meshes alive after their plans
        refs = (weakref.ref(self.hand), weakref.ref(surface))
        _SEATS[key] = (replace(seat, q=seat.q.copy()), max_iterations, refs)
        return seat

    def demands(self, points, mu: float) -> dict[str, FingerDemand]:
        """What the task asks of each finger at its site (:class:`FingerDemand`).

        Memoised on the site objects (SurfacePoints are immutable): a step's candidate
        sites are asked for again by the next step's QP terms."""
        key = (tuple(id(p) for p in points), mu)
        memo = self.__dict__.setdefault("_demand_memo", {})
        if key in memo:
            return memo[key][1]
        out = self._demands(points, mu)
        if len(memo) >= 8:
            memo.pop(next(iter(memo)))
        memo[key] = (tuple(points), out)  # the points are kept alive with their ids
        return out

    def _demands(self, points, mu: float) -> dict[str, FingerDemand]:
        out = {}
        for f, p in zip(self.fingers, points):
            V = np.asarray(self.task_velocities.get(f, np.zeros((0, 3))), float).reshape(-1, 3)
            speeds = np.linalg.norm(V, axis=1)
            dirs = V / speeds[:, None] if len(V) else V
            out[f] = FingerDemand(
                p.normal,
                p.t1,
                p.t2,
                mu,
                force=self.contact_force,
                velocity_directions=dirs,
                speeds=speeds,
                task_forces=np.asarray(self.task_forces.get(f, np.zeros((0, 3))), float),
            )
        return out

    def finger_terms(self, q: np.ndarray, points, mu: float, residuals: bool = True):
        """Per site, ``(J_f (3, m_f), dJ_f (3, m_f, nv), residual or None)`` at q: the
        finger-only Jacobian, its derivative and the manipulability residual with
        ``dr/dq``. Memoised on (q, the site objects): the candidate that a step accepts is
        evaluated here, and the next step's QP terms reuse it.

        Raises :class:`SingularJacobian` naming the finger.
        """
        q = np.asarray(q, dtype=float)
        key = (q.tobytes(), tuple(id(p) for p in points), mu, residuals)
        memo = self.__dict__.setdefault("_terms_memo", {})
        if key in memo:
            return memo[key][1]
        hand = self.hand
        kin = hand.kinematics(q)
        demands = self.demands(points, mu) if residuals else {}
        out = []
        for i_f, f in zip(self.rows, self.fingers):
            fin = hand.fingers[i_f]
            jidx = list(fin.joint_indices)
            J = kin.jacobians[i_f][:, list(fin.v_indices)]  # (3, m_f)
            dJ = hand.finger_jacobian_derivative(q, f)  # (3, m_f, nv)
            res = None
            if residuals:
                try:
                    res = manipulability_residual(
                        J, demands[f], dJ, hand.effort[jidx], hand.velocity_limit[jidx]
                    )
                except SingularJacobian as exc:
                    raise SingularJacobian(f"finger {f}: {exc}") from None
                if self.joint_margin > 0:
                    res = _with_joint_margin(res, q, hand, fin, self.joint_margin)
            out.append((J, dJ, res))
        if len(memo) >= 4:
            memo.pop(next(iter(memo)))
        memo[key] = (tuple(points), out)  # the points are kept alive with their ids
        return out

    def error(self, q: np.ndarray, points, mu: float) -> float:
        """``lambda_m sum_f |r_f|^2`` at q, from :meth:`finger_terms` (0 if lambda_m = 0)."""
        if self.manipulability_weight == 0:
            return 0.0
        terms = self.finger_terms(q, points, mu)
        return self.manipulability_weight * sum(res.error for _, _, res in terms)

    def manipulability(self, q, points, mu: float, derivatives: bool = False) -> HandManipulability:
        """The hand's manipulability residual at q for the sites ``points``."""
        return hand_manipulability(self.hand, q, self.demands(points, mu), derivatives)


def _with_joint_margin(res: ManipulabilityResidual, q, hand: Hand, fin, margin: float):
    """The finger's residual with the joint-margin rows l (m_f,) of
    :func:`dexqp.hand.joint_margin.joint_margin_residual` appended: ``dl/dq`` on the joints'
    tangent columns (``fin.v_indices``), no dependence on the site's frame."""
    jidx = list(fin.joint_indices)
    theta = hand.joints(q)[jidx]
    value, slope = joint_margin_residual(theta, hand.lower[jidx], hand.upper[jidx], margin)
    m = len(jidx)
    dl_dq = None
    if res.dr_dq is not None:
        dl_dq = np.zeros((m, res.dr_dq.shape[1]))
        dl_dq[np.arange(m), list(fin.v_indices)] = slope
        dl_dq = np.concatenate([res.dr_dq, dl_dq], axis=0)
    zeros = np.zeros((m, 3))
    return replace(
        res,
        r=np.concatenate([res.r, value]),
        dr_dq=dl_dq,
        dr_dn=np.concatenate([res.dr_dn, zeros]),
        dr_dt1=np.concatenate([res.dr_dt1, zeros]),
        dr_dt2=np.concatenate([res.dr_dt2, zeros]),
    )


def finger_report(setup: HandSetup, q: np.ndarray, points, mu: float) -> dict:
    """Per finger: Yoshikawa measure [m^3], manipulability error ``|r_f|^2`` (unweighted),
    utilisations, sufficient; and the hand's total error ``sum_f |r_f|^2``."""
    from dexqp.hand.manipulability import yoshikawa

    hm = setup.manipulability(q, points, mu)
    fingers = {}
    for f, res in zip(hm.fingers, hm.residuals):
        fingers[f] = {
            "yoshikawa": float(yoshikawa(setup.hand.finger_jacobian(q, f))),
            "error": res.error,
            "force_utilisation": res.force_utilisation.tolist(),
            "velocity_utilisation": res.velocity_utilisation.tolist(),
            "task_force_utilisation": res.task_force_utilisation.tolist(),
            "sufficient": res.sufficient,
        }
    return {"error": hm.error, "sufficient": hm.sufficient, "fingers": fingers}


def hand_segments(hand: Hand, q: np.ndarray) -> list[np.ndarray]:
    """Polylines (k, 3) [m] of the hand at q for drawing: per finger, palm origin,
    each joint of the finger, then the fingertip."""
    palm = hand.palm_pose(q).position  # also the kinematics of q into hand.data
    out = []
    for f in hand.fingers:
        pts = [palm]
        for name in f.joints:
            jid = hand.model.getJointId(name)
            pts.append(np.array(hand.data.oMi[jid].translation))
        pts.append(np.array(hand.data.oMf[f.frame_id].translation))
        out.append(np.array(pts))
    return out
