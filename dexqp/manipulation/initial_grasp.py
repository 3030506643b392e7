"""The initial grasp of a manipulation: one the commanded motion can be carried out from.

:func:`dexqp.manipulation.manipulate` without a grasp plans one (rule 1's "no contact
system yet"). A grasp planned for the task alone (:func:`dexqp.planning.planner.plan`)
knows nothing of the motion: its palm pose is the automatic approach's first that
converges, and the manipulator's prerogative aligns each finger's manipulability ellipsoid
with the task's velocities, not with the ones the motion asks. :func:`initial_grasp`
plans it for the motion:

1. **Task velocities from the motion** (``motion.grasp_velocities``): the fingertip
   velocity finger f needs at its site p_f (outward normal n_f, pad radius rho_f) is the
   velocity of its pad centre ``x_f = p_f + rho_f n_f`` under the motion at s = 0
   (:func:`dexqp.manipulation.rules.site_velocity`)

       v_f = S (dx_f/ds) / max_g |dx_g/ds|,     dx/ds = theta a x (x - c) + t     [m/s]

   (a the rotation axis, theta the angle [rad], c the centre of mass, t the translation):
   the fastest site moves at the speed S [m/s], the largest speed of the hand's task
   velocities, or :data:`DEFAULT_SPEED` when it gives none. The sites are the start sites
   of each palm pose (the approach's projected fingertips); they stay fixed while the
   planner migrates the sites. ``"auto"`` (the default) uses them when the hand gives no
   task velocities, ``"motion"`` always, ``"task"`` never. With N = 0 below and
   ``approach = "auto"`` the planner's search places the sites, so the hand's task
   velocities are kept.
2. **The palm pose chosen by look-ahead** (``motion.grasp_candidates`` = N > 0, a hand
   with ``approach = "auto"``): the approach's N best palm poses
   (:func:`dexqp.planning.approach.approach_search`) are each planned, and from each
   converged grasp rule 2 alone (no gait) is run over the first K steps of the motion
   (``motion.grasp_lookahead`` = K; 0: all of them); the grasp whose rule 2 passes the
   envelope for the most steps is taken, ties broken by the manipulability pi of the
   initial state, then by the approach's order. The search stops at the first grasp that
   passes all K. With a given palm pose the one plan is taken. N = 0: the planner's own
   choice (:func:`dexqp.planning.planner.plan`: the approach's first converged pose).

The look-ahead is the manipulation loop's (``carried``:
:func:`dexqp.manipulation.sequence._lookahead`), so a grasp is judged by the same
envelope the manipulation keeps.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from dexqp.errors import DexqpError, InputError, UnreachableSite
from dexqp.manipulation import rules
from dexqp.manipulation.motion import Motion, MSpaceWeights

#: [m/s] the fastest site's speed of the task velocities from the motion when the hand gives
#: none (the examples' 5 cm/s)
DEFAULT_SPEED = 0.05

__all__ = [
    "DEFAULT_SPEED",
    "GraspCandidate",
    "InitialGrasp",
    "initial_grasp",
    "motion_task_velocities",
    "start_grip",
]


@dataclass(frozen=True)
class GraspCandidate:
    """One palm pose planned and looked ahead from (:func:`initial_grasp`).

    Attributes:
        index: its place among the approach's chosen poses (0 for a given pose).
        status: the plan's status ("unreachable" when the hand could not be seated).
        steps: how far rule 2 alone carried the motion from its grasp, in steps (halved
            steps counted, :func:`dexqp.manipulation.sequence._lookahead`; 0 when the
            plan did not converge).
        pi: the manipulability pi of the initial state (nan when not converged).
        cpu_s: [s] CPU time of its plan and look-ahead.
    """

    index: int
    status: str
    steps: float
    pi: float
    cpu_s: float

    def note(self) -> str:
        if self.status != "converged":
            return f"pose {self.index}: {self.status}"
        return f"pose {self.index}: {self.steps} steps, pi {self.pi:.3f}"


@dataclass(frozen=True)
class InitialGrasp:
    """The outcome of :func:`initial_grasp`.

    Attributes:
        grasp: the chosen plan (a :class:`dexqp.planning.result.PlanResult`).
        candidates: the poses planned, in the approach's order (empty with N = 0).
        chosen: the index into ``candidates`` of the grasp taken (None with N = 0).
        lookahead: K, the steps each grasp was looked ahead over.
        velocities: whether the task velocities came from the motion.
        cpu_s: [s] CPU time of the whole choice (search, plans, look-aheads).
    """

    grasp: object
    candidates: tuple[GraspCandidate, ...]
    chosen: int | None
    lookahead: int
    velocities: bool
    cpu_s: float

    def note(self) -> str:
        """One line for the "migrate" event."""
        head = f"no contact system yet: planned, {self.grasp.status}"
        if self.velocities:
            head += " (task velocities from the motion)"
        if self.chosen is None:
            return head
        c = self.candidates[self.chosen]
        return (
            f"{head}; palm pose {c.index} of {len(self.candidates)} planned: rule 2 alone"
            f" passes {c.steps} of {self.lookahead} steps from it"
            f" ({'; '.join(x.note() for x in self.candidates)})"
        )


def motion_task_velocities(problem, motion: Motion, starts) -> dict[str, np.ndarray]:
    """``{finger: (1, 3)}`` [m/s] the task velocities from the motion at the sites
    ``starts`` ((n, 3) [m], object frame, one per site-making finger; projected onto the
    surface): ``v_f`` of the module docstring."""
    setup = problem.hand
    hand = setup.hand
    rho = dict(zip(hand.finger_names, map(float, hand.pad_radii)))
    points = [problem.surface.locate(np.asarray(x, float)) for x in starts]
    rates = {}
    for f, sp in zip(setup.fingers, points, strict=True):
        x = np.asarray(sp.position, float) + rho[f] * np.asarray(sp.normal, float)
        rates[f] = rules.site_velocity(motion, problem.center, x, np.eye(3))
    fastest = max(float(np.linalg.norm(v)) for v in rates.values())
    if not fastest > 0:  # no site moves (cannot happen for a nonzero motion): none asked
        return {}
    given = [np.linalg.norm(np.asarray(v, float).reshape(-1, 3), axis=1) for v in
             setup.task_velocities.values()]  # fmt: skip
    speed = max((float(s.max()) for s in given if s.size), default=DEFAULT_SPEED)
    return {f: (speed * v / fastest)[None, :] for f, v in rates.items() if np.linalg.norm(v) > 0}


def _uses_motion(problem, motion: Motion) -> bool:
    mode = motion.grasp_velocities
    return mode == "motion" or (mode == "auto" and not problem.hand.task_velocities)


def _with_velocities(problem, motion: Motion):
    """The problem with its hand's task velocities from the motion at its start sites."""
    starts = [s.start for s in problem.sites]
    v = motion_task_velocities(problem, motion, starts)
    return replace(problem, hand=replace(problem.hand, task_velocities=v))


