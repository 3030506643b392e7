"""The migration planner: iterate step QPs until the task is met or nothing improves.

Each iteration builds the step QP of :mod:`dexqp.planning.step` at the current sites,
solves it, moves the free sites along the surface (the surface's retraction)
and accepts the move only if the merit decreased; without a hand the merit is the
true objective

    Phi(s) = sum_j w_j delta_j(s)^2                       [N^2]

(delta_j against the current targets: the thresholds, raised in the closure phase
below). The trust-region radius grows after good steps and shrinks after
rejected ones. The objective is non-smooth (the active edge of a pyramid
changes), so when the radius falls below its minimum the planner searches 16
tangent directions per free site at four step lengths (10, 1, 0.1 and 0.01
times ``stall_step``) with the true
objective; a move that lowers it is taken (a "search" step) and the QPs resume.
Only when none does is the plan "stalled" (the paper's "the task must be
relaxed"): no small tangent move of any one site lowers the objective.

With a hand, the merit is ``Phi + kappa sum_j w_j delta_j + lambda_m |r|^2`` (task
penalty and manipulability error, :mod:`dexqp.hand.setup`), each accepted move is
followed by the hand's relaxation onto the new sites (a move the hand cannot reach is
rejected), and the plan goes on after the task is met, lowering the manipulability
error while keeping the task met, until five accepted steps gain less than 2 %.

Closure phase. Meeting the twelve thresholds does not imply force closure (each is a
support along one axis). When they are met and the sites are not in closure, the
planner raises every target by 0.25, then 0.5, then 1 times the largest threshold
and climbs on towards the raised targets, never letting a met threshold fall back,
until the sites are in closure (converged) or the raised targets cannot be met
(stalled, with the reason).

Hold climb. With a passive-hold load (``task.hold``; with a hand too), a state that meets
the thresholds with hold margin ``-inf < m < 0`` adds the hold row to its step QP
(:class:`dexqp.planning.terms.HoldMargin`: ``m + g . y`` with g by central
differences); such a step is accepted only if the thresholds stay met and m increases
(a candidate that lost the thresholds is first restored by at most
:data:`RESTORATION_STEPS` task-only step QPs), with no stagnation rule; when the
climb's trust region collapses it ends for the run and the closure phase follows.

A step QP the backend cannot solve quarters the trust radius (with
``planner.fallback_solver`` a second backend is tried first); five failures in a row
stop the plan with the backend's message.

Structure. A run is a sequence of immutable states (:mod:`dexqp.planning.state`: sites,
hand configuration, supports, deficiencies, merit, trust radius, origin), each
evaluated by :func:`dexqp.planning.state.evaluate`. :meth:`Planner.iterate` reads:
finish if the targets are met, build the step QP at the state
(:func:`dexqp.planning.step.build_step`, the sum of the terms of
:mod:`dexqp.planning.terms`), solve it, move, accept or reject, record; the pattern
search when the trust region has collapsed. The closure phase, the hand's polishing,
the pattern search and the backend policy are the named strategies of
:mod:`dexqp.planning.strategies`.

Statuses: "converged" (all twelve deficiencies <= tolerance and, unless
``planner.require_force_closure`` is off, the sites in force closure), "stalled"
(nothing improves; or the thresholds are met without force closure, which the
objective cannot climb towards), "max_iterations", and before any step "infeasible" (a
threshold above its bound, :mod:`dexqp.planning.bounds`: no placement of the sites can
meet it). Deterministic for a given input
(multi-start included: its extra start points come from a seeded generator).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from dexqp.errors import SingularJacobian, SolverFailure, UnreachableSite
from dexqp.grasp.residual import canonical_basis, paper_residual
from dexqp.grasp.wrench_set import direction_names
from dexqp.planning.problem import GraspProblem
from dexqp.planning.result import HistoryEntry, PlanResult, Timing
from dexqp.planning.starts import check_backends, extra_starts, prepare, project_starts
from dexqp.planning.state import PlanContext, PlanState, evaluate
from dexqp.planning.step import StepProblem, build_step
from dexqp.planning.strategies import (
    BackendPolicy,
    ClosurePhase,
    PatternSearch,
    Polishing,
    Stagnation,
    Verdict,
    known_epsilon,
    task_unmet,
)
from dexqp.planning.terms import default_terms

#: step QPs of the task alone that may bring a hold-climb step back to the thresholds
#: (:meth:`Planner.restored`)
RESTORATION_STEPS = 2

#: the note of a plan that the paper-residual objective cannot take further
RESIDUAL_NOTE = (
    "the paper's residual is zero (w+ |E(T+)|^2 + w- |E(T-)|^2 <= tolerance^2) but"
    " deficiencies remain: along each basis vector the task is within the magnitudes,"
    " along an axis it is not"
)


@dataclass
class Progress:
    """The bookkeeping of one run: counters, the history, timings and, once decided, the
    status with its note."""

    history: list[HistoryEntry]
    iterations: int = 0
    rejected: int = 0
    build_s: float = 0.0
    status: str | None = None
    note: str = ""
    stagnated: bool = False  # stopped by the guided plan's stop rule (no certificate)

    def record(self, state: PlanState, step_norm: float, solve_time_s: float) -> None:
        """Append an accepted state to the history."""
        self.history.append(state.history_entry(self.iterations, step_norm, solve_time_s))

    def stop(self, verdict: Verdict) -> None:
        """Decide the status; the verdict's note replaces the current one (if it has one)."""
        self.status = verdict.status
        if verdict.note is not None:
            self.note = verdict.note


