"""Projecting the hand onto the object, and inverse kinematics (paper section 1, Fig. 1-1).

Projection: a palm approach pose and a preshape (finger joint values) give the
fingertip positions ``p_f(q0)``; a caller-supplied ``project(points (n, 3)) -> (n, 3)``
maps them onto the object surface, and the projected points are the initial
interaction sites.

Inverse kinematics: Gauss-Newton iterations, each a QP solved by the QP gateway
(:func:`dexqp.solvers.solve_qp`, tolerances ``TOLERANCES["ik"]``),

    minimise_dq   sum_f |p_f(q) - x_f + J_f dq|^2 + lambda dq^T W dq
    subject to    max(lower - theta, -delta) <= dq_theta <= min(upper - theta, delta)
                  |dq_palm| <= (delta_p, delta)     (palm free)   or   dq_palm = 0 (fixed)

then ``q <- integrate(q, dq)``. ``x_f`` [m] are the target sites, ``J_f`` (3, 6 + m) the
fingertip Jacobians (dexqp.hand.model), ``lambda`` [m^2] the damping, ``W`` diagonal (1 for
joints, ``palm_weight`` for the palm's six tangent entries), ``delta`` [rad] and
``delta_p`` [m] the trust region. Every iterate stays within the joint limits
(the bounds keep the step inside; a final clip removes the solver's roundoff).
A target the fingertip cannot reach is reported in the result (``unreachable``,
``residuals`` [m]); :meth:`IKResult.raise_if_unreachable` turns that into
:class:`dexqp.errors.UnreachableSite`.

Constraints (``constraints=``, e.g. :class:`dexqp.hand.clearance.HandClearance`: pads
facing the object, links outside it). Their linearised rows ``g + G dq >= 0`` [m] enter
each QP elastically, with slacks ``s >= 0`` on the rows and the cost ``w_c |s|^2``::

    minimise_{dq, s}  sum_f |p_f(q) - x_f + J_f dq|^2 + lambda dq^T W dq + w_c |s|^2
    subject to        -G dq - s <= g,  s >= 0,  and the bounds above

so that every QP is feasible, and a step is accepted when it lowers the merit
``sum_f |p_f - x_f|^2 + w_c sum min(g, 0)^2`` over all the constraints. The iterations go
on until the fingertips are on their sites and the largest violation ``max(0, -g)`` is
within ``tolerance`` too (``IKResult.violation``), or until they stall: no progress
at all, or a trust region below :data:`MIN_TRUST_SCALE` of its size.

Pads of a radius (``pads=True``, with ``pad_radius`` rho_f > 0 in the hand description):
``p_f`` and ``J_f`` above are then the pad centre ``c_f = x_f - rho_f a_f`` and its Jacobian
(:meth:`dexqp.hand.model.Hand.pad_centres`, ``HandKinematics.centre_jacobians``), and the
targets are where the centres go, ``x_f = p + rho_f n`` for a site p with outward normal n
(:meth:`dexqp.hand.model.Hand.pad_targets`): the pad then touches the site at its point
of normal -n. With rho_f = 0 (the default) both are the fingertip frame's.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dexqp.errors import InputError, UnreachableSite
from dexqp.hand.model import Hand
from dexqp.solvers import TOLERANCES, solve_qp

__all__ = ["DEFAULT_IK_SOLVER", "HandProjection", "IKResult", "project_hand", "solve_ik"]

#: The IK backend unless ``hand.ik_solver`` names another: clarabel, a core dependency, so
#: the answer is the same wherever dexqp is installed (it used to be daqp when daqp was
#: importable, which moved the four-finger examples' final sites by up to 21 mm).
#: Measured (benchmarks/bench_ik_backends.py, benchmarks/RESULTS.md): clarabel solves all
#: 20 reachable Utah/MIT targets to 1e-4 m (9 ms per solve) and both hand examples
#: converge; osqp, the other core backend, fails the gateway's answer check on every IK
#: QP (its ADMM answers violate the bounds by up to 8e-4, above the 1e-6 asked).
DEFAULT_IK_SOLVER = "clarabel"


@dataclass(frozen=True)
class HandProjection:
    """The hand projected onto the object (paper Fig. 1-1).

    Attributes:
        q: (7 + m,) the approach configuration (palm pose and preshape).
        fingers: finger names, the order of the rows below.
        fingertips: (n, 3) fingertip positions at q [m], object frame.
        sites: (n, 3) their projections onto the surface [m]: the initial sites.
    """

    q: np.ndarray
    fingers: tuple[str, ...]
    fingertips: np.ndarray
    sites: np.ndarray

    @property
    def distances(self) -> np.ndarray:
        """(n,) ``|site - fingertip|`` [m]."""
        return np.linalg.norm(self.sites - self.fingertips, axis=1)

    def targets(self) -> dict[str, np.ndarray]:
        """``{finger: site}`` for :func:`solve_ik`."""
        return {f: self.sites[i].copy() for i, f in enumerate(self.fingers)}


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_ik`.

    Attributes:
        q: (7 + m,) the final configuration (always within the joint limits).
        fingers: the fingers that had targets, the order of ``residuals``.
        residuals: (n,) ``|p_f(q) - x_f|`` [m] per finger.
        converged: every residual <= ``tolerance``.
        iterations: QP iterations done.
        tolerance: [m] the distance under which a fingertip counts as on its site.
        sites: ``{finger: site name}`` for messages (may be empty).
        violation: [m] the largest constraint violation ``max(0, -g)`` left (0 without
            constraints).
    """

    q: np.ndarray
    fingers: tuple[str, ...]
    residuals: np.ndarray
    converged: bool
    iterations: int
    tolerance: float
    sites: Mapping[str, str]
    violation: float = 0.0

    @property
    def unreachable(self) -> tuple[str, ...]:
        """The fingers whose fingertip stayed farther than ``tolerance`` from its site."""
        return tuple(
            f for f, d in zip(self.fingers, self.residuals, strict=True) if d > self.tolerance
        )

    def residual(self, finger: str) -> float:
        """Remaining distance [m] of one finger."""
        return float(self.residuals[self.fingers.index(finger)])

    def raise_if_unreachable(self) -> None:
        """Raise UnreachableSite naming the worst site, its finger and the distance left."""
        if not self.unreachable:
            return
        worst = max(self.unreachable, key=self.residual)
        site = self.sites.get(worst, worst)
        others = [f for f in self.unreachable if f != worst]
        more = f" (also: {', '.join(others)})" if others else ""
        raise UnreachableSite(
            f"site {site} (finger {worst}) is unreachable: the fingertip stays"
            f" {self.residual(worst):.3g} m away after {self.iterations} iterations"
            f" (tolerance {self.tolerance:.3g} m){more}"
        )


