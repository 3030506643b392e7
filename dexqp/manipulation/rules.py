"""The two rules of manipulation (paper section 4) on one state of the grip.

Frames (:mod:`dexqp.manipulation.motion`): the *base frame* is the object frame at state 0;
the palm's pose ``(x_palm, R_palm)`` is given in it and held fixed. At object pose
``(R, p)`` (``x_base = R x_object + p``) the palm's pose in the object frame is

    (R^T (x_palm - p),  R^T R_palm)

so that every computation on the object (its surface, the planner, the grasp metrics) is
done in the current object frame, where the contacts do not move.

The contact model (:meth:`Context.pad_target`): a finger whose pad has a radius rho_f
(``pad_radius``, :meth:`dexqp.hand.model.Hand.pad_centres`) touches its site p (outward
normal n, object frame) when its pad centre ``c_f = x_f - rho_f a_f`` is at ``p + rho_f n``;
the pad's point of contact is then ``c_f - rho_f n``. With rho_f = 0 both are the
fingertip frame on the site (a point contact).

Rule 2 (:func:`move`): the object advances one step ``s -> s + ds`` along the command; the
contact points stay fixed on the object at their sites (sticking on the object, object
frame), the pad centres at ``p_i + rho_f n_i``, and the fingers follow by inverse
kinematics (:func:`dexqp.hand.ik.solve_ik` with ``pads=True``, palm fixed, within the joint
limits) onto the targets ``R (p_i + rho_f n_i) + p`` seen from the fixed palm (computed in
the current object frame). The pad turns with its finger while its centre follows the
site: *rolling of the pad on the object is modelled; sliding is not*. With
``motion.clearance`` (:meth:`Context.constraints`) the IK carries the link rows of
:mod:`dexqp.hand.clearance` (every link outside the object by its margin, the pad links of
the fingers in contact by their allowance, the digits apart; not the pad cone, which the
rolling pads leave) and a step that leaves a violation above ``hand.reach_tolerance`` is
refused; the relocations are planned with the hand's clearance (its pad cone widened to
the largest angle a pad kept on its site has rolled to, :func:`rolled_cone`) and the placed
grip and the hover are checked against the same rows.

Rule 1 (:func:`relocations`, :func:`hold`): a finger may be lifted only if the contacts left
*alone* meet the hold requirement (:func:`hold`: force closure by the exact LP of
:func:`dexqp.grasp.metrics.force_closure`, a signed L1 epsilon of at least
``motion.min_hold_epsilon``, the passive-hold margin ``m(L_lift) >= 0`` at the lift's
load when the motion asks one (``motion.lift_hold = L_lift``) and, with a load or a
commanded wrench, contact forces in the friction cones that resist it with joint torques
within the efforts). Its
site is relocated by both prerogatives: the planner (:func:`dexqp.planning.planner.plan`)
with every other site fixed (``SiteSpec(fixed=True)``), the palm fixed at its pose in the
current object frame, the hand starting from the current joints, and the finger's site
starting at the *reset point*: the point of the object now at the base-frame position where
the finger was last placed (so that a finger gait winds the finger back by the motion it
followed). The relocated grip must meet the task (the planner's "converged": every
deficiency met in force closure, and the task's passive hold ``m(L) >= 0`` at ``L =
task.hold`` when it asks one, :meth:`Context.meets_task`).

Two stability requirements: the full-contact states (after every rule-2 step, every
placed grip) keep the task's passive hold ``m(task.hold) >= 0`` (rule 2's envelope,
:func:`dexqp.manipulation.sequence._envelope`, refuses a step that loses it, so rule 1
fires first); a lifted subset keeps its own, ``m(motion.lift_hold) >= 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from dexqp.errors import DexqpError, NumericalError
from dexqp.grasp.contact import Contacts
from dexqp.grasp.metrics import epsilon_l1, force_closure, wrench_points
from dexqp.hand.ik import solve_ik
from dexqp.manipulation import m_space
from dexqp.manipulation.motion import Motion, MSpaceWeights
from dexqp.manipulation.result import MSpacePoint

#: [m] a pad's contact point (the fingertip where rho = 0) farther than this from its site
#: has left it
REACH = 1e-4
#: [m] rule 2's IK tolerance: the planner's (0.1 hand.reach_tolerance), so that a moved
#: grip is one the planner accepts as a start
TIP_TOLERANCE = 1e-5
#: Gauss-Newton iterations of rule 2's IK (a 5 degree step takes a handful)
MOVE_ITERATIONS = 50
#: [m] the lifted pad hovers this far out along the new site's normal (relocate state): its
#: centre at ``p + (rho + HOVER) n``
HOVER = 0.005


def palm_in_object(R, p, palm_position, palm_rotation) -> tuple[np.ndarray, np.ndarray]:
    """The palm's pose in the object frame at object pose (R, p): ``(R^T (x - p), R^T R_p)``."""
    R = np.asarray(R, dtype=float)
    return R.T @ (np.asarray(palm_position, float) - np.asarray(p, float)), R.T @ np.asarray(
        palm_rotation, float
    )