@dataclass
class Strategies:
    """The named strategies of one run (:mod:`dexqp.planning.strategies`)."""

    closure: ClosurePhase
    polishing: Polishing
    search: PatternSearch
    backend: BackendPolicy
    stagnation: Stagnation | None = None  # a guided candidate's stop rule

    @classmethod
    def for_run(cls, context: PlanContext, candidate: bool = False) -> Strategies:
        st = context.settings
        return cls(
            ClosurePhase(context),
            Polishing(context),
            PatternSearch(context),
            BackendPolicy(context),
            Stagnation(st.stagnation_window, st.stagnation_tol) if candidate else None,
        )


@dataclass(frozen=True)
class StepOutcome:
    """A solved QP step: displacements ds (n_free, 2) [m], the hand's dq (or None), the
    largest site displacement [m] and the backend's solve time [s]."""

    ds: np.ndarray
    dq: np.ndarray | None
    step_norm: float
    solve_time_s: float
    problem: StepProblem = field(repr=False)


class Planner:
    """Plans one problem from given start sites (see the module docstring).

    One run reads: evaluate the start; then, until a status is decided, build the step
    QP at the state, solve it, move, accept or reject, record (:meth:`iterate`)."""

    def __init__(self, problem: GraspProblem):
        self.problem = problem
        self.context = PlanContext.from_problem(problem)
        self.settings = problem.settings
        self.hand = problem.hand
        self.rho = problem.rho
        self.mu = problem.contact.friction

    # -- the true objective ----------------------------------------------------------
    def deficiencies(self, points) -> np.ndarray:
        """(D,) [delta+ ; delta- ; the other directions'] [N] at the sites."""
        return np.maximum(0.0, self.context.thresholds - self.context.supports(points))

    def objective(self, points) -> float:
        """Phi = sum_j w_j delta_j^2 [N^2]."""
        d = self.deficiencies(points)
        return float(self.context.weights @ d**2)

    def initial_configuration(self, points) -> np.ndarray | None:
        """The hand's configuration with every fingertip on its start site (IK from the
        approach pose); raises :class:`dexqp.errors.UnreachableSite` naming the site."""
        if self.hand is None:
            return None
        ik = self.hand.relax(
            self.hand.approach_configuration(),
            np.stack([p.position for p in points]),
            max_iterations=300,
            normals=np.stack([p.normal for p in points]),
        )
        ik.raise_if_unreachable()
        return ik.q

    def seated(self, points):
        """The hand on the start sites in a valid configuration (the free sites slide,
        :meth:`dexqp.hand.setup.HandSetup.seat`): ``(q, sites)``, or ``(None, points)``
        without a hand; raises :class:`dexqp.errors.UnreachableSite` naming the site."""
        setup = self.hand
        if setup is None or setup.clearance is None:
            return self.initial_configuration(points), points
        seat = setup.seat(
            setup.approach_configuration(), points, self.problem.surface, self.context.free
        )
        if np.max(seat.residuals) > setup.reach_tolerance:
            self.initial_configuration(points)  # raises, naming the site, if unreachable
            worst = int(np.argmax(seat.residuals))
            raise UnreachableSite(
                f"site {self.problem.sites[worst].name} (finger {setup.fingers[worst]}): no"
                " configuration puts every fingertip on its site with the pads facing the"
                f" object and the links outside it (the fingertip stays"
                f" {seat.residuals[worst]:.3g} m away, the constraints violated by"
                f" {seat.violation:.3g} m after {seat.iterations} iterations); try"
                ' hand.approach = "auto", a larger hand.pad_cone or hand.clearance = false'
            )
        return seat.q, list(seat.sites)

    def start(self, points) -> PlanState:
        """The start state: the sites, the hand on them, the initial trust radius."""
        q, points = self.seated(points)
        st = self.settings
        radius = st.trust_region * self.rho
        ctx = self.context
        return evaluate(ctx, points, q, ctx.thresholds, radius, "start", strict=True)

    # -- the loop --------------------------------------------------------------------
    def run(self, points, candidate: bool = False) -> PlanResult:
        """Plan from the sites ``points``. As a ``candidate`` of a guided plan the run
        stops when its merit stagnates (:class:`Stagnation`) or its trust region
        collapses, without the pattern search (``result.stagnated``); the guided plan
        certifies its best candidate at the end (:func:`plan`)."""
        t_start = time.perf_counter()
        state = self.start(list(points))
        first = state
        progress = Progress([state.history_entry(0, 0.0, 0.0)])
        run = Strategies.for_run(self.context, candidate)
        while progress.status is None:
            state = self.iterate(state, run, progress)
        self.conclude(state, run, progress)
        timing = Timing(time.perf_counter() - t_start, run.backend.solve_s, progress.build_s)
        return self._result(state, first, progress, timing)

    def iterate(self, state: PlanState, run: Strategies, progress: Progress) -> PlanState:
        """One pass: stop or finish if due, else build, solve, move, accept or reject;
        the pattern search when the trust region has collapsed."""
        if self.finishes(state, run):
            return self.apply(run.closure.finish(state), state, progress)
        if self.residual_vanished(state):
            progress.stop(Verdict("stalled", RESIDUAL_NOTE))
            return state
        if progress.iterations >= self.settings.max_iterations:
            progress.stop(self.iteration_limit(state, run))
            return state
        state, qp = self.build(state, progress, self.climbing(state, run))
        if qp is None:
            return state
        progress.iterations += 1
        outcome = self.solve(qp, state, run, progress)
        if progress.status is not None:
            return state
        if outcome is None:  # a failed solve: a smaller trust region
            state = state.with_radius(0.25 * state.radius)
        else:
            state, accepted = self.step(state, outcome, run, progress)
            if accepted:
                return state
        if state.radius < self.settings.trust_region_min * self.rho:
            return self.collapsed(state, run, progress)
        return state

    def residual_vanished(self, state: PlanState) -> bool:
        """With the paper-residual objective: ``w+ |E(T+)|^2 + w- |E(T-)|^2 <=
        tolerance^2`` while a deficiency of the twelve is above tolerance (the residual
        has nothing left to lower; an epsilon deficiency alone is still minimised)."""
        ctx = self.context
        tol = self.settings.tolerance
        if not ctx.paper_objective or state.residual > tol * tol:
            return False
        return bool(np.any(state.deficiency > tol))

    def finishes(self, state: PlanState, run: Strategies) -> bool:
        """The targets are met (and the hand is not polishing, and the hold is not being
        climbed), or the closure phase has reached closure on its way."""
        if run.polishing.active:
            return False
        if run.closure.reached_on_the_way(state):
            return True
        return state.targets_met and not self.climbing(state, run)

    def climbing(self, state: PlanState, run: Strategies) -> bool:
        """Whether the step climbs the passive hold (the hold row of
        :class:`dexqp.planning.terms.HoldMargin`): the thresholds met, the hold margin
        ``-inf < m < 0``, and the climb has not collapsed before in this run. With a hand
        the climb's sites move as every step's do (the hand follows by inverse
        kinematics, and a site it cannot reach rejects the step)."""
        return state.hold_deficient and not run.closure.hold_exhausted

    def iteration_limit(self, state: PlanState, run: Strategies) -> Verdict:
        if not state.thresholds_met:
            return Verdict("max_iterations")
        if run.polishing.active:
            return Verdict(
                "converged", "iteration limit reached while the manipulability still improved"
            )
        return Verdict("converged")

    @staticmethod
    def apply(result: PlanState | Verdict, state: PlanState, progress: Progress) -> PlanState:
        """A strategy's answer: a state to go on from, or a verdict that ends the run."""
        if isinstance(result, Verdict):
            progress.stop(result)
            return state
        return result

    def build(
        self, state: PlanState, progress: Progress, hold: bool = False
    ) -> tuple[PlanState, StepProblem | None]:
        """The state with its wrench derivatives and the step QP there (timed; with the
        hold row when ``hold``); None for the QP, with the run stopped, when the hand's
        terms cannot be built."""
        t0 = time.perf_counter()
        state = state.with_derivatives()
        try:
            qp = build_step(state, default_terms(state, hold))
        except SingularJacobian as exc:
            status = "converged" if state.thresholds_met else "stalled"
            progress.stop(
                Verdict(status, f"the hand's manipulability terms cannot be built: {exc}")
            )
            return state, None
        progress.build_s += time.perf_counter() - t0
        return state, qp

    def solve(
        self, qp: StepProblem, state: PlanState, run: Strategies, progress: Progress
    ) -> StepOutcome | None:
        """Solve the QP through the backend policy; None after a failure (the run stops
        after too many in a row)."""
        failed_before = run.backend.failures > 0
        try:
            ds, res = run.backend.solve(qp)
        except SolverFailure as exc:
            progress.note = str(exc)
            if run.backend.exhausted:
                status = "converged" if state.thresholds_met else "stalled"
                progress.stop(Verdict(status, f"{exc} ({run.backend.failures} times in a row)"))
            return None
        if failed_before:
            progress.note = ""  # an earlier failure is not the reason for what follows
        dq = None if self.hand is None else qp.joint_step(res.x)
        step = float(np.max(np.abs(ds), initial=0.0))
        return StepOutcome(ds, dq, step, res.solve_time_s, qp)

    def moves(self, outcome: StepOutcome) -> bool:
        """Whether the step moves a site or the hand by more than round-off."""
        if outcome.step_norm > 1e-14 * self.rho:
            return True
        dq = outcome.dq
        return dq is not None and float(np.max(np.abs(dq), initial=0.0)) > 1e-12

    def candidate(self, state: PlanState, outcome: StepOutcome) -> PlanState | None:
        """The state after the step (sites moved along the surface, the hand integrated
        and relaxed onto them); None when the hand cannot reach the new sites."""
        return self.moved(state, outcome.ds, outcome.dq, bound=state.merit)

    def moved(self, state: PlanState, ds, dq, bound: float = np.inf) -> PlanState | None:
        """The state with its sites moved by ``ds`` along the surface and, with a hand,
        the joints integrated by ``dq`` and relaxed onto the new sites (None when the
        hand cannot reach them); evaluated against the state's targets."""
        ctx = self.context
        sites = ctx.move(state.sites, ds)
        q = None
        if self.hand is not None:
            q = ctx.relax(self.hand.hand.integrate(state.q, dq), sites)
            if q is None:
                return None
        return evaluate(ctx, sites, q, state.targets, state.radius, "qp", bound=bound)

    def accepts(self, state: PlanState, new: PlanState | None, climbing: bool = False) -> bool:
        """The merit decreased, and met thresholds stay met, and a met passive hold stays
        met (the hand's polishing would otherwise trade it for manipulability and the
        climb win it back, step after step); while the hold is climbed (``climbing``):
        the thresholds stay met and the hold margin increases."""
        if new is None:
            return False
        if climbing:
            return new.thresholds_met and new.hold_margin > state.hold_margin
        if not new.merit < state.merit:
            return False
        if state.hold_met and not new.hold_met:
            return False
        return not state.thresholds_met or new.thresholds_met

    def step(
        self, state: PlanState, outcome: StepOutcome, run: Strategies, progress: Progress
    ) -> tuple[PlanState, bool]:
        """Move, accept or reject, record: (the next state, whether the step was taken)."""
        if not self.moves(outcome):
            return state.with_radius(0.0), False  # the model sees no descent: search
        new = self.candidate(state, outcome)
        climbing = self.climbing(state, run)
        if climbing and new is not None and not new.thresholds_met:
            new = self.restored(new, run)
        if not self.accepts(state, new, climbing):
            progress.rejected += 1
            step = outcome.step_norm
            return state.with_radius(0.25 * max(step, state.radius if step == 0 else 0.0)), False
        progress.record(new, outcome.step_norm, outcome.solve_time_s)
        if state.targets_met and run.polishing.done(progress.history):
            return self.apply(run.closure.finish(new), new, progress), True
        if climbing:  # no stagnation rule: the climb ends when its trust region collapses
            return new.with_radius(self.hold_radius(state, new, outcome)), True
        if run.stagnation is not None and run.stagnation.stagnated(new) and not new.targets_met:
            progress.stagnated = True
            progress.stop(
                run.closure.search_exhausted(new) or Verdict("stalled", run.stagnation.note())
            )
            return new, True
        return new.with_radius(self.updated_radius(state, new, outcome)), True

    def updated_radius(self, state: PlanState, new: PlanState, outcome: StepOutcome) -> float:
        """The trust region after an accepted step: doubled (up to its maximum) when the
        model predicted the decrease well and the step reached the boundary, halved when
        it predicted badly."""
        predicted = outcome.problem.predicted_objective(outcome.ds, outcome.dq)
        ratio = (state.merit - new.merit) / max(state.merit - predicted, 1e-300)
        return self.resized(state.radius, ratio, outcome.step_norm)

    def resized(self, radius: float, ratio: float, step_norm: float) -> float:
        """The trust radius [m] after an accepted step whose actual gain was ``ratio``
        times the model's: doubled (up to ``planner.trust_region_max``) when the ratio is
        above 0.75 and the step reached the boundary, halved below 0.25, else kept."""
        if ratio > 0.75 and step_norm > 0.9 * radius:
            return min(2.0 * radius, self.settings.trust_region_max * self.rho)
        if ratio < 0.25:
            return radius * 0.5
        return radius

    def restored(self, new: PlanState, run: Strategies) -> PlanState | None:
        """A hold-climb step's candidate that lost the thresholds, brought back by at most
        :data:`RESTORATION_STEPS` step QPs of the task alone (no hold row; the
        thresholds' curvature, which the climb's linear model misses, is what they lose
        to); None when the thresholds stay unmet."""
        for _ in range(RESTORATION_STEPS):
            new = new.with_derivatives()
            try:
                qp = build_step(new, default_terms(new))
                ds, res = run.backend.solve(qp)
            except (SolverFailure, SingularJacobian):
                return None
            dq = None if self.hand is None else qp.joint_step(res.x)
            new = self.moved(new, ds, dq)
            if new is None:
                return None
            if new.thresholds_met:
                return new
        return None

    def hold_radius(self, state: PlanState, new: PlanState, outcome: StepOutcome) -> float:
        """The trust region after an accepted step of the hold climb: as
        :meth:`updated_radius`, with the ratio of the hold margin's gain to its
        linearised gain ``g . y``."""
        predicted = outcome.problem.predicted_hold(outcome.ds) - state.hold_margin
        ratio = (new.hold_margin - state.hold_margin) / max(predicted, 1e-300)
        return self.resized(state.radius, ratio, outcome.step_norm)

    def collapsed(self, state: PlanState, run: Strategies, progress: Progress) -> PlanState:
        """The trust region is below its minimum: finish if the targets are met, else the
        pattern search; stalled when it finds nothing. A collapsed hold climb ends for
        the run (the closure phase's raised targets follow, as without the climb)."""
        if self.climbing(state, run):
            run.closure.hold_exhausted = True
        if state.targets_met:
            return self.apply(run.closure.finish(state), state, progress)
        if run.stagnation is not None:  # a candidate: no search, the plan certifies later
            progress.stagnated = True
            note = "the trust region collapsed (no certificate yet)"
            progress.stop(run.closure.search_exhausted(state) or Verdict("stalled", note))
            return state
        found = run.search.step(state)
        if found is None:
            verdict = run.closure.search_exhausted(state)
            progress.stop(verdict or Verdict("stalled"))
            return state
        new, length = found
        progress.record(new, length, 0.0)
        return new

    def conclude(self, state: PlanState, run: Strategies, progress: Progress) -> None:
        """Final checks on the decided status: force closure and the passive hold
        (:func:`dexqp.planning.strategies.task_unmet`), the fallback note."""
        if progress.status == "converged" and (
            unmet := task_unmet(self.context, state.sites, known_epsilon(state), state.hold_margin)
        ):
            progress.status, progress.note = "stalled", unmet
        if fallback := run.backend.summary():
            progress.note = (progress.note + "; " if progress.note else "") + fallback

    # -- the result --------------------------------------------------------------------
    def _result(self, state: PlanState, first: PlanState, progress: Progress, timing: Timing):
        """The :class:`PlanResult` of a finished run (its final state and bookkeeping)."""
        ctx = self.context
        W = state.W if state.W is not None else ctx.wrenches(state.sites)[0]
        delta = np.maximum(0.0, ctx.thresholds - state.supports)
        tp, tm = self.problem.task.t_plus, self.problem.task.t_minus
        status, iterations = progress.status, progress.iterations
        msg = self._message(status, progress.note, iterations, delta, state.epsilon_deficiency)
        q = state.q
        manipulability = None
        if q is not None:
            from dexqp.hand.setup import finger_report

            manipulability = {
                "start": finger_report(self.hand, first.q, first.sites, self.mu),
                "end": finger_report(self.hand, q, state.sites, self.mu),
            }
        return PlanResult(
            problem=self.problem,
            status=status,
            iterations=iterations,
            sites=tuple(state.sites),
            deficiency_plus=delta[:6],
            deficiency_minus=delta[6:12],
            direction_deficiency=delta[12:],
            direction_support=state.supports[12:],
            epsilon=state.epsilon if ctx.min_epsilon > 0 else None,
            epsilon_deficiency=state.epsilon_deficiency,
            objective=state.objective,
            paper_residual_plus=paper_residual(W, tp),
            paper_residual_minus=paper_residual(W, -tm),
            paper_residual_rank=canonical_basis(W).rank,
            history=tuple(progress.history),
            timing=timing,
            message=msg,
            rejected_steps=progress.rejected,
            q=q,
            manipulability_error=None if q is None else state.manipulability_error,
            manipulability=manipulability,
            stagnated=progress.stagnated and status != "converged",
            hold_margin=(
                state.hold_margin if state.hold_margin is not None else ctx.hold_margin(state.sites)
            ),
        )

    def _message(
        self, status: str, note: str, iterations: int, delta: np.ndarray, epsilon: float = 0.0
    ) -> str:
        """The result's one-line message: the status, its note, the deficient terms
        (``epsilon`` the epsilon deficiency [N])."""
        st = self.settings
        labels = direction_names(None if delta.size == 12 else self.context.directions)
        names = [f"{n} ({d:.3g})" for n, d in zip(labels, delta) if d > st.tolerance]
        if epsilon > st.tolerance:
            names.append(f"epsilon ({epsilon:.3g})")
        if status == "converged":
            count = "twelve" if delta.size == 12 else str(delta.size)
            msg = f"task met: all {count} deficiencies <= {st.tolerance:g} after {iterations} steps"
            if self.context.min_epsilon > 0:
                msg += f", epsilon >= {self.context.min_epsilon:g}"
            if self.context.hold > 0:
                msg += f", passive hold {self.context.hold:g} N per N"
            return msg + f" ({note})" if note else msg
        if status == "stalled":
            if note and names:
                return f"stalled: {note}; deficient: " + ", ".join(names)
            if note:
                return f"stalled: {note}"
            return (
                "stalled: no small tangent move of a site lowers the objective; deficient: "
                + ", ".join(names)
                + "; the task must be relaxed"
            )
        return f"iteration limit {st.max_iterations} reached; deficient: " + ", ".join(names)