def project_hand(
    hand: Hand,
    palm_position: Sequence[float],
    palm_quaternion_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    preshape: Sequence[float] | Mapping[str, float] | None = None,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
    fingers: Sequence[str] | None = None,
    palm_rotation: np.ndarray | None = None,
) -> HandProjection:
    """Place the hand at an approach pose in a preshape and project its fingertips.

    Args:
        hand: the hand.
        palm_position: (3,) [m] palm origin in the object frame.
        palm_quaternion_xyzw: (4,) palm orientation (or ``palm_rotation`` (3, 3)).
        preshape: finger joint values, (m,) in ``hand.joint_names`` order or by name.
        project: ``points (n, 3) -> (n, 3)`` onto the object surface; None keeps the
            fingertips themselves.
        fingers: the fingers to project (default: all).
    """
    q = hand.configuration(palm_position, palm_quaternion_xyzw, preshape, palm_rotation)
    if not hand.within_limits(q):
        raise InputError("preshape", "joint values within the URDF's limits", hand.joints(q))
    names = tuple(hand.finger_names if fingers is None else fingers)
    for f in names:
        hand.finger(f)
    tips = hand.fingertip_positions(q)[[hand.finger_names.index(f) for f in names]]  # (n, 3)
    if project is None:
        sites = tips.copy()
    else:
        sites = np.asarray(project(tips.copy()), dtype=float)
        if sites.shape != tips.shape or not np.all(np.isfinite(sites)):
            raise InputError(
                "project", f"a callable returning finite points {tips.shape}", sites.shape
            )
    return HandProjection(q, names, tips, sites)


def _targets(hand: Hand, targets) -> tuple[tuple[str, ...], np.ndarray]:
    if isinstance(targets, Mapping):
        names = tuple(f for f in hand.finger_names if f in targets)
        unknown = set(targets) - set(names)
        if unknown:
            raise InputError("targets", f"finger names of {hand.name}", sorted(unknown))
        X = np.array([np.asarray(targets[f], float).reshape(3) for f in names]).reshape(-1, 3)
    else:
        X = np.asarray(targets, dtype=float)
        if X.shape != (len(hand.finger_names), 3):
            raise InputError("targets", f"({len(hand.finger_names)}, 3) points", X.shape)
        names = hand.finger_names
    if not names or not np.all(np.isfinite(X)):
        raise InputError("targets", "finite target points for at least one finger", X.tolist())
    return names, X


