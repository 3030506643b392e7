"""The planner's named strategies: what it does besides taking a QP step.

- :class:`ClosurePhase`: meeting the twelve thresholds does not imply force closure;
  when they are met without it the targets are raised by 0.25, then 0.5, then 1 times
  the largest threshold (:data:`CLOSURE_BOOSTS`) until the sites are in closure or the
  raised targets cannot be met.
- :class:`Polishing`: with a hand (lambda_m > 0) the plan goes on after the task is met,
  lowering the manipulability error, until the last :data:`POLISH_WINDOW` accepted
  steps together lowered the merit by less than :data:`POLISH_TOL` (relative).
- :class:`PatternSearch`: when the trust region has collapsed, 16 tangent directions
  per free site at four step lengths (10, 1, 0.1 and 0.01 times ``stall_step``) with the
  true objective; the best few candidates are tried through the hand's relaxation.
- :class:`Stagnation`: in a guided plan, a candidate's run stops once its merit
  stagnates (its last ``planner.stagnation_window`` accepted steps lowered it by less
  than ``planner.stagnation_tol`` relative).
- :class:`BackendPolicy`: the QP backend (with ``planner.fallback_solver`` as second
  backend), the warm start, and what a failed solve does: shrink the trust region, and
  after :data:`MAX_SOLVER_FAILURES` failures in a row stop with the backend's message.

Each strategy holds only its own bookkeeping; the plan's values live in
:class:`dexqp.planning.state.PlanState`, evaluated by
:func:`dexqp.planning.state.evaluate`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexqp.errors import SolverFailure
from dexqp.grasp.epsilon import epsilon_model
from dexqp.grasp.wrench_set import support
from dexqp.planning.state import PlanContext, PlanState, evaluate
from dexqp.planning.step import solve_step

SEARCH_DIRECTIONS = 16
SEARCH_TRIES = 3  # with a hand: pattern-search candidates tried through inverse kinematics
#: the closure phase raises every target by these multiples of the largest threshold, in turn
CLOSURE_BOOSTS = (0.25, 0.5, 1.0)
MAX_SOLVER_FAILURES = 5
#: [N] subtracted from the pattern search's upper bound on a move's epsilon, so that its
#: round-off (qhull's offsets against the bound's dot products, ~1e-16) never rejects a
#: move the exact value would keep
_BOUND_SLACK = 1e-12
# task met, hand present: stop polishing the manipulability when the last POLISH_WINDOW
# accepted steps together lowered the merit by less than POLISH_TOL (relative)
POLISH_WINDOW = 5
POLISH_TOL = 0.02


@dataclass
class Verdict:
    """How a strategy ends the plan: a status ("converged", "stalled", "max_iterations")
    and the note that explains it (None: the run's current note stands)."""

    status: str
    note: str | None = None


def closure_note(context: PlanContext, sites, epsilon: float | None = None) -> str:
    """Why the sites fail the force-closure requirement, or "" if they pass (or the
    requirement is off): the rank of the primitive wrenches, the closure margin and what
    the rank deficiency means for this number of sites and contact model
    (:func:`rank_reason`). ``epsilon``: the signed epsilon of these sites' wrenches, if
    known; a positive one proves closure without the LP
    (:func:`dexqp.grasp.metrics.epsilon_proves_closure`)."""
    if not context.settings.require_force_closure:
        return ""
    from dexqp.grasp.metrics import epsilon_proves_closure, force_closure

    W, _ = context.wrenches(sites)
    if epsilon is not None and epsilon_proves_closure(W, epsilon):
        return ""
    c = force_closure(W, distance=False)
    if c.force_closure:
        return ""
    soft = context.problem.contact.torsional_friction > 0
    return (
        f"the twelve thresholds are met but the sites are not in force closure "
        f"(rank {c.rank} of 6, closure margin {c.margin:.3g}); "
        f"{rank_reason(len(sites), c.rank, soft)}"
    )


def hold_note(context: PlanContext, sites, margin: float | None = None) -> str:
    """Why the sites fail the task's passive-hold criterion (``task.hold``), or "" if they
    pass (or the task asks none). ``margin``: the sites' passive-hold margin if known
    (a state meeting the thresholds carries it), else computed (one SOCP)."""
    if margin is None:
        margin = context.hold_margin(sites)
    if margin is None or margin >= 0:
        return ""
    how = "no squeeze exists" if margin == float("-inf") else f"margin {margin:.3g} N per N"
    return (
        f"the task is met but no squeeze of normal forces at most 1 N carries "
        f"{context.hold:g} N along every axis with the contacts sticking ({how}, task.hold)"
    )


def task_unmet(context: PlanContext, sites, epsilon: float | None = None, margin=None) -> str:
    """Why sites that meet the thresholds (and the epsilon) fail the rest of what a
    converged plan must meet, or "" when they meet it: force closure (:func:`closure_note`,
    with ``planner.require_force_closure``), then the passive hold (:func:`hold_note`,
    with ``task.hold``). ``epsilon``, ``margin``: the sites' signed epsilon and hold
    margin if known. The planner's closure phase and its final check use it."""
    return closure_note(context, sites, epsilon) or hold_note(context, sites, margin)


def meets_task(context: PlanContext, sites) -> bool:
    """Whether the sites meet everything a converged site-only plan meets (a hand's reach
    and manipulability are not part of it):
    every deficiency ``max(0, t_j - h_j)`` <= tolerance and, with ``task.min_epsilon``,
    the signed epsilon e >= t_e - tolerance (``thresholds_met`` of
    :func:`dexqp.planning.state.evaluate` against the task's own thresholds), and
    :func:`task_unmet` empty (force closure, the passive hold). The supports are checked
    first: a set that misses a threshold costs no hull and no hold SOCP (a necessary
    condition of ``thresholds_met``, which decides)."""
    sites = tuple(sites)
    t, tol = context.thresholds, context.settings.tolerance
    supports = context.supports(sites)
    if not np.all(supports >= t - tol):
        return False
    state = evaluate(
        context, sites, None, t, 0.0, "start", supports=supports, manipulability_error=0.0
    )
    if not state.thresholds_met:
        return False
    return not task_unmet(context, state.sites, known_epsilon(state), state.hold_margin)


def known_epsilon(state: PlanState) -> float | None:
    """The state's signed epsilon when the task asks one (then it is the hull's value at
    the state's sites, :func:`dexqp.planning.state.evaluate`), else None."""
    return state.epsilon if state.context.min_epsilon > 0 else None


def rank_reason(n_sites: int, rank: int, soft: bool) -> str:
    """What a grasp of ``n_sites`` contacts that is not in force closure lacks, and what
    to change. A hard point contact transmits forces only (3 per site, through its
    point); a soft one also a moment about its normal."""
    fix = "set planner.require_force_closure = false"
    if n_sites == 1:
        return (
            "a single contact can only push: it never resists the opposite force; "
            f"add sites or {fix}"
        )
    if n_sites == 2 and not soft and rank < 6:
        return (
            "two hard point contacts transmit no moment about the line through them: "
            "add a site, use soft contacts (contact.torsional_friction) or " + fix
        )
    lacking = (
        f"their wrenches span only {rank} of the 6 directions"
        if rank < 6
        else "their wrenches span all 6 directions but do not surround the origin, so "
        "some wrench is resisted by none of them"
    )
    kind = "soft" if soft else "hard point"
    return (
        f"the {n_sites} {kind} contacts do not resist every wrench ({lacking}): add a "
        f"site, raise the friction (contact.friction)"
        + ("" if soft else ", use soft contacts (contact.torsional_friction)")
        + f" or {fix}"
    )


class Stagnation:
    """The candidate stop rule of a guided plan (:mod:`dexqp.planning.planner`): a run
    stops once its last ``window`` accepted steps together lowered the merit by less
    than ``tol`` relative, ``m_old - m_new <= tol * m_old`` (``planner.stagnation_window``
    and ``planner.stagnation_tol``). A change of targets (the closure phase) starts a
    new window."""

    def __init__(self, window: int, tol: float):
        self.window = int(window)
        self.tol = float(tol)
        self.merits: list[float] = []
        self.targets: np.ndarray | None = None

    def stagnated(self, state: PlanState) -> bool:
        """Record an accepted state; whether the run has stagnated."""
        if self.targets is None or not np.array_equal(self.targets, state.targets):
            self.targets = state.targets
            self.merits = []
        self.merits.append(float(state.merit))
        if len(self.merits) <= self.window:
            return False
        old, new = self.merits[-1 - self.window], self.merits[-1]
        return old - new <= self.tol * max(old, 1e-300)

    def note(self) -> str:
        return (
            f"the merit fell by less than {self.tol:g} (relative) over the last "
            f"{self.window} accepted steps"
        )


class ClosurePhase:
    """Raise the targets while the thresholds are met without force closure (module
    docstring). One instance per run: it counts the raises."""

    def __init__(self, context: PlanContext):
        self.context = context
        self.stage = 0
        self.boost = 0.0  # [N] added to every threshold
        self.hold_exhausted = False  # the run's hold climb has collapsed (planner)

    def reached_note(self) -> str:
        note = f"force closure reached after raising every threshold by {self.boost:.3g} N"
        return note + " (and the passive hold, task.hold)" if self.context.hold > 0 else note

    def unmet(self, sites, epsilon: float | None = None, margin: float | None = None) -> str:
        """Why the sites fail force closure or the task's passive hold (``task.hold``;
        :func:`closure_note`, :func:`hold_note`), or "" when they pass both. A grasp
        whose wrench set is larger along every axis is stronger however its forces
        come, so the same raises serve the hold once the planner's hold climb (the hold
        row of :class:`dexqp.planning.terms.HoldMargin`) has collapsed
        (docs/definitions.md, "Passive hold")."""
        return task_unmet(self.context, sites, epsilon, margin)

    def finish(self, state: PlanState) -> PlanState | Verdict:
        """The targets are met: converged if in force closure (and the passive hold is
        met); else the state against raised targets (with the initial trust radius), or
        stalled when every raise has been tried."""
        closure = self.unmet(state.sites, known_epsilon(state), state.hold_margin)
        if not closure:
            return Verdict("converged", self.reached_note() if self.boost else None)
        if self.stage >= len(CLOSURE_BOOSTS):
            return Verdict("stalled", closure)
        self.stage += 1
        t = self.context.thresholds
        t_max = float(t.max())
        self.boost = CLOSURE_BOOSTS[self.stage - 1] * (t_max if t_max > 0 else 1.0)
        st = self.context.settings
        return state.retargeted(t + self.boost, st.trust_region * self.context.rho)

    def reached_on_the_way(self, state: PlanState) -> bool:
        """Targets raised, thresholds met and the sites already in closure."""
        return (
            bool(self.boost)
            and state.thresholds_met
            and not self.unmet(state.sites, known_epsilon(state), state.hold_margin)
        )

    def search_exhausted(self, state: PlanState) -> Verdict | None:
        """The raised targets cannot be met (no search step): converged if closure was
        reached on the way, else stalled with the reason; None outside the phase."""
        if not (self.boost and state.thresholds_met):
            return None
        closure = self.unmet(state.sites, known_epsilon(state), state.hold_margin)
        return Verdict("stalled" if closure else "converged", closure or self.reached_note())


class Polishing:
    """Go on lowering the hand's manipulability error after the task is met (module
    docstring); active with a hand and lambda_m > 0."""

    def __init__(self, context: PlanContext):
        hand = context.hand
        self.active = hand is not None and hand.manipulability_weight > 0

    @staticmethod
    def done(history) -> bool:
        """Whether the last POLISH_WINDOW accepted steps lowered the merit
        ``objective + manipulability error`` by less than POLISH_TOL relative."""
        if len(history) <= POLISH_WINDOW:
            return False
        old, new = history[-1 - POLISH_WINDOW], history[-1]
        m_old = old.objective + (old.manipulability_error or 0.0)
        m_new = new.objective + (new.manipulability_error or 0.0)
        return m_old - m_new <= POLISH_TOL * max(m_old, 1e-300)


class PatternSearch:
    """Single-site tangent moves with the true objective, where the QP model sees no
    descent (module docstring)."""

    def __init__(self, context: PlanContext):
        self.context = context
        ang = 2 * np.pi * np.arange(SEARCH_DIRECTIONS) / SEARCH_DIRECTIONS
        self.directions = np.stack([np.cos(ang), np.sin(ang)], axis=1)

    def candidates(self, state: PlanState, limit: int | None = None) -> list[tuple]:
        """Moves that lower ``sum_j w_j max(0, t'_j - h_j)^2`` (the paper's residual with
        that objective, :meth:`PlanContext.task_value`; plus ``w_e max(0, t_e - e)^2``
        with an epsilon term) below its value at the state, best first: list of
        (value [N^2], sites, length [m], supports, e or None); the best ``limit`` of them
        (all with None).

        With an epsilon term the exact epsilon of a move needs its hull
        (:func:`dexqp.grasp.epsilon.signed_epsilon`); it is computed only for the moves
        that can still be among the best, in the order of a lower bound on their value:
        when the origin is inside the hull (e >= 0) every unit direction u bounds the
        inscribed radius, ``e <= h(u) = max_ij u . w_ij``, and when it is not, e < 0;
        so with the facet normals a_f of the state's hull (a small move keeps the
        facets near their planes) and the task's unit directions d_j,

            e <= max(0, ub),   ub = min(min_f h(a_f), min_j h(d_j))
            value >= lb = sum_j w_j max(0, t'_j - h_j)^2 + w_e max(0, t_e - max(0, ub))^2

        and a move whose lb cannot beat phi, or the ``limit``-th exact value found, is
        not evaluated: the answer is that of evaluating every move (same values, same
        order, ties by the order of the moves)."""
        ctx = self.context
        phi = state.residual if ctx.paper_objective else float(ctx.weights @ state.deficiency**2)
        w_e = ctx.epsilon_weight if ctx.min_epsilon > 0 else 0.0
        phi += w_e * state.epsilon_deficiency**2
        bar = phi * (1 - 1e-12) - 1e-300
        step = ctx.settings.stall_step * ctx.rho
        nf = int(ctx.free.sum())
        normals = self._normals(state) if w_e else None
        moves = []  # (lower bound, index, sites, length, supports, W, task value)
        for row in range(nf):
            for length in (10 * step, step, 0.1 * step, 0.01 * step):
                for d in self.directions:
                    ds = np.zeros((nf, 2))
                    ds[row] = length * d
                    cand = ctx.move(state.sites, ds)
                    W_c, _ = ctx.wrenches(cand)
                    h_c = support(W_c, ctx.directions)
                    val = ctx.task_value(state.targets, h_c, cand, W_c)
                    lb = val
                    if w_e:
                        ub = float(h_c.min())
                        if normals.size:
                            ub = min(ub, float((W_c.reshape(-1, 6) @ normals.T).max(axis=0).min()))
                        lb += w_e * max(0.0, ctx.min_epsilon - max(ub, 0.0) - _BOUND_SLACK) ** 2
                    if lb < bar:
                        moves.append((lb, len(moves), cand, length, h_c, W_c, val))
        self.evaluated = 0  # hulls built by the last call (for the profile)
        if not w_e:
            found = [(m[6], m[1], m[2], m[3], m[4], None) for m in moves]
            found.sort(key=lambda c: c[:2])
            return [c[:1] + c[2:] for c in found][:limit]
        moves.sort(key=lambda m: m[:2])
        found = []
        for lb, index, cand, length, h_c, W_c, val in moves:
            if limit is not None and len(found) >= limit and lb > found[limit - 1][0]:
                break
            e_c, de = ctx.epsilon_term(W=W_c)
            self.evaluated += 1
            value = val + w_e * de**2
            if value < bar:
                found.append((value, index, cand, length, h_c, e_c))
                found.sort(key=lambda c: c[:2])
        return [c[:1] + c[2:] for c in found][:limit]

    def _normals(self, state: PlanState) -> np.ndarray:
        """(F, 6) the unit facet normals of the hull of the state's primitive wrenches
        (none when they do not span R^6)."""
        W = state.W if state.W is not None else self.context.wrenches(state.sites)[0]
        return epsilon_model(W).normals

    def step(self, state: PlanState) -> tuple[PlanState, float] | None:
        """The first of the best SEARCH_TRIES candidates that the hand reaches, that keeps
        met thresholds met and that lowers the merit: (its state, the step length [m]);
        None if there is none (the plan has stalled)."""
        ctx = self.context
        tol = ctx.settings.tolerance
        r_min = ctx.settings.trust_region_min * ctx.rho
        for _, cand, length, h_c, e_c in self.candidates(state, SEARCH_TRIES):
            if state.thresholds_met and not np.all(h_c >= ctx.thresholds - tol):
                continue
            q_c = None if ctx.hand is None else ctx.relax(state.q, cand)
            if ctx.hand is not None and q_c is None:
                continue
            new = evaluate(
                ctx,
                cand,
                q_c,
                state.targets,
                max(10 * length, r_min),
                "search",
                supports=h_c,
                bound=state.merit,
                epsilon=e_c,
            )
            if new.merit < state.merit:
                return new, length
        return None


class BackendPolicy:
    """Solve the step QPs: the problem's backend, ``planner.fallback_solver`` when it
    fails, the previous solution as warm start; counts failures and fallbacks."""

    def __init__(self, context: PlanContext):
        st = context.settings
        self.solver = context.problem.solver
        self.fallback = st.fallback_solver or None
        self.warm_start = st.warm_start
        self.x_prev = None
        self.failures = 0  # in a row
        self.fallbacks = 0
        self.solve_s = 0.0

    def solve(self, qp):
        """``(ds, res)`` from :func:`dexqp.planning.step.solve_step`; raises
        :class:`SolverFailure` (counted) when the backends fail."""
        try:
            ds, res = solve_step(
                qp, self.solver, self.fallback, self.x_prev if self.warm_start else None
            )
        except SolverFailure:
            self.failures += 1
            raise
        self.solve_s += res.solve_time_s
        self.x_prev = res.x
        self.failures = 0
        if res.fallback_reason:
            self.fallbacks += 1
        return ds, res

    @property
    def exhausted(self) -> bool:
        """MAX_SOLVER_FAILURES failures in a row: the plan stops."""
        return self.failures >= MAX_SOLVER_FAILURES

    def summary(self) -> str:
        """The note on steps solved by the fallback ("" if none)."""
        if not self.fallbacks:
            return ""
        return f"{self.fallbacks} steps solved by the fallback backend {self.fallback}"