def plan(problem: GraspProblem, analyse: bool = True, bounds: bool = True) -> PlanResult:
    """Plan ``problem``; returns the chosen run, with the backends that ran
    (:func:`backends_that_ran`) and, as :func:`_plan` says, its bounds and analysis."""
    from dexqp.solvers.gateway import recording

    with recording("step") as steps, recording("ik") as ik:
        chosen = _plan(problem, analyse, bounds)
    return chosen.with_backends(backends_that_ran(problem, steps, ik, chosen))


def backends_that_ran(problem: GraspProblem, steps, ik, result: PlanResult) -> dict:
    """``{step, ik, forces}``: the backends that answered the step QPs and the IK QPs
    (``steps``, ``ik``: :func:`dexqp.solvers.gateway.recording` logs), in the order first
    used (a step backend that failed before the fallback answered counts too), and the
    forces block's method (None without a load or without analysis)."""

    def names(log, first=None) -> list[str]:
        out: list[str] = []
        for item in log:
            name = getattr(item, "solver", None)
            if name is None:
                continue
            if getattr(item, "fallback_reason", None) and first and first not in out:
                out.append(first)
            if name not in out:
                out.append(name)
        return out

    forces = result.forces.get("method") if result.forces else None
    return {"step": names(steps, problem.solver), "ik": names(ik), "forces": forces}