def _solve(P, c, lb, ub, solver: str, x0, G=None, h=None) -> np.ndarray:
    """The IK step: ``min 1/2 dq^T P dq + c^T dq  s.t.  G dq <= h, lb <= dq <= ub`` through
    the gateway (SolverNotFound for an unknown backend, SolverFailure for a failed or
    inaccurate one)."""
    return solve_qp(P, c, G, h, lb, ub, solver, tol=TOLERANCES["ik"], purpose="ik", initvals=x0).x


#: the smallest trust-region scale (a fraction of ``max_step``, ``max_palm_step``) tried
#: before :func:`solve_ik` gives up: five rejected steps in a row from the full trust
#: region (4^-5 ~ 1e-3, a step of at most 3e-4 rad and 5e-5 m). On the Utah/MIT hand a
#: relaxation that reached its sites never needed a trust region below 4^-3 (1.6e-2),
#: while the ones that failed went on rejecting and accepting steps of micrometres down
#: to 1e-6 (the former limit) for up to 40 iterations; benchmarks/RESULTS.md, "egg".
MIN_TRUST_SCALE = 1e-3

#: w_c, the weight of the constraint slacks and violations relative to the fingertip
#: errors (both [m^2]): a violation costs ten times a fingertip error of the same length.
CONSTRAINT_WEIGHT = 10.0


def _moving_columns(hand: Hand, fingers: Sequence[str], palm: str) -> np.ndarray:
    """The tangent coordinates the IK QP solves for: the palm's six (palm free) and the
    joints that support a targeted fingertip frame (Pinocchio's ``model.supports``).

    Every other joint has a zero Jacobian column and ``c = 0``, so its QP part decouples
    into ``min lambda dq^2`` over bounds that contain 0: its optimum is ``dq = 0``
    exactly. Leaving it out gives that exactly with any backend (an interior-point
    backend stops at ``dq ~ sqrt(gap / lambda)``, 0.03 rad at lambda 1e-6) and a smaller
    QP. Memoised per hand on (fingers, palm): the model's structure does not change.
    """
    memo = hand.__dict__.setdefault("_moving_columns_memo", {})
    key = (tuple(fingers), palm)
    hit = memo.get(key)
    if hit is not None:
        return hit.copy()
    model = hand.model
    joints = set()
    for name in fingers:
        frame = model.frames[hand.finger(name).frame_id]
        joints.update(int(model.idx_vs[j]) for j in model.supports[frame.parentJoint] if j >= 2)
    palm_cols = list(range(6)) if palm == "free" else []
    hit = memo[key] = np.array(palm_cols + sorted(joints), dtype=np.int64)
    return hit.copy()


