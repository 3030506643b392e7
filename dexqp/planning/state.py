"""The plan's state: one immutable value per accepted (or candidate) set of sites.

A :class:`PlanState` holds the sites, the hand's configuration, the grasp's primitive
wrenches and their supports, and what the planner decides on:

    delta_j = max(0, t'_j - h_j(s))                       deficiency against the targets t' [N]
    Phi     = sum_j w_j max(0, t_j - h_j(s))^2            true objective (thresholds t) [N^2]
    merit   = sum_j w_j delta_j^2 + kappa sum_j w_j delta_j + lambda_m |r|^2

With ``planner.objective = "paper_residual"`` the deficiency part ``sum_j w_j delta_j^2``
of the merit (and its penalty ``kappa sum_j w_j delta_j``) is replaced by the paper's
residual against the targets, ``w+ |E(T+)|^2 + w- |E(T-)|^2`` with ``T+ = t'+`` and
``T- = -t'-`` (:mod:`dexqp.grasp.residual`; the penalty ``kappa (w+ |e(T+)|_1 + w-
|e(T-)|_1)``); ``objective`` (Phi) stays the deficiencies' and is reported.

With ``task.min_epsilon = t_e > 0`` the signed L1 epsilon e(s) (:mod:`dexqp.grasp.epsilon`)
is one more term of both: ``w_e max(0, t_e - e)^2`` (and ``kappa w_e max(0, t_e - e)``),
and "met" needs ``e >= t_e - tol`` too.

(``kappa`` and ``lambda_m |r|^2``, the task penalty and the hand's manipulability error,
only with a hand; the targets t' are the thresholds, raised by the closure phase of
:mod:`dexqp.planning.strategies`). :func:`evaluate` is the one place that computes
these: the start, the QP step's candidate, the search step's candidate and a change of
targets all go through it, and the history entry is read off the state
(:meth:`PlanState.history_entry`).

:class:`PlanContext` holds what does not change during a plan (the problem's surface,
contact model, task and settings) and the operations on sites the planner needs
(wrenches, moves along the surface, the hand's relaxation).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from dexqp.errors import SingularJacobian
from dexqp.geometry.surface import SurfacePoint
from dexqp.grasp.contact import wrenches_at
from dexqp.grasp.epsilon import signed_epsilon
from dexqp.grasp.metrics import epsilon_proves_closure
from dexqp.grasp.residual import weighted_residual
from dexqp.grasp.wrench_set import support
from dexqp.planning.problem import GraspProblem
from dexqp.planning.result import HistoryEntry

#: what produced a state
ORIGINS = ("start", "qp", "search")
#: how many hold gradients and hold margins a plan's context keeps
#: (:meth:`PlanContext.hold_gradient`, :meth:`PlanContext.hold_margin`; the manipulation
#: asks margins at two loads, the task's and the lift's, of a few subsets at each state)
HOLD_GRADIENT_MEMO = 4
HOLD_MARGIN_MEMO = 32


@dataclass(frozen=True, eq=False)
class PlanContext:
    """The constants of one plan and the operations on sites.

    Attributes:
        problem: the grasp problem.
        free: (n,) bool, the sites that may move.
        thresholds, weights: (D,) t_j [N] and w_j of the task, one per direction.
        directions: (D, 6) the task's unit directions d_j (the twelve axes first,
            :attr:`dexqp.planning.problem.Task.direction_vectors`).
        kappa: task priority of the exact penalty (0 without a hand).
        rho: torque scale [m]; mu: friction coefficient (the problem's, resolved once).
        min_epsilon, epsilon_weight: t_e [N] and w_e of the task's epsilon term (t_e = 0:
            none).
        objective: ``planner.objective``, "deficiency" or "paper_residual".
        residual_weights: ``(w+, w-)`` of the paper-residual objective.
        hold: the task's passive-hold load L [N per N] (``task.hold``; 0: none).
    """

    problem: GraspProblem
    free: np.ndarray
    thresholds: np.ndarray
    weights: np.ndarray
    kappa: float
    rho: float
    mu: float
    directions: np.ndarray
    min_epsilon: float = 0.0
    epsilon_weight: float = 0.0
    objective: str = "deficiency"
    residual_weights: tuple[float, float] = (1.0, 1.0)
    hold: float = 0.0
    # the last hold gradients (:meth:`hold_gradient`) by sites and step: a rejected step
    # of the hold climb builds its next QP at the same sites
    _hold_gradients: dict = field(default_factory=dict, repr=False, compare=False)
    # the last hold margins (:meth:`hold_margin`) by the sites' positions and normals: the
    # candidate checked for the hold (dexqp.planning.candidates.holds) is the run's start
    _hold_margins: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_problem(cls, problem: GraspProblem) -> PlanContext:
        hand = problem.hand
        return cls(
            problem=problem,
            free=np.array([not s.fixed for s in problem.sites]),
            thresholds=problem.task.thresholds,
            weights=problem.task.weights,
            kappa=0.0 if hand is None else hand.task_priority,
            rho=problem.rho,
            mu=problem.contact.friction,
            directions=problem.task.direction_vectors,
            min_epsilon=problem.task.min_epsilon,
            epsilon_weight=problem.task.epsilon_weight,
            objective=problem.settings.objective,
            residual_weights=problem.residual_weights,
            hold=problem.task.hold or 0.0,
        )

    @property
    def settings(self):
        return self.problem.settings

    @property
    def hand(self):
        """The :class:`dexqp.hand.setup.HandSetup`, or None."""
        return self.problem.hand

    def wrenches(self, sites, derivatives: bool = False):
        """Primitive wrenches W (n, k, 6) [N, N m / rho] and, with ``derivatives``, dW
        (n, k, 6, 2) [N / m] (:func:`dexqp.grasp.contact.wrenches_at`)."""
        c = self.problem.contact
        return wrenches_at(
            sites,
            c.friction,
            c.cone_edges,
            self.center,
            self.rho,
            derivatives,
            c.torsional_friction,
        )

    @cached_property
    def center(self) -> np.ndarray:
        """(3,) the centre of mass c [m]."""
        return self.problem.center

    def supports(self, sites) -> np.ndarray:
        """(D,) supports h(d_j) [N] of the grasp wrench set along the task's directions."""
        W, _ = self.wrenches(sites)
        return support(W, self.directions)

    def epsilon_term(self, sites=None, W=None) -> tuple[float, float]:
        """(e, its deficiency ``max(0, t_e - e)``) [N] at the sites (or of their wrenches
        W); (0, 0) when the task asks no epsilon."""
        if self.min_epsilon <= 0:
            return 0.0, 0.0
        if W is None:
            W, _ = self.wrenches(sites)
        e = signed_epsilon(W)
        return e, max(0.0, self.min_epsilon - e)

    def hold_margin(self, sites, closed: bool = False, load: float | None = None):
        """The passive-hold margin [N per N] at the sites
        (:func:`dexqp.grasp.internal_forces.passive_hold_margin` at the load ``load`` [N
        per N], by default the task's ``hold``), or None when that load is 0 (not
        asked). The last :data:`HOLD_MARGIN_MEMO` are kept by the load and the sites'
        positions and normals (all the margin depends on).
        ``closed``: the sites' primitive wrenches are known to be in force closure (its
        support LP is then known, with hard contacts; soft ones' closure may rest on
        their torsional moments, which a squeeze does not use)."""
        load = self.hold if load is None else float(load)
        if load <= 0:
            return None
        from dexqp.grasp.internal_forces import passive_hold_margin

        p = np.stack([np.asarray(s.position, float) for s in sites])
        n = np.stack([np.asarray(s.normal, float) for s in sites])
        key = (load, p.tobytes(), n.tobytes())
        memo = self._hold_margins
        if key in memo:
            return memo[key]
        hard = not self.problem.contact.torsional_friction
        m = memo[key] = passive_hold_margin(
            p, n, self.mu, load, self.center, closed=closed and hard
        )
        while len(memo) > HOLD_MARGIN_MEMO:
            memo.pop(next(iter(memo)))
        return m

    def hold_gradient(self, sites, step: float) -> np.ndarray:
        """(2 n_free,) the gradient of the passive-hold margin m [N per N] with respect to
        the free sites' tangent displacements in the step's units ``y = ds / rho``, by
        central differences: ``dm/dy_(i,a) = (m(s + h rho e_ia) - m(s - h rho e_ia)) /
        (2 h)``, each site moved along the surface by :meth:`move` (``step`` = h,
        dimensionless). A component whose difference meets a set with no squeeze (m =
        -inf) is 0. Costs 4 n_free SOCPs; needs ``hold > 0``. The last
        :data:`HOLD_GRADIENT_MEMO` gradients are kept (by the sites' frames and the step):
        the same sites give the same differences."""
        key = (float(step),) + tuple(
            np.concatenate([p.position, p.normal, p.t1, p.t2]).tobytes() for p in sites
        )
        memo = self._hold_gradients
        if key in memo:
            return memo[key].copy()
        g = self._hold_gradient(sites, step)
        memo[key] = g.copy()
        while len(memo) > HOLD_GRADIENT_MEMO:
            memo.pop(next(iter(memo)))
        return g

    def _hold_gradient(self, sites, step: float) -> np.ndarray:
        nf = int(self.free.sum())
        g = np.zeros(2 * nf)
        for col in range(2 * nf):
            ds = np.zeros(2 * nf)
            ds[col] = step * self.rho
            up = self.hold_margin(self.move(sites, ds.reshape(nf, 2)))
            down = self.hold_margin(self.move(sites, -ds.reshape(nf, 2)))
            if np.isfinite(up) and np.isfinite(down):
                g[col] = (up - down) / (2.0 * step)
        return g

    @property
    def paper_objective(self) -> bool:
        """Whether the steps minimise the paper's residual (``planner.objective``)."""
        return self.objective == "paper_residual"

    def residual(self, targets: np.ndarray, sites=None, W=None) -> tuple[float, float]:
        """``(w+ |E(T+)|^2 + w- |E(T-)|^2 [N^2], w+ |e(T+)|_1 + w- |e(T-)|_1 [N])`` against
        the targets (``T+ = t'+``, ``T- = -t'-``) at the sites (or their wrenches W)
        (:func:`dexqp.grasp.residual.weighted_residual`)."""
        if W is None:
            W, _ = self.wrenches(sites)
        t = np.asarray(targets, dtype=float)
        return weighted_residual(W, t[:6], -t[6:12], *self.residual_weights)

    def task_value(self, targets, supports, sites=None, W=None) -> float:
        """The squared task part of the merit: ``sum_j w_j max(0, t'_j - h_j)^2``, or with
        the paper-residual objective ``w+ |E(T+)|^2 + w- |E(T-)|^2`` [N^2] (no penalty,
        no epsilon)."""
        if self.paper_objective:
            return self.residual(targets, sites, W)[0]
        return float(self.weights @ np.maximum(0.0, targets - supports) ** 2)

    def penalty(self, delta: np.ndarray) -> float:
        """kappa sum_j w_j delta_j [N]: the exact penalty that gives the task priority over
        the manipulability error (0 without a hand or with kappa = 0)."""
        if self.hand is None or self.kappa == 0:
            return 0.0
        return self.kappa * float(self.weights @ delta)

    def hand_error(self, q, sites) -> float:
        """lambda_m |r|^2, the manipulability term of the merit (0 without a hand).
        Raises :class:`SingularJacobian` at a singular posture."""
        if self.hand is None:
            return 0.0
        return self.hand.error(q, sites, self.mu)

    def move(self, sites, ds_free: np.ndarray) -> tuple[SurfacePoint, ...]:
        """The sites after the free ones moved by ds (n_free, 2) [m] along the surface."""
        out = list(sites)
        for row, i in enumerate(np.flatnonzero(self.free)):
            if np.any(ds_free[row] != 0.0):
                out[i] = self.problem.surface.move(sites[i], ds_free[row])
        return tuple(out)

    def relax(self, q, sites) -> np.ndarray | None:
        """The hand frame relaxed onto the sites (inverse kinematics from q, under the
        hand's clearance constraints at the sites' normals): the new q, or None if a site
        is out of reach or the constraints stay violated by more than the reach
        tolerance."""
        setup = self.hand
        ik = setup.relax(
            q,
            np.stack([p.position for p in sites]),
            surface=self.problem.surface,
            normals=np.stack([p.normal for p in sites]),
        )
        if ik.unreachable or ik.violation > setup.reach_tolerance:
            return None
        return ik.q