def _plan(problem: GraspProblem, analyse: bool = True, bounds: bool = True) -> PlanResult:
    """Plan ``problem``; returns the chosen run.

    With global guidance (``planner.guidance = "auto"`` and no hand: :func:`guided`) the
    candidates of :mod:`dexqp.planning.candidates` are tried in order, each stopped when
    its merit stagnates, until one converges; else the best is certified
    (:func:`guided_plan`). Without it (``"off"``, or a hand) the plan runs from its start
    points, and from ``settings.multistart`` extra starts if asked, and returns the best
    run (converged first, then lowest objective): the local migration alone.

    The problem's backends and start points are checked first
    (:func:`dexqp.planning.starts.prepare`: an :class:`InputError` naming the task file
    and key). With ``analyse`` (the default) the result carries the final grasp's metrics
    and, for a problem with a load, its forces (computed after planning, outside
    ``timing``).

    With ``bounds`` (the default) the task's bounds are computed first
    (:mod:`dexqp.planning.bounds`): a threshold above its bound ends the plan at once
    with status "infeasible" (:func:`infeasible_result`); every result carries them.
    """
    starts = None  # the projected starts, checked once here when the bounds need them
    if bounds:
        if not approached(problem):
            starts = prepare(problem)
        certified = task_bounds_of(problem, starts)
        if certified.infeasible:
            chosen = infeasible_result(problem, certified)
            return analysed(chosen) if analyse else chosen
    if approached(problem):
        chosen = approach_plan(problem)
    elif guided(problem):
        chosen = guided_plan(problem, starts, certified if bounds else None)
    else:
        chosen = local_plan(problem, starts)
    if bounds and chosen.bounds is None:
        chosen = chosen.with_bounds(certified)
    return analysed(chosen) if analyse else chosen