def solve_ik(
    hand: Hand,
    q0: np.ndarray,
    targets: Mapping[str, Sequence[float]] | np.ndarray,
    palm: str = "free",
    solver: str = DEFAULT_IK_SOLVER,
    damping: float = 1e-6,
    palm_weight: float = 1.0,
    tolerance: float = 1e-4,
    max_iterations: int = 100,
    max_step: float = 0.3,
    max_palm_step: float = 0.05,
    sites: Mapping[str, str] | None = None,
    constraints=None,
    pads: bool = False,
) -> IKResult:
    """Put each fingertip on its target site (module docstring for the QP).

    Args:
        hand: the hand.
        q0: (7 + m,) start; finger joints outside their limits are clipped in.
        targets: ``{finger: (3,)}`` [m] or (n_f, 3) in ``hand.finger_names`` order: where
            the fingertips go, or with ``pads`` the pad centres (module docstring).
        palm: ``"free"`` (the palm pose moves too) or ``"fixed"``.
        solver: a QP backend name (:func:`dexqp.solvers.available_solvers`).
        damping: lambda [m^2] (> 0) on ``dq^T W dq``.
        palm_weight: W's entries for the palm tangent (relative to 1 for joints).
        tolerance: [m] converged when every fingertip is this close to its site.
        max_iterations: QP iterations at most.
        max_step: trust region delta [rad] for joints and palm rotation.
        max_palm_step: trust region delta_p [m] for palm translation.
        sites: ``{finger: site name}`` used in UnreachableSite messages.
        constraints: None, or an object with ``rows(q)`` (values g (r,) [m], jacobian
            (r, nv): ``g + G dq >= 0``), ``penalty(q)`` (``sum min(g, 0)^2`` [m^2]) and
            ``violation(q)`` [m] (:class:`dexqp.hand.clearance.HandClearance`).
        pads: move the pad centres onto the targets instead of the fingertip frames
            (the same where the pads' radius is 0).

    Returns:
        IKResult; unreachable targets are flagged there, never raised.
    """
    if palm not in ("free", "fixed"):
        raise InputError("palm", '"free" or "fixed"', palm)
    if not damping > 0:
        raise InputError("damping", "a number > 0 [m^2]", damping)
    if not palm_weight > 0:
        raise InputError("palm_weight", "a number > 0", palm_weight)
    names, X = _targets(hand, targets)
    rows = [hand.finger_names.index(f) for f in names]
    q = np.array(q0, dtype=float).reshape(-1)
    if q.shape != (hand.nq,):
        raise InputError("q0", f"a configuration of size {hand.nq}", q.shape)
    q[7:] = np.clip(q[7:], hand.lower, hand.upper)

    cols = _moving_columns(hand, names, palm)
    w = np.ones(hand.nv)
    w[:6] = palm_weight
    W = np.diag(w[cols])
    step_box = np.full(hand.nv, max_step)
    step_box[:3] = max_palm_step

    def errors(qc):
        tips = hand.pad_centres(qc) if pads else hand.fingertip_positions(qc)
        return tips[rows] - X  # (n, 3) [m]

    def merit(qc, ec):
        extra = 0.0 if constraints is None else CONSTRAINT_WEIGHT * constraints.penalty(qc)
        return float(np.sum(ec * ec)) + extra

    def violation(qc):
        return 0.0 if constraints is None else float(constraints.violation(qc))

    e = errors(q)
    cost = merit(q, e)
    viol = violation(q)
    radius = 1.0  # trust-region scale in (0, 1]
    it = 0
    while it < max_iterations and (
        np.max(np.linalg.norm(e, axis=1)) > tolerance or viol > tolerance
    ):
        it += 1
        kin = hand.kinematics(q)
        Jt = kin.centre_jacobians if pads else kin.jacobians
        J = Jt[rows][:, :, cols].reshape(-1, cols.size)  # (3n, k)
        P = J.T @ J + damping * W
        c = J.T @ e.reshape(-1)
        lo, hi = hand.tangent_bounds(q)
        lb = np.maximum(lo, -radius * step_box)[cols]
        ub = np.minimum(hi, radius * step_box)[cols]
        G = h = None
        cr = None if constraints is None else constraints.rows(q)
        if cr is not None and cr.values.size:
            r, k = cr.values.size, cols.size
            P_full = np.zeros((k + r, k + r))  # [[P, 0], [0, w_c I]]
            P_full[:k, :k] = P
            P_full[range(k, k + r), range(k, k + r)] = CONSTRAINT_WEIGHT
            P = P_full
            c = np.concatenate([c, np.zeros(r)])
            G = np.hstack([-cr.jacobian[:, cols], -np.eye(r)])
            h = cr.values
            lb = np.concatenate([lb, np.zeros(r)])
            ub = np.concatenate([ub, np.full(r, np.inf)])
        x = _solve(P, c, lb, ub, solver, None, G, h)[: cols.size]
        dq = np.zeros(hand.nv)
        dq[cols] = np.clip(x, lb[: cols.size], ub[: cols.size])
        q_new = hand.integrate(q, dq)
        q_new[7:] = np.clip(q_new[7:], hand.lower, hand.upper)
        e_new = errors(q_new)
        cost_new = merit(q_new, e_new)
        if cost_new < cost:
            progress = cost - cost_new
            q, e, cost = q_new, e_new, cost_new
            viol = violation(q)
            radius = min(1.0, 2.0 * radius)
            if progress <= 1e-14 * max(cost, 1e-12) or np.linalg.norm(dq) < 1e-12:
                break  # stalled: the nearest reachable point
        else:
            radius *= 0.25
            if radius < MIN_TRUST_SCALE:
                break  # no step decreases the distance: a local minimum
    residuals = np.linalg.norm(e, axis=1)
    return IKResult(
        q=q,
        fingers=names,
        residuals=residuals,
        converged=bool(np.all(residuals <= tolerance)),
        iterations=it,
        tolerance=float(tolerance),
        sites=dict(sites or {}),
        violation=viol,
    )