def to_base(R, p, x) -> np.ndarray:
    """Object-frame points x (..., 3) in the base frame: ``R x + p``."""
    return np.asarray(x, dtype=float) @ np.asarray(R, float).T + np.asarray(p, float)


def site_velocity(motion: Motion, center, x, R) -> np.ndarray:
    """``dx/ds`` [m per unit s] of an object point x (object frame) under the motion, in the
    object frame at pose R: ``theta a x (x - c) + R^T t`` (R turns about a, so
    ``R^T a = a``)."""
    a = np.asarray(motion.rotation_axis, dtype=float)
    x = np.asarray(x, dtype=float)
    rot = motion.angle_rad * np.cross(a, x - np.asarray(center, float))
    return rot + np.asarray(R, float).T @ np.asarray(motion.translation, float)


#: the most step QPs of one relocation (the sphere example's converge in 10-15)
RELOCATION_ITERATIONS = 40
#: [rad] a joint this close to a limit may only move away from it (joint_rates)
AT_LIMIT = 0.05
#: [m^2 / rad^2] the damping of joint_rates
RATE_DAMPING = 1e-6


def joint_rates(J, v, theta, lower, upper) -> np.ndarray:
    """The finger's joint rates that follow the fingertip velocity v (3,): the damped
    least squares ``min |J thetadot - v|^2 + lambda |thetadot|^2`` (lambda =
    RATE_DAMPING) with a joint within AT_LIMIT [rad] of a limit allowed to move only away
    from it (scipy's bounded least squares), so that a joint resting at a limit the
    other joints can spare is not counted as driven into it."""
    from scipy.optimize import lsq_linear

    J = np.asarray(J, dtype=float)
    m = J.shape[1]
    A = np.vstack([J, np.sqrt(RATE_DAMPING) * np.eye(m)])
    b = np.concatenate([np.asarray(v, dtype=float), np.zeros(m)])
    lo = np.where(np.asarray(theta) - np.asarray(lower) <= AT_LIMIT, 0.0, -np.inf)
    hi = np.where(np.asarray(upper) - np.asarray(theta) <= AT_LIMIT, 0.0, np.inf)
    if np.all(np.isinf(lo)) and np.all(np.isinf(hi)):
        return np.linalg.lstsq(A, b, rcond=None)[0]
    return lsq_linear(A, b, bounds=(lo, hi)).x


def sub_setup(setup, fingers):
    """The hand setup with only ``fingers`` making sites (their task velocities and forces
    kept, the others' dropped)."""
    names = tuple(f for f in setup.fingers if f in set(fingers))
    return replace(
        setup,
        fingers=names,
        task_velocities={f: v for f, v in setup.task_velocities.items() if f in names},
        task_forces={f: v for f, v in setup.task_forces.items() if f in names},
    )