# -- the task's bounds: certified infeasible tasks stop before planning ------------------
def task_bounds_of(problem: GraspProblem, starts=None):
    """The problem's :class:`dexqp.planning.bounds.TaskBounds`, after the checks planning
    starts with (bad input is reported first). ``starts``: the problem's projected starts
    (:func:`dexqp.planning.starts.prepare`), if already at hand."""
    from dexqp.planning.bounds import task_bounds

    if approached(problem):
        check_backends(problem)
        return task_bounds(problem)
    return task_bounds(problem, prepare(problem) if starts is None else starts)


def infeasible_result(problem: GraspProblem, bounds) -> PlanResult:
    """The result of a task some threshold of which exceeds its bound: status
    "infeasible", no step, the start sites (located on the surface) as its sites."""
    t0 = time.perf_counter()
    if approached(problem):
        sites = [problem.surface.locate(np.asarray(s.start)) for s in problem.sites]
    else:
        sites = prepare(problem)
    ctx = PlanContext.from_problem(problem)
    W = ctx.wrenches(sites)[0]
    supports = ctx.supports(sites)
    eps, eps_deficiency = ctx.epsilon_term(W=W)
    delta = np.maximum(0.0, ctx.thresholds - supports)
    objective = float(ctx.weights @ delta**2)
    if ctx.min_epsilon > 0:
        objective += ctx.epsilon_weight * eps_deficiency**2
    tp, tm = problem.task.t_plus, problem.task.t_minus
    return PlanResult(
        problem=problem,
        status="infeasible",
        iterations=0,
        sites=tuple(sites),
        deficiency_plus=delta[:6],
        deficiency_minus=delta[6:12],
        direction_deficiency=delta[12:],
        direction_support=supports[12:],
        epsilon=eps if ctx.min_epsilon > 0 else None,
        epsilon_deficiency=eps_deficiency,
        objective=objective,
        paper_residual_plus=paper_residual(W, tp),
        paper_residual_minus=paper_residual(W, -tm),
        paper_residual_rank=canonical_basis(W).rank,
        history=(HistoryEntry.start(objective, sites),),
        timing=Timing(bounds.time_s + time.perf_counter() - t0, 0.0, 0.0),
        message=bounds.message(),
        bounds=bounds,
    )