@dataclass(frozen=True, eq=False)
class PlanState:
    """One state of the plan (module docstring for the formulas).

    Attributes:
        sites: the sites' SurfacePoints.
        q: the hand's configuration (7 + m,), or None without a hand.
        supports: (D,) h_j [N], one per task direction (the twelve axes first).
        targets: (D,) the targets t'_j [N] the deficiencies are measured against.
        deficiency: (D,) delta_j = max(0, t'_j - h_j) [N].
        objective: Phi against the true thresholds [N^2].
        manipulability_error: lambda_m |r|^2 (0 without a hand; inf when it was not
            computed because the task part alone does not beat the bound, or at a
            singular posture).
        merit: what a step must lower (module docstring).
        thresholds_met, targets_met: every h_j >= t_j - tol; every delta_j <= tol.
        radius: the trust-region radius [m] of the next step from this state.
        epsilon: the signed L1 epsilon e [N] (0 when the task asks none).
        epsilon_deficiency: ``max(0, t_e - e)`` [N] (0 when the task asks none).
        hold_margin: the passive-hold margin m [N per N] (:meth:`PlanContext.hold_margin`)
            when the task asks a hold and the state meets the thresholds, else None (not
            computed: one SOCP).
        residual: ``w+ |E(T+)|^2 + w- |E(T-)|^2`` [N^2] against the targets with the
            paper-residual objective (0 with the deficiency objective: not computed).
        origin: what produced the state: "start", "qp" or "search".
        W: (n, k, 6) primitive wrenches at the sites, or None (not computed).
        dW: (n, k, 6, 2) their derivatives [N/m], or None (see :meth:`with_derivatives`).
        context: the plan's :class:`PlanContext`.
    """

    sites: tuple[SurfacePoint, ...]
    q: np.ndarray | None
    supports: np.ndarray
    targets: np.ndarray
    deficiency: np.ndarray
    objective: float
    manipulability_error: float
    merit: float
    thresholds_met: bool
    targets_met: bool
    radius: float
    origin: str
    context: PlanContext = field(repr=False)
    W: np.ndarray | None = field(default=None, repr=False)
    dW: np.ndarray | None = field(default=None, repr=False)
    epsilon: float = 0.0
    epsilon_deficiency: float = 0.0
    residual: float = 0.0
    hold_margin: float | None = None

    @property
    def hold_deficient(self) -> bool:
        """The thresholds are met, the hold is not, and a squeeze exists: ``-inf < m < 0``
        (the hold can be climbed, :class:`dexqp.planning.terms.HoldMargin`)."""
        m = self.hold_margin
        return m is not None and np.isfinite(m) and m < 0

    @property
    def hold_met(self) -> bool:
        """The thresholds and the task's passive hold are met: ``m >= 0`` (False when the
        task asks no hold)."""
        m = self.hold_margin
        return m is not None and m >= 0

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) site positions [m]."""
        return np.stack([p.position for p in self.sites])

    def with_derivatives(self) -> PlanState:
        """This state with W and dW at its sites (computed once, kept by later copies)."""
        if self.dW is not None:
            return self
        W, dW = self.context.wrenches(self.sites, derivatives=True)
        return replace(self, W=W, dW=dW)

    def with_radius(self, radius: float) -> PlanState:
        return replace(self, radius=radius)

    def retargeted(self, targets: np.ndarray, radius: float) -> PlanState:
        """The same sites and configuration measured against new targets."""
        return evaluate(
            self.context,
            self.sites,
            self.q,
            targets,
            radius,
            self.origin,
            supports=self.supports,
            manipulability_error=self.manipulability_error,
            epsilon=self.epsilon,
            hold_margin=self.hold_margin,
        )

    def history_entry(self, iteration: int, step_norm: float, solve_time_s: float):
        """The :class:`HistoryEntry` of this state."""
        return HistoryEntry(
            iteration,
            self.objective,
            step_norm,
            solve_time_s,
            self.positions,
            self.origin,
            self.q,
            self.manipulability_error,
        )


def evaluate(
    context: PlanContext,
    sites,
    q: np.ndarray | None,
    targets: np.ndarray,
    radius: float,
    origin: str,
    *,
    supports: np.ndarray | None = None,
    manipulability_error: float | None = None,
    bound: float = np.inf,
    strict: bool = False,
    epsilon: float | None = None,
    hold_margin: float | None = None,
) -> PlanState:
    """The state at ``sites`` (and q) against ``targets``: supports, deficiencies, Phi,
    the hand's error and the merit (module docstring).

    Args:
        supports: the supports if already known (the search computes them), else computed.
        manipulability_error: lambda_m |r|^2 if already known, else computed.
        epsilon: the signed epsilon e if already known, else computed (when asked).
        hold_margin: the passive-hold margin if already known, else computed when the
            task asks a hold and the thresholds are met.
        bound: a merit to beat: when the task part of the merit is already >= bound the
            hand's error (>= 0) is not computed and the merit is inf. A singular posture
            also gives inf (never move there), unless ``strict``: then
            :class:`SingularJacobian` is raised (the start).
    """
    if origin not in ORIGINS:
        raise ValueError(f"origin must be one of {ORIGINS}, not {origin!r}")
    sites = tuple(sites)
    W = None
    if supports is None:
        W, _ = context.wrenches(sites)
        supports = support(W, context.directions)
    weights, tol = context.weights, context.settings.tolerance
    delta = np.maximum(0.0, targets - supports)
    residual = 0.0
    if context.paper_objective:
        if W is None:
            W, _ = context.wrenches(sites)
        residual, l1 = context.residual(targets, W=W)
        task_merit = residual
        if context.hand is not None and context.kappa:
            task_merit += context.kappa * l1
    else:
        task_merit = float(weights @ delta**2) + context.penalty(delta)
    e, de, eps_objective = 0.0, 0.0, 0.0
    if context.min_epsilon > 0:
        if epsilon is None:
            e, de = context.epsilon_term(sites, W)
        else:
            e, de = epsilon, max(0.0, context.min_epsilon - epsilon)
        eps_objective = context.epsilon_weight * de**2
        task_merit += eps_objective
        if context.hand is not None:
            task_merit += context.kappa * context.epsilon_weight * de
    manip = manipulability_error
    if manip is None:
        if task_merit >= bound:
            manip = np.inf
        else:
            try:
                manip = context.hand_error(q, sites)
            except SingularJacobian:
                if strict:
                    raise
                manip = np.inf
    thresholds_met = bool(np.all(supports >= context.thresholds - tol)) and de <= tol
    if context.hold > 0 and thresholds_met and hold_margin is None:
        # a met epsilon target t_e > 0 is a positive epsilon: force closure, proved
        closed = (
            context.min_epsilon > 0
            and e > 0
            and epsilon_proves_closure(W if W is not None else context.wrenches(sites)[0], e)
        )
        hold_margin = context.hold_margin(sites, closed)
    return PlanState(
        sites=sites,
        q=q,
        supports=supports,
        targets=targets,
        deficiency=delta,
        objective=float(weights @ np.maximum(0.0, context.thresholds - supports) ** 2)
        + eps_objective,
        manipulability_error=manip,
        merit=task_merit + manip,
        thresholds_met=thresholds_met,
        targets_met=bool(np.all(delta <= tol)) and de <= tol,
        radius=radius,
        origin=origin,
        context=context,
        W=W,
        epsilon=e,
        epsilon_deficiency=de,
        residual=residual,
        hold_margin=hold_margin if thresholds_met else None,
    )