@dataclass(frozen=True)
class Grip:
    """One state of the manipulation (internal): the object at fraction s, the sites in
    contact (object frame), the hand's joints theta and, per finger, the base-frame point
    where it was last placed.

    Attributes:
        s: the fraction of the motion done.
        sites: ``{finger: SurfacePoint}`` of the fingers in contact, in the hand's order.
        theta: (m,) joint angles [rad].
        placed: ``{finger: (3,)}`` base-frame contact points at their last placement.
        tips: ``{finger: (3,)}`` object-frame contact points (:meth:`Context.tips`; the
            fingertip frames of lifted fingers).
    """

    s: float
    sites: dict
    theta: np.ndarray
    placed: dict
    tips: dict = field(default_factory=dict)


class Context:
    """What the rules need of the problem: the hand with its palm fixed, the frames, the
    contact model and the task."""

    def __init__(self, problem, motion: Motion, weights: MSpaceWeights, palm_q):
        from dexqp.planning.state import PlanContext

        self.problem = problem
        self.motion = motion
        self.weights = weights
        #: the clearance settings the rules keep (None: off, motion.clearance or the task's)
        self.clearance = problem.hand.clearance if motion.clearance else None
        self.setup = replace(problem.hand, palm="fixed", clearance=self.clearance)
        #: [m] the largest clearance violation a state may keep: the planner's
        self.clearance_tolerance = float(problem.hand.reach_tolerance)
        self.hand = self.setup.hand
        self.fingers = tuple(self.setup.fingers)
        self.pad_radius = dict(zip(self.hand.finger_names, map(float, self.hand.pad_radii)))
        pose = self.hand.palm_pose(palm_q)
        self.palm_position = np.asarray(pose.position, dtype=float)
        self.palm_rotation = np.asarray(pose.rotation, dtype=float)
        self.center = np.asarray(problem.center, dtype=float)
        self.rho = float(problem.rho)
        self.mu = float(problem.contact.friction)
        self.k = int(problem.contact.cone_edges)
        self.gamma = problem.contact.torsional_friction or None
        self.plan_context = PlanContext.from_problem(problem)
        self.tolerance = max(problem.settings.tolerance, 1e-6)

    # -- frames ---------------------------------------------------------------------------
    def pose(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        return self.motion.pose(s, self.center)

    def q(self, s: float, theta) -> np.ndarray:
        """The hand's configuration in the object frame at fraction s."""
        R, p = self.pose(s)
        x, Rp = palm_in_object(R, p, self.palm_position, self.palm_rotation)
        return self.hand.configuration(x, joints=np.asarray(theta, float), palm_rotation=Rp)

    def q_base(self, theta) -> np.ndarray:
        """The hand's configuration in the base frame (the palm where it is held)."""
        return self.hand.configuration(
            self.palm_position, joints=np.asarray(theta, float), palm_rotation=self.palm_rotation
        )

    # -- the contact model (module docstring) -------------------------------------------
    def pad_target(self, finger: str, site, offset: float = 0.0) -> np.ndarray:
        """(3,) [m] where ``finger``'s pad centre touches ``site`` (object frame):
        ``p + (rho_f + offset) n`` (the fingertip on the site where rho_f = offset = 0)."""
        r = self.pad_radius[finger] + float(offset)
        return np.asarray(site.position, float) + r * np.asarray(site.normal, float)

    def tips(self, s: float, theta, sites=None) -> dict:
        """``{finger: (3,)}`` [m] object frame at fraction s: for a finger on a site of
        ``sites`` (``{finger: SurfacePoint}``) the pad's contact point ``c_f - rho_f n``
        (c_f the pad centre by forward kinematics, n the site's normal), for the others
        the fingertip frame (the pad's apex ``c_f + rho_f a_f``). Where rho_f = 0 all are
        the fingertips."""
        q = self.q(s, theta)
        X = self.hand.fingertip_positions(q)
        C = self.hand.pad_centres(q)
        out = {}
        for f in self.fingers:
            i = self.hand.finger_names.index(f)
            if sites and f in sites:
                out[f] = C[i] - self.pad_radius[f] * np.asarray(sites[f].normal, float)
            else:
                out[f] = X[i].copy()
        return out

    def off_site(self, s: float, theta, sites) -> float:
        """[m] the largest distance of a contact point (:meth:`tips`) from its site."""
        tips = self.tips(s, theta, sites)
        return max((float(np.linalg.norm(tips[f] - sites[f].position)) for f in sites), default=0.0)

    def wrench(self, s: float) -> np.ndarray | None:
        """(6,) the wrench the contacts must resist at fraction s, object frame [N, N m]:
        the load's gravity (given in the base frame, so ``R^T g`` here) and task wrench, and
        the commanded wrench; None when there is neither."""
        load, cmd = self.problem.load, self.motion.wrench
        if load is None and cmd is None:
            return None
        R, _ = self.pose(s)
        w = np.zeros(6)
        if load is not None:
            g = R.T @ np.asarray(load.gravity_direction, dtype=float)
            w += replace(load, gravity_direction=tuple(g)).wrench()
        if cmd is not None:
            w += np.asarray(cmd, dtype=float)
        return w

    # -- the link clearance (dexqp.hand.clearance) -----------------------------------
    def constraints(self, sites):
        """The link clearance of the hand with the fingers of ``sites`` (``{finger:
        SurfacePoint}``) on the object (:class:`dexqp.hand.clearance.HandClearance` with the
        task's settings, without pad rows: their pad links keep the pad allowance, every
        other link, a lifted finger's included, the margin; the digits apart), or None when
        the clearance is off (``motion.clearance`` false, or the task's hand.clearance)."""
        if self.clearance is None:
            return None
        from dexqp.hand.clearance import HandClearance

        names = [f for f in self.fingers if f in sites]
        return HandClearance(self.hand, self.problem.surface, names, None, self.clearance)

    def clearance_blockers(self, s: float, theta, sites) -> tuple[str, ...]:
        """The fingers with a sphere of their cover inside the object beyond its allowance
        (``d(c_k) - r_k - m_k < -tolerance``, :mod:`dexqp.hand.clearance`) at (s, theta),
        worst first."""
        cons = self.constraints(sites)
        if cons is None:
            return ()
        from dexqp.hand.clearance import signed_distance, sphere_kinematics

        cover = cons.cover
        C, _ = sphere_kinematics(self.hand, cover, self.q(s, theta), jacobians=False)
        g = signed_distance(self.problem.surface, C)[0] - cover.radius - cons.sphere_margin
        worst = {}
        for f in self.fingers:
            mask = cover.digit == self.hand.finger_names.index(f)
            if mask.any():
                worst[f] = float(np.min(g[mask]))
        bad = [f for f, v in worst.items() if v < -self.clearance_tolerance]
        return tuple(sorted(bad, key=lambda f: worst[f]))

    # -- the state in M -------------------------------------------------------------------
    def conditioning(self, grip: Grip) -> list[m_space.FingerConditioning]:
        """Per finger in contact: ``m_f j_f`` of :mod:`dexqp.manipulation.m_space`."""
        names = [f for f in self.fingers if f in grip.sites]
        if not names:
            return []
        q = self.q(grip.s, grip.theta)
        R, _ = self.pose(grip.s)
        points = [grip.sites[f] for f in names]
        sub = sub_setup(self.setup, names)
        try:
            hm = sub.manipulability(q, points, self.mu)
            errors = {f: res.error for f, res in zip(hm.fingers, hm.residuals)}
        except DexqpError:
            errors = {f: np.inf for f in names}
        kin = self.hand.kinematics(q)
        out = []
        for f in names:
            fin = self.hand.finger(f)
            idx = list(fin.joint_indices)
            # the pad centre's Jacobian (3, m_f), object frame, and the velocity of its
            # target p + rho n (a point of the object)
            J = kin.centre_jacobians[self.hand.finger_names.index(f)][:, list(fin.v_indices)]
            v = site_velocity(self.motion, self.center, self.pad_target(f, grip.sites[f]), R)
            rates = joint_rates(J, v, grip.theta[idx], self.hand.lower[idx], self.hand.upper[idx])
            out.append(
                m_space.finger_conditioning(
                    f, errors[f], grip.theta[idx], rates, self.hand.lower[idx], self.hand.upper[idx]
                )
            )
        return out

    def evaluate(self, grip: Grip) -> tuple[MSpacePoint, list]:
        """The grip's point in M and its fingers' conditioning."""
        fingers = self.conditioning(grip)
        xi = self.stability(list(grip.sites.values()))
        pi = m_space.manipulability(fingers)
        return m_space.point(xi, pi, m_space.proximity(grip.s), self.weights), fingers

    def stability(self, points) -> float:
        """xi of the contacts ``points`` (module docstring of m_space)."""
        if len(points) == 0:
            return 0.0
        W = self.wrench_points(points)
        closed = force_closure(W, distance=False).force_closure
        if not closed:
            return 0.0
        ctx = self.plan_context
        delta = np.maximum(0.0, ctx.thresholds - ctx.supports(points))
        try:
            e, _ = epsilon_l1(W)
        except NumericalError:  # a flat hull (qhull): no ball inside
            e = 0.0
        return m_space.stability(True, delta, ctx.thresholds, ctx.weights, e)

    def wrench_points(self, points) -> np.ndarray:
        contacts = Contacts.from_points(points, derivatives=False)
        return wrench_points(contacts, self.mu, self.k, self.center, self.rho, self.gamma)

    def hold_margin(self, points, load: float | None = None) -> float | None:
        """[N per N] the passive-hold margin ``m(L)`` of the contacts ``points``
        (docs/definitions.md, "Passive hold") at the load ``L = load`` [N per N], by
        default the task's ``L = task.hold``; None when that load is 0 (not asked)
        (:meth:`dexqp.planning.state.PlanContext.hold_margin`, memoised there)."""
        return self.plan_context.hold_margin(points, load=load)

    def meets_task(self, points) -> bool:
        """Every deficiency of the task within tolerance, in force closure (and the task's
        epsilon and passive hold ``m(L) >= 0`` at ``L = task.hold``, if it asks them: the
        planner's "converged"). What a placed grip must meet (:func:`relocate`)."""
        ctx = self.plan_context
        delta = np.maximum(0.0, ctx.thresholds - ctx.supports(points))
        if np.any(delta > self.tolerance):
            return False
        if ctx.min_epsilon > 0 and ctx.epsilon_term(points)[1] > self.tolerance:
            return False
        if not force_closure(self.wrench_points(points), distance=False).force_closure:
            return False
        margin = self.hold_margin(points)
        return margin is None or margin >= 0


@dataclass(frozen=True)
class Hold:
    """Whether a subset of the contacts holds the object alone (:func:`hold`).

    Attributes:
        ok: force closure, the hold epsilon, the lift's passive hold and, with a wrench to
            resist, feasible forces within the efforts.
        closure: the exact LP's verdict; forces: the force problem's verdict (None: none asked).
        reason: one line when not ok.
        passive: whether the passive-hold margin ``m(L_lift) >= 0`` at the lift's load
            (``motion.lift_hold``; None: not asked, or not reached).
    """

    ok: bool
    closure: bool
    forces: bool | None
    reason: str = ""
    passive: bool | None = None


def hold(ctx: Context, grip: Grip, fingers) -> Hold:
    """The hold requirement of the contacts of ``fingers`` alone at the grip's pose (the
    state while a finger is lifted): force closure, a signed L1 epsilon >=
    ``motion.min_hold_epsilon``, when the motion asks a lift hold (``motion.lift_hold =
    L_lift > 0``) the passive-hold margin ``m(L_lift) >= 0`` (:meth:`Context.hold_margin`;
    the contacts do not move on the object, so the lifted state's margin is its
    subset's), and the load and commanded wrench resisted within the friction cones and
    the efforts. Not the task's ``task.hold``: the full-contact states keep that (rule 2's
    envelope, the placed grips); during the short lift the subset carries the load, not
    the validation's pushes."""
    names = [f for f in ctx.fingers if f in fingers]
    if not names:
        return Hold(False, False, None, "no contact left")
    points = [grip.sites[f] for f in names]
    W = ctx.wrench_points(points)
    closed = force_closure(W, distance=False).force_closure
    if not closed:
        return Hold(False, False, None, f"{'+'.join(names)}: not in force closure")
    least = ctx.motion.min_hold_epsilon
    if least > 0:
        try:
            e, _ = epsilon_l1(W)
        except NumericalError:
            e = 0.0
        if e < least:
            return Hold(False, True, None, f"{'+'.join(names)}: epsilon {e:.3g} < {least:g}")
    lift = ctx.motion.lift_hold
    margin = ctx.hold_margin(points, lift)
    passive = None if margin is None else bool(margin >= 0)
    if passive is False:
        return Hold(
            False,
            True,
            None,
            f"{'+'.join(names)}: passive-hold margin {margin:.3g} < 0 at "
            f"{lift:g} N per N (motion.lift_hold)",
            passive,
        )
    w = ctx.wrench(grip.s)
    if w is None:
        return Hold(True, True, None, passive=passive)
    from dexqp.grasp.forces import joint_torques, optimize_forces

    try:
        sol = optimize_forces(
            Contacts.from_points(points, derivatives=False),
            ctx.mu,
            ctx.center,
            w,
            cone="soc",
            gamma=ctx.gamma,
            names=names,
        )
    except DexqpError as exc:
        return Hold(False, True, False, f"{'+'.join(names)}: forces failed ({exc})")
    if not sol.feasible:
        return Hold(False, True, False, f"{'+'.join(names)}: the wrench cannot be resisted")
    q = ctx.q(grip.s, grip.theta)
    jac = [ctx.hand.finger_jacobian(q, f) for f in names]
    effort = [ctx.hand.effort[list(ctx.hand.finger(f).joint_indices)] for f in names]
    tau = joint_torques(jac, sol.forces, effort)
    if not tau.within_limits:
        return Hold(
            False,
            True,
            False,
            f"{'+'.join(names)}: joint torques {tau.max_ratio:.2f} x the efforts",
            passive,
        )
    return Hold(True, True, True, passive=passive)


@dataclass(frozen=True)
class Move:
    """The outcome of rule 2's step (:func:`move`).

    Attributes:
        grip: the grip after the step (None when the fingers cannot follow).
        unreachable: the fingers whose fingertips could not follow (IK), in the hand's order.
        residuals: ``{finger: [m]}`` distance left to the moved site.
        violation: [m] the clearance violation the IK left (0 without clearance); above
            ``ctx.clearance_tolerance`` the step is refused and ``unreachable`` names the
            fingers that violate it (:meth:`Context.clearance_blockers`).
    """

    grip: Grip | None
    unreachable: tuple[str, ...]
    residuals: dict
    violation: float = 0.0


def move(ctx: Context, grip: Grip, ds: float) -> Move:
    """Rule 2: the object from s to ``s + ds``; the fingers in contact follow their sites
    by IK with the palm fixed (module docstring); the lifted ones keep their joints."""
    s = float(np.clip(grip.s + ds, -1.0, 2.0))
    names = [f for f in ctx.fingers if f in grip.sites]
    q0 = ctx.q(s, grip.theta)
    targets = {f: ctx.pad_target(f, grip.sites[f]) for f in names}
    try:
        ik = solve_ik(
            ctx.hand,
            q0,
            targets,
            palm="fixed",
            solver=ctx.setup.ik_solver,
            tolerance=TIP_TOLERANCE,
            max_iterations=MOVE_ITERATIONS,
            pads=True,
            constraints=ctx.constraints(grip.sites),
        )
    except (DexqpError, ValueError, np.linalg.LinAlgError):  # a failed IK QP: cannot follow
        return Move(None, tuple(names), {f: np.inf for f in names}, np.inf)
    res = {f: ik.residual(f) for f in names}
    bad = tuple(f for f in names if res[f] > TIP_TOLERANCE)
    if bad:
        return Move(None, bad, res, float(ik.violation))
    theta = ctx.hand.joints(ik.q)
    if ik.violation > ctx.clearance_tolerance:
        blockers = ctx.clearance_blockers(s, theta, grip.sites) or tuple(names)
        return Move(None, blockers, res, float(ik.violation))
    return Move(
        replace(grip, s=s, theta=theta, tips=ctx.tips(s, theta, grip.sites)),
        (),
        res,
        float(ik.violation),
    )


def reset_point(ctx: Context, grip: Grip, finger: str) -> np.ndarray:
    """The finger's reset point (module docstring): its last placement (base frame) in the
    current object frame, ``R^T (x_placed - p)``, projected onto the surface."""
    R, p = ctx.pose(grip.s)
    x = R.T @ (np.asarray(grip.placed[finger], float) - p)
    return ctx.problem.surface.project(x[None, :])[0]


@dataclass(frozen=True)
class Relocation:
    """A relocated site (:func:`relocate`): the grip with the finger placed, or why not.

    Attributes:
        grip: the placed grip (None on failure).
        hover: (m,) joints with the finger above its new site (the relocate state), or None.
        note: one line.
    """

    grip: Grip | None
    hover: np.ndarray | None
    note: str


#: [deg] the relocation's pad cone exceeds the largest angle a fixed pad has rolled to by this
ROLLED_CONE_SLACK = 1.0


def rolled_cone(ctx: Context, grip: Grip, fingers) -> float:
    """[deg] the largest angle between a pad normal ``a_f`` and the inward normal ``-n_f`` at
    its site over the fingers of ``fingers`` in contact, plus :data:`ROLLED_CONE_SLACK`
    (0 without any, or with point contacts): rule 2 lets the pads roll beyond the
    planner's pad cone, so a relocation that keeps those fingers on their sites must
    accept their pads where they are."""
    rolled = [f for f in fingers if f in grip.sites and ctx.pad_radius[f] > 0]
    if not rolled:
        return 0.0
    _, axes = ctx.hand.pad_frames(ctx.q(grip.s, grip.theta))
    worst = 0.0
    for f in rolled:
        a = axes[ctx.hand.finger_names.index(f)]
        cos = float(np.clip(-a @ np.asarray(grip.sites[f].normal, float), -1.0, 1.0))
        worst = max(worst, float(np.degrees(np.arccos(cos))))
    return min(180.0, worst + ROLLED_CONE_SLACK)


def relocate(
    ctx: Context,
    grip: Grip,
    finger: str,
    start,
    fingers=None,
    task=None,
    joint_margin=None,
    clearance_margin=None,
) -> Relocation:
    """The planner's migration of ``finger``'s site from ``start`` (object frame) with the
    other contacts of ``fingers`` (default: the grip's contacts and the finger) fixed, the
    palm fixed at its pose in the current object frame and the hand starting from the grip's
    joints; ``task``: the Task to meet (default the problem's); ``joint_margin``: the
    planner's ``hand.joint_margin`` [rad] for this relocation (default the task's);
    ``clearance_margin``: [m] the planner's link clearance margin for it (the links off the
    object and the digits apart by at least this; default the hand's; the placed grip is
    still checked against the hand's own rows, :meth:`Context.constraints`). With
    the clearance the planner's pad cone is at least :func:`rolled_cone` of the fixed
    fingers (the cone is one, so it applies to the relocated finger too). The placed grip
    must meet the problem's task with every contact of the grip and the finger."""
    from dexqp.planning.planner import plan
    from dexqp.planning.problem import SiteSpec

    problem = ctx.problem
    names = [f for f in ctx.fingers if f in (fingers or set(grip.sites) | {finger})]
    R, p = ctx.pose(grip.s)
    x, Rp = palm_in_object(R, p, ctx.palm_position, ctx.palm_rotation)
    from scipy.spatial.transform import Rotation

    setup = replace(
        sub_setup(ctx.setup, names),
        approach="given",
        palm_position=tuple(float(v) for v in x),
        palm_quaternion_xyzw=tuple(float(v) for v in Rotation.from_matrix(Rp).as_quat()),
        preshape=dict(zip(ctx.hand.joint_names, (float(t) for t in grip.theta))),
    )
    if joint_margin is not None:
        setup = replace(setup, joint_margin=float(joint_margin))
    if clearance_margin is not None and setup.clearance is not None:
        margin = max(setup.clearance.margin, float(clearance_margin))
        setup = replace(setup, clearance=replace(setup.clearance, margin=margin))
    cone = rolled_cone(ctx, grip, [f for f in names if f != finger])
    if setup.clearance is not None and cone > setup.clearance.pad_cone:
        setup = replace(setup, clearance=replace(setup.clearance, pad_cone=cone))
    sites = tuple(
        SiteSpec(
            f,
            tuple(float(v) for v in (start if f == finger else grip.sites[f].position)),
            fixed=f != finger,
        )  # fmt: skip
        for f in names
    )
    sub = replace(
        problem,
        hand=setup,
        sites=sites,
        load=None,
        task=problem.task if task is None else task,
        settings=replace(
            problem.settings,
            multistart=0,
            guidance="off",
            max_iterations=min(problem.settings.max_iterations, RELOCATION_ITERATIONS),
        ),
    )
    try:
        result = plan(sub, analyse=False, bounds=False)
    except (DexqpError, ValueError, np.linalg.LinAlgError) as exc:
        return Relocation(None, None, f"{finger}: relocation failed ({exc})")
    if not result.converged:
        return Relocation(None, None, f"{finger}: relocation {result.status}")
    new = dict(grip.sites)
    new[finger] = result.sites[names.index(finger)]
    sites_all = {f: new[f] for f in ctx.fingers if f in new}
    theta = ctx.hand.joints(result.q)
    # the fixed sites' fingers may have moved in their null space: they stay on their sites
    tips = ctx.tips(grip.s, theta, sites_all)
    off = ctx.off_site(grip.s, theta, sites_all)
    if off > REACH:
        return Relocation(None, None, f"{finger}: a fingertip left its site by {off:.2g} m")
    if not ctx.meets_task(list(sites_all.values())):
        return Relocation(None, None, f"{finger}: the placed grip does not meet the task")
    placed = dict(grip.placed)
    placed[finger] = to_base(R, p, sites_all[finger].position)
    if ctx.clearance is not None:
        violation = ctx.constraints(sites_all).violation(ctx.q(grip.s, theta))
        if violation > ctx.clearance_tolerance:
            return Relocation(
                None, None, f"{finger}: the placed hand violates the clearance by {violation:.2g} m"
            )
    others = {f: sp for f, sp in sites_all.items() if f != finger}
    hover = _hover(ctx, grip.s, theta, finger, sites_all[finger], others)
    return Relocation(
        replace(grip, sites=sites_all, theta=theta, placed=placed, tips=tips), hover, ""
    )


#: [m] a hover whose target is out of reach is accepted where the IK ends when its pad is
#: at least this far out of the object and within HOVER of the target
HOVER_CLEAR = 0.5 * HOVER


def _hover(ctx: Context, s: float, theta, finger: str, site, others) -> np.ndarray | None:
    """Joints with ``finger``'s pad HOVER out along the site's normal (its centre at
    ``p + (rho + HOVER) n``, the others unchanged), its links and the others' (on their
    sites ``others``) within the clearance. Where that target is out of the finger's
    reach (a joint limit), the configuration the IK ends at is taken when the pad is off
    the object all the same: its centre within HOVER of the target and at least
    ``rho + HOVER_CLEAR`` outside the object (signed distance). None when the finger
    cannot get there."""
    target = ctx.pad_target(finger, site, HOVER)
    q0 = ctx.q(s, theta)
    try:
        ik = solve_ik(
            ctx.hand,
            q0,
            {finger: target},
            palm="fixed",
            tolerance=1e-5,
            pads=True,
            constraints=ctx.constraints(others),
        )
    except (DexqpError, NumericalError, ValueError, np.linalg.LinAlgError):
        return None
    if ik.violation > ctx.clearance_tolerance or ik.residual(finger) > HOVER:
        return None
    if ik.residual(finger) > REACH:
        from dexqp.hand.clearance import signed_distance

        centre = ctx.hand.pad_centres(ik.q)[ctx.hand.finger_names.index(finger)]
        d = float(signed_distance(ctx.problem.surface, centre[None, :])[0][0])
        if not d >= ctx.pad_radius[finger] + HOVER_CLEAR:
            return None
    return ctx.hand.joints(ik.q)