def best_run(runs) -> int:
    """The index of the best of ``runs`` (plan results): converged first, then the lowest
    objective (``minimised``), then the fewest steps."""
    return min(
        range(len(runs)),
        key=lambda r: (not runs[r].converged, runs[r].minimised, runs[r].iterations),
    )


def approached(problem: GraspProblem) -> bool:
    """Whether ``problem``'s palm pose is searched for: a hand with ``approach = "auto"``."""
    return problem.hand is not None and problem.hand.approach == "auto"


def approach_plan(problem: GraspProblem) -> PlanResult:
    """The automatic approach: plan from the best palm poses of
    :func:`dexqp.planning.approach.approach_search` (``hand.approach_candidates`` of
    them, seeded by ``planner.seed``) in order, and stop at the first converged plan;
    else return the best (converged first, then lowest objective, then fewest steps).
    A pose whose hand cannot be seated on its sites (:class:`dexqp.errors.UnreachableSite`)
    is passed over; when every pose is, the first one's error is raised.
    The result's ``starts`` has one record per pose tried (``approach``: the pose, its
    score, whether inverse kinematics reached it; the first also ``approach_search``:
    poses scored, IK runs and times). ``timing.total_s`` includes the search."""
    from dexqp.planning.approach import approach_search

    t0 = time.perf_counter()
    check_backends(problem)  # the sites are placed by the search: only the backends here
    hand = problem.hand
    search = approach_search(problem, hand.approach_candidates, problem.settings.seed)
    runs, chosen, unreachable = [], [], None
    for placed, cand in zip(search.problems, search.chosen, strict=True):
        try:
            runs.append(plan(placed, analyse=False, bounds=False))
        except UnreachableSite as exc:  # this pose's hand cannot be seated: the next one
            unreachable = unreachable or exc
            continue
        chosen.append(cand)
        if runs[-1].converged:
            break
    if not runs:
        raise unreachable
    best = best_run(runs)
    records = []
    for i, (run, cand) in enumerate(zip(runs, chosen, strict=True)):
        rec = run.start_record(i, i == best)
        rec["approach"] = cand.record(i)
        records.append(rec)
    records[0]["approach_search"] = search.timing()
    timing = Timing.combined(time.perf_counter() - t0, (r.timing for r in runs))
    return runs[best].with_starts(records, timing)