def start_grip(ctx: rules.Context, grasp) -> rules.Grip:
    """The manipulation's state 0 from a converged plan: its sites, its joints, every
    finger placed where it touches."""
    theta = ctx.hand.joints(grasp.q)
    sites = {f: sp for f, sp in zip(ctx.fingers, grasp.sites)}
    grip = rules.Grip(0.0, sites, theta, {f: sp.position.copy() for f, sp in sites.items()})
    return replace(grip, tips=ctx.tips(0.0, theta, sites))


def initial_grasp(
    problem,
    motion: Motion,
    weights: MSpaceWeights,
    carried: Callable[[rules.Context, rules.Grip, float, int], float],
) -> InitialGrasp:
    """Plan the initial grasp of ``problem`` for ``motion`` (module docstring).

    ``carried(ctx, grip, ds, K)``: how far, in rule-2 steps of ``ds`` (at most K), the
    grip follows the motion within the envelope from ``grip``. Raises what
    :func:`dexqp.planning.planner.plan` raises (InputError for bad input, DexqpError for
    a numerical failure) when no pose could be planned at all.
    """
    from dexqp.planning.planner import analysed, approached, best_run, plan

    c0 = time.process_time()
    velocities = _uses_motion(problem, motion)
    K = motion.grasp_lookahead or motion.steps()
    N = motion.grasp_candidates
    if N == 0 or not approached(problem):
        velocities = velocities and not approached(problem)  # the search places the sites
        grasp = plan(_with_velocities(problem, motion) if velocities else problem)
        return InitialGrasp(grasp, (), None, K, velocities, time.process_time() - c0)
    from dexqp.planning.approach import approach_search

    search = approach_search(problem, N, problem.settings.seed)
    ds = 1.0 / motion.steps()
    cands: list[GraspCandidate] = []
    plans = []
    best = None
    first_error = None
    for i, placed in enumerate(search.problems):
        t0 = time.process_time()
        if velocities:
            placed = _with_velocities(placed, motion)
        try:
            run = plan(placed, analyse=False, bounds=False)
        except InputError:
            raise
        except UnreachableSite as exc:
            first_error = first_error or exc
            cands.append(
                GraspCandidate(i, "unreachable", 0, float("nan"), time.process_time() - t0)
            )
            plans.append(None)
            continue
        steps, pi = 0, float("nan")
        if run.converged:
            ctx = rules.Context(problem, motion, weights, run.q)
            grip = start_grip(ctx, run)
            pi = ctx.evaluate(grip)[0].pi
            try:
                steps = carried(ctx, grip, ds, K)
            except DexqpError:  # a numerical failure of the look-ahead: no step passes
                steps = 0
        cands.append(GraspCandidate(i, run.status, steps, pi, time.process_time() - t0))
        plans.append(run)
        if run.converged:
            key = (steps, pi)
            if best is None or key > best[0]:
                best = (key, i)
            if steps >= K:
                break
    if best is None:  # no pose converged: the planner's best failure, as plan() returns it
        tried = [r for r in plans if r is not None]
        if not tried:
            raise first_error
        grasp = tried[best_run(tried)]
        return InitialGrasp(grasp, tuple(cands), None, K, velocities, time.process_time() - c0)
    chosen = best[1]
    grasp = analysed(plans[chosen])
    return InitialGrasp(grasp, tuple(cands), chosen, K, velocities, time.process_time() - c0)