def guided(problem: GraspProblem) -> bool:
    """Whether ``problem`` is planned with global guidance: ``planner.guidance = "auto"``
    and no hand (hand problems keep their palm pose's start sites)."""
    return problem.settings.guidance == "auto" and problem.hand is None


def local_plan(problem: GraspProblem, starts=None) -> PlanResult:
    """The local migration from the problem's starts (and its multistart starts);
    ``starts``: those starts already projected (:func:`dexqp.planning.starts.prepare`)."""
    t0 = time.perf_counter()
    planner = Planner(problem)
    runs = [planner.run(prepare(problem) if starts is None else starts)]
    for starts in extra_starts(problem, problem.settings.multistart, problem.settings.seed):
        runs.append(planner.run(project_starts(problem, starts)))
    if len(runs) == 1:
        return runs[0]
    best = best_run(runs)
    records = [r.start_record(i, i == best) for i, r in enumerate(runs)]
    timing = Timing.combined(time.perf_counter() - t0, (r.timing for r in runs))
    return runs[best].with_starts(records, timing)


def guided_plan(problem: GraspProblem, starts=None, bounds=None) -> PlanResult:
    """Global guidance, then the local migration from the best start sets (``starts``:
    the problem's starts already projected, :func:`dexqp.planning.starts.prepare`;
    ``bounds``: the task's :class:`dexqp.planning.bounds.TaskBounds`, None when not
    asked for).

    1. The object model (:class:`dexqp.grasp.object_model.ObjectModel`, N =
       ``planner.sample_points``, cached) is built; its time is ``timing.model_s``,
       not part of ``timing.total_s``.
    2. The candidates (:mod:`dexqp.planning.candidates`): the user's start, the
       multistart starts and the best guided sets, at most ``planner.candidates``,
       ordered by score, the first that meets the task in force closure first (with a
       task epsilon: a set that also meets the epsilon first, else every candidate
       rescored with it, :func:`dexqp.planning.candidates.candidate_order`).
       When no candidate (the plain search's sets and the user's starts included) meets
       the thresholds, the joint bound of the axes is computed
       (:func:`dexqp.planning.bounds.joint_bound`); a certified one ends the plan,
       status "infeasible", with it in the result's bounds (only with ``bounds``).
    3. Each candidate is planned in turn as a run that stops when its merit stagnates
       or its trust region collapses (:meth:`Planner.run` with ``candidate``); the
       first that converges is the answer.
    4. Else the best (lowest objective) gets the stall certificate (the pattern search
       of :class:`dexqp.planning.strategies.PatternSearch`): a move that lowers the
       objective starts another stagnation-stopped run from there, until none does
       (stalled, certified) or the runs after the candidates together reach
       ``max_iterations``.
    """
    from dexqp.grasp.object_model import ObjectModel
    from dexqp.planning import candidates as cands

    st = problem.settings
    tm = time.perf_counter()
    model = ObjectModel.build(problem.surface, st.sample_points, st.seed)
    model_s = time.perf_counter() - tm
    t0 = time.perf_counter()
    planner = Planner(problem)
    ctx = planner.context
    starts = prepare(problem) if starts is None else starts
    user = [cands.scored(ctx, starts, "user")]
    for extra in extra_starts(problem, st.multistart, st.seed):
        user.append(cands.scored(ctx, project_starts(problem, extra), "multistart"))
    order = cands.candidate_order(ctx, model, starts, user, st.candidates)
    if bounds is not None and order[0].score < 1.0:
        joint = unmet_joint_bound(ctx, model, starts, user)
        if joint is not None and joint.certified:
            out = infeasible_result(problem, replace(bounds, joint=joint))
            timing = replace(
                out.timing,
                total_s=out.timing.total_s + time.perf_counter() - t0,
                model_s=model_s,
                selection_s=time.perf_counter() - t0,
            )
            return replace(out, timing=timing)
    selection_s = time.perf_counter() - t0
    runs = []
    for c in order:
        runs.append(planner.run(c.sites, candidate=True))
        if runs[-1].converged:
            break
    best = min(range(len(runs)), key=lambda r: (not runs[r].converged, runs[r].minimised))
    chosen, certificate_s, extra_runs = runs[best], 0.0, []
    if not chosen.converged:
        chosen, certificate_s, extra_runs = certify(planner, chosen)
    records = [
        r.candidate_record(i, c.source, c.score, c.objective, i == best)
        for i, (r, c) in enumerate(zip(runs, order))
    ]
    timing = Timing.combined(time.perf_counter() - t0, (r.timing for r in runs + extra_runs))
    timing = replace(timing, model_s=model_s, selection_s=selection_s, certificate_s=certificate_s)
    return chosen.with_candidates(records, len(runs), timing)


def unmet_joint_bound(ctx: PlanContext, model, starts, user):
    """The joint bound of the axes (:func:`dexqp.planning.bounds.joint_bound`) when no
    set of the plain guided search (memoised: the candidates' own search) and no user
    candidate meets the thresholds; else None (the task is met somewhere: nothing to
    prove)."""
    from dexqp.planning import candidates as cands
    from dexqp.planning.bounds import joint_bound

    st = ctx.settings
    keep = cands.EPSILON_POOL if ctx.min_epsilon > 0 else None
    plain = cands.guided(ctx, model, starts, st.candidates, keep=keep, pull=False)
    if any(c.score >= 1.0 for c in list(plain) + list(user)):
        return None
    k = ctx.problem.contact
    C = model.contributions(
        k.friction, k.cone_edges, ctx.center, ctx.rho, k.torsional_friction, ctx.directions
    )
    fixed = [p for p, free in zip(starts, ctx.free) if not free]
    base = ctx.supports(fixed) if fixed else np.zeros(C.shape[1])
    return joint_bound(ctx.problem, C, base, int(ctx.free.sum()))


#: what one pattern-search step of the certificate counts against its budget of
#: ``planner.max_iterations``, in step QPs: a step evaluates every site's moves (about
#: 256 for four free sites), which costs about as much as 20-25 step QPs (measured on
#: blob-like meshes with ``min_epsilon``, where each move builds a 6-D hull: 0.2 s a search
#: step, 8 ms a QP step). Counted as one, a certificate that kept finding small epsilon
#: gains ran 30 search steps (7.6 s of an 11 s plan).
SEARCH_STEP_COST = 20


def certify(planner: Planner, best: PlanResult) -> tuple[PlanResult, float, list[PlanResult]]:
    """The stall certificate on the best candidate (:func:`guided_plan`, step 4): (the
    final result, the pattern search's time [s], the runs it started). Its budget is
    ``planner.max_iterations`` step QPs, a search step counting SEARCH_STEP_COST.

    The certificate also stops, uncertified, once its rate of progress cannot reach the
    task within what is left of the budget (:func:`out_of_reach`): after a round (a
    search step and the run it started) that lowered the objective by ``g`` at a cost
    of ``c`` step QPs, a round more is planned only if ``A g (budget - spent) / c >=
    objective``, with an allowance A = :data:`CERTIFICATE_ALLOWANCE` for rounds that go
    faster than the last (measured: docs/planner.md)."""
    ctx = planner.context
    search = PatternSearch(ctx)
    budget = planner.settings.max_iterations
    spent, certificate_s, extra = 0, 0.0, []
    result = best
    while True:
        if result.converged or result.status == "max_iterations":
            return result, certificate_s, extra
        state = planner.start(list(result.sites))
        if state.thresholds_met:  # the closure phase's verdict stands
            return result, certificate_s, extra
        t0 = time.perf_counter()
        found = search.step(state)
        certificate_s += time.perf_counter() - t0
        if found is None:
            delta = np.maximum(0.0, ctx.thresholds - state.supports)
            msg = planner._message(
                "stalled", "", result.iterations, delta, state.epsilon_deficiency
            )
            return (
                replace(result, status="stalled", message=msg, stagnated=False),
                (certificate_s),
                extra,
            )
        if spent >= budget:
            return result, certificate_s, extra
        run = planner.run(found[0].sites, candidate=True)
        extra.append(run)
        cost = SEARCH_STEP_COST + run.iterations
        spent += cost
        before, result = result, result.continued(run)
        if result.status == "stalled" and out_of_reach(
            before.objective, result.objective, cost, budget - spent
        ):
            note = (
                f"the stall certificate's last round lowered the objective by "
                f"{before.objective - result.objective:.3g} in {cost} step QPs, too slow to "
                f"meet the task within the remaining {max(budget - spent, 0)} of "
                f"planner.max_iterations (not certified)"
            )
            delta = np.concatenate(
                [result.deficiency_plus, result.deficiency_minus, result.direction_deficiency]
            )
            msg = planner._message(
                "stalled", note, result.iterations, delta, result.epsilon_deficiency
            )
            return replace(result, message=msg), certificate_s, extra


#: how much faster than its last round the stall certificate's progress may become before
#: :func:`out_of_reach` gives up: a round's gain is not a bound on the next (on blob_119,
#: a certificate whose last round projected to 0.85 of the objective within the budget
#: converged in the rounds after it)
CERTIFICATE_ALLOWANCE = 4.0


def out_of_reach(before: float, after: float, cost: float, left: float) -> bool:
    """Whether an objective that fell from ``before`` to ``after`` [N^2] in ``cost`` step
    QPs cannot reach 0 within ``left`` more even at :data:`CERTIFICATE_ALLOWANCE` times
    that rate: ``A (before - after) left / cost < after`` (:func:`certify`)."""
    gain = max(before - after, 0.0)
    return CERTIFICATE_ALLOWANCE * gain * max(left, 0.0) < after * max(cost, 1)


def analysed(result: PlanResult) -> PlanResult:
    """The result with its grasp metrics and, with a ``[load]``, its forces (computed
    after planning, outside ``timing``)."""
    from dexqp.planning.analysis import site_forces, site_metrics

    problem = result.problem
    return result.with_analysis(
        site_metrics(problem, result.sites), site_forces(problem, result.sites, result.q)
    )
