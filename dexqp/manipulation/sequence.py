"""The manipulation loop (paper section 4): rule 2 while the conditioning meets the task,
rule 1 when it falls below, until the goal is reached or no rule improves the state.

At each state (:func:`manipulate`):

1. *Goal*: the remaining rotation and translation within the motion's tolerances:
   status ``"reached"``.
2. *Rule 2*: a trial step ``ds = min(1 / motion.steps(), 1 - s)``
   (:func:`dexqp.manipulation.rules.move`). It is taken when the fingers follow it (IK
   within the joint limits and, with ``motion.clearance``, the links out of the object)
   and the state after it stays in the envelope: ``pi >=
   motion.min_manipulability``, every finger's directional joint margin ``>=
   motion.min_joint_margin`` [rad] (:mod:`dexqp.manipulation.m_space`) and, when the task
   asks a passive hold, the moved grip's margin ``m(task.hold) >= 0`` (the full-contact
   states keep the task's hold; a lifted subset keeps ``motion.lift_hold``,
   :func:`dexqp.manipulation.rules.hold`).
3. *Rule 1* otherwise: among the fingers in contact whose removal leaves contacts that
   alone meet the hold requirement (:func:`dexqp.manipulation.rules.hold`), each is
   relocated (:func:`dexqp.manipulation.rules.relocate`) from its reset point and from its
   current site, and, when neither lets the next LOOKAHEAD steps pass, from its reset
   point with a joint margin (RELOCATION_JOINT_MARGIN) and, with ``motion.clearance``, a
   blocking finger from its reset point with a link clearance margin
   (RELOCATION_CLEARANCE_MARGIN); the relocations are ranked by how far the motion gets
   from the placed grip (:func:`_lookahead`: at most LOOKAHEAD steps, halved steps
   counted), then by the ``T`` of the placed state.
   It is taken when the motion gets farther from it than from the current grip, or when
   it relocates a blocking finger, raises ``T`` and moves its site by at least
   MIN_RELOCATION [m]; recorded as three events and
   states: ``lift`` (the finger off), ``relocate`` (the finger above its new site),
   ``place`` (on it). When the finger that blocks the step cannot be lifted (the others do
   not hold the object alone), a *preparatory* gait relocates another finger with the task
   "the contacts without the blocking finger in force closure" (and the full task met
   with it), so that the blocking finger can be lifted next.
4. When neither rule helps, the step is halved (at most twice) and tried again; then the
   manipulation stops with status ``"relax_task"`` and ``relax`` naming what to relax.

Without an initial grasp, rule 1's "no contact system yet" case plans one for the motion
(:func:`dexqp.manipulation.initial_grasp.initial_grasp`: every site migrates, the palm
pose the one of the approach's from which rule 2 alone carries the motion farthest): a
``"migrate"`` event.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from dexqp.errors import DexqpError, InputError
from dexqp.manipulation import rules
from dexqp.manipulation.initial_grasp import initial_grasp, start_grip
from dexqp.manipulation.motion import Motion, MSpaceWeights
from dexqp.manipulation.result import (
    ContactState,
    ManipulationEvent,
    ManipulationResult,
    ManipulationState,
    ObjectPose,
)

#: how often the rule-2 step is halved when rule 1 cannot restore the conditioning
HALVINGS = 2
#: rule 1 ranks the relocations by how many of the next LOOKAHEAD steps they let pass
LOOKAHEAD = 3
#: [rad] hand.joint_margin of rule 1's later relocations of a finger, tried when the others
#: do not let the next LOOKAHEAD steps pass (the planner then keeps its joints this far off
#: their limits where it can)
RELOCATION_JOINT_MARGIN = 0.1
#: [m] the link clearance margin (the links off the object and the digits apart) of rule
#: 1's last relocation of a finger, tried when none of the others lets the next LOOKAHEAD
#: steps pass: a finger placed with the hand's 1 mm margin is often placed where the turn
#: carries its links into a neighbouring digit's within a step
RELOCATION_CLEARANCE_MARGIN = 3e-3
#: [m] a relocation that moves the site by less than this is no gait unless it lets the
#: motion get farther (a gait that only raises T there repeats itself)
MIN_RELOCATION = 1e-3


class _Recorder:
    """The sequence of events and states as it is built."""

    def __init__(self, ctx: rules.Context, progress):
        self.ctx = ctx
        self.progress = progress
        self.events: list[ManipulationEvent] = []
        self.states: list[ManipulationState] = []

    def state(self, grip: rules.Grip, theta=None) -> ManipulationState:
        ctx = self.ctx
        theta = grip.theta if theta is None else theta
        R, p = ctx.pose(grip.s)
        point, _ = ctx.evaluate(replace(grip, theta=np.asarray(theta)))
        tips = ctx.tips(grip.s, theta, grip.sites)
        pose = ctx.hand.palm_pose(ctx.q_base(theta))
        st = ManipulationState(
            index=len(self.states),
            progress=float(grip.s),
            object=ObjectPose.from_matrix(R, p),
            contacts=tuple(
                ContactState(f, sp.position.copy(), sp.normal.copy(), np.array([sp.t1, sp.t2]))
                for f, sp in grip.sites.items()
            ),
            q=dict(zip(ctx.hand.joint_names, (float(t) for t in theta))),
            palm_position=np.asarray(pose.position, float).copy(),
            palm_quaternion_xyzw=np.asarray(pose.quaternion_xyzw, float).copy(),
            m_space=point,
            fingertips={f: rules.to_base(R, p, x) for f, x in tips.items()},
        )
        self.states.append(st)
        return st

    def event(self, rule: int, kind: str, finger, grip, note: str = "", theta=None) -> None:
        st = self.state(grip, theta)
        ev = ManipulationEvent(len(self.events), rule, kind, finger, st.index, note)
        self.events.append(ev)
        if self.progress is not None:
            self.progress(ev, st)


def _check(problem, motion, weights):
    from dexqp.planning.problem import GraspProblem

    if not isinstance(problem, GraspProblem):
        raise InputError("problem", "a GraspProblem (dexqp.load_task)", type(problem).__name__)
    if problem.hand is None:
        raise InputError("hand", "a [hand] section: manipulation moves the object with a hand")
    if not isinstance(motion, Motion):
        raise InputError("motion", "a Motion (dexqp.manipulation.Motion)", type(motion).__name__)
    if weights is not None and not isinstance(weights, MSpaceWeights):
        raise InputError("motion.weights", "an MSpaceWeights", type(weights).__name__)


def _reached(motion: Motion, s: float) -> bool:
    rot, tr = motion.remaining(s)
    return rot <= motion.tolerance_deg + 1e-12 and tr <= motion.tolerance_m + 1e-15


def manipulate(
    problem,
    motion: Motion,
    weights: MSpaceWeights | None = None,
    *,
    grasp=None,
    progress: Callable[[ManipulationEvent, ManipulationState], None] | None = None,
) -> ManipulationResult:
    """Carry out ``motion`` with ``problem``'s hand (module docstring).

    Args:
        problem: a grasp problem with a hand (:func:`dexqp.io.taskfile.load_task`).
        motion: the commanded object motion (base frame = the object frame at state 0).
        weights: the M-space weights (default A = B = C = 1).
        grasp: the initial grasp (a converged :class:`dexqp.planning.result.PlanResult` of
            ``problem``); None plans one (a "migrate" event).
        progress: called with each event and the state it led to.

    Returns:
        :class:`dexqp.manipulation.result.ManipulationResult`.
    """
    _check(problem, motion, weights)
    weights = MSpaceWeights() if weights is None else weights
    t0 = time.perf_counter()
    migrated = grasp is None
    failure = chosen = None
    if migrated:
        try:
            chosen = initial_grasp(problem, motion, weights, _lookahead)
            grasp = chosen.grasp
        except InputError:
            raise
        except DexqpError as exc:  # a numerical failure of the planner: reported
            failure = f"no initial grasp: {exc}"
    t_grasp = time.perf_counter() - t0
    model = {
        "friction": problem.contact.friction,
        "cone_edges": problem.contact.cone_edges,
        "torque_scale": problem.rho,
        "center_of_mass": problem.center,
    }
    task = {"positive": problem.task.t_plus, "negative": problem.task.t_minus}
    if failure is not None:
        total = time.perf_counter() - t0
        return ManipulationResult(
            "relax_task", motion, weights, model, task, (), (), "task.robustness", failure,
            {"grasp": t_grasp, "rules": 0.0, "total": total},
        )  # fmt: skip
    if grasp.q is None or len(grasp.sites) != len(problem.hand.fingers):
        raise InputError("grasp", "a plan result of the problem's hand", grasp.status)
    ctx = rules.Context(problem, motion, weights, grasp.q)
    grip = start_grip(ctx, grasp)
    rec = _Recorder(ctx, progress)

    def finish(status, message, relax=None):
        total = time.perf_counter() - t0
        return ManipulationResult(
            status=status,
            motion=motion,
            weights=weights,
            model=model,
            task=task,
            events=tuple(rec.events),
            states=tuple(rec.states),
            relax=relax,
            message=message,
            timing={"grasp": t_grasp, "rules": total - t_grasp, "total": total},
        )

    if migrated:
        rec.event(1, "migrate", None, grip, chosen.note())
    else:
        rec.state(grip)
    if not grasp.converged:
        only_epsilon = grasp.deficient() == ["epsilon"]
        relax = "task.min_epsilon" if only_epsilon else "task.robustness"
        return finish("relax_task", f"the initial grasp {grasp.status}: {grasp.message}", relax)

    step = 1.0 / motion.steps()
    gaits_in_a_row = 0
    while True:
        if _reached(motion, grip.s):
            return finish("reached", _summary(rec, "goal reached"))
        if len(rec.events) >= motion.max_events:
            return finish("max_events", _summary(rec, f"{motion.max_events} events"))
        ds = min(step, 1.0 - grip.s)
        trial = rules.move(ctx, grip, ds)
        why = _envelope(ctx, trial)
        if why is None:
            grip = trial.grip
            gaits_in_a_row = 0
            rec.event(2, "move", None, grip, f"s = {grip.s:.4f}")
            continue
        gait, placed = None, set()
        if gaits_in_a_row < 2 * len(ctx.fingers):
            gait = _rule1(ctx, grip, ds, trial, why, placed)
        if gait is not None:
            gaits_in_a_row += 1
            for kind, finger, g, th, note in gait:
                rec.event(1, kind, finger, g, note, th)
            grip = gait[-1][2]
            continue
        moved = False
        for h in range(1, HALVINGS + 1):
            small = rules.move(ctx, grip, ds / 2**h)
            if _envelope(ctx, small) is None:
                grip = small.grip
                rec.event(2, "move", None, grip, f"s = {grip.s:.4f} (step / {2**h}: {why[1]})")
                moved = True
                break
        if moved:
            gaits_in_a_row = 0
            continue
        relax, reason = _relax(ctx, grip, trial, why, placed)
        return finish("relax_task", _summary(rec, f"no rule improves the state: {reason}"), relax)


def _summary(rec: _Recorder, head: str) -> str:
    last = rec.states[-1]
    m = rec.ctx.motion
    done = []
    if m.rotation_angle_deg:
        done.append(f"{last.progress * abs(m.rotation_angle_deg):.1f} deg")
    if np.any(np.asarray(m.translation)):
        done.append(f"{last.progress * float(np.linalg.norm(m.translation)) * 1e3:.1f} mm")
    gaits = sum(e.kind == "place" for e in rec.events)
    moves = sum(e.kind == "move" for e in rec.events)
    return f"{head}: s = {last.progress:.3f} ({', '.join(done)}), {moves} moves, {gaits} gaits"


def _envelope(ctx: rules.Context, trial: rules.Move):
    """None when the trial step stays in the envelope, else ``(kind, note)`` with kind
    "ik", "manipulability", "joint_margin" or "hold" (the moved grip's passive-hold
    margin ``m(L) < 0`` at the task's ``L = task.hold``, when it asks one: the
    full-contact states keep the task's hold, so rule 1 fires before it is lost)."""
    if trial.grip is None:
        if _clearance_refused(ctx, trial):
            return "ik", (
                f"{', '.join(trial.unreachable)} cannot follow within the clearance (violated"
                f" by {trial.violation:.2g} m)"
            )
        worst = max(trial.unreachable, key=lambda f: trial.residuals.get(f, np.inf))
        return "ik", f"{', '.join(trial.unreachable)} cannot follow ({worst} stays" + (
            f" {trial.residuals[worst]:.2g} m away)"
        )
    point, fingers = ctx.evaluate(trial.grip)
    m = ctx.motion
    if point.pi < m.min_manipulability:
        low = min(fingers, key=lambda f: f.factor)
        return "manipulability", f"pi {point.pi:.3g} < {m.min_manipulability:g} ({low.finger})"
    tight = [f for f in fingers if f.margin < m.min_joint_margin]
    if tight:
        low = min(tight, key=lambda f: f.margin)
        return "joint_margin", (
            f"{low.finger}: joint margin {low.margin:.3g} rad < {m.min_joint_margin:g}"
        )
    margin = ctx.hold_margin(list(trial.grip.sites.values()))
    if margin is not None and not margin >= 0:
        return "hold", (
            f"passive-hold margin {margin:.3g} < 0 at {ctx.plan_context.hold:g} N per N (task.hold)"
        )
    return None


def _clearance_refused(ctx: rules.Context, trial: rules.Move) -> bool:
    """Whether the trial step's fingers reached their sites but the clearance was
    violated (``trial.unreachable`` then lists the violating fingers, worst first)."""
    return bool(
        trial.grip is None
        and trial.violation > ctx.clearance_tolerance
        and all(r <= rules.TIP_TOLERANCE for r in trial.residuals.values())
    )


def _blocking(ctx: rules.Context, grip: rules.Grip, trial: rules.Move, why) -> list[str]:
    """The fingers that block the step, worst first."""
    if why[0] == "ik" and _clearance_refused(ctx, trial):
        return list(trial.unreachable)
    if why[0] == "ik":
        return sorted(trial.unreachable, key=lambda f: -trial.residuals.get(f, np.inf))
    _, fingers = ctx.evaluate(trial.grip)
    key = (lambda f: f.factor) if why[0] == "manipulability" else (lambda f: f.margin)
    ranked = sorted(fingers, key=key)
    return [f.finger for f in ranked][:1]


def _gait_events(ctx, grip, finger, rel: rules.Relocation, note: str):
    lifted = replace(grip, sites={f: sp for f, sp in grip.sites.items() if f != finger})
    hover_grip = replace(lifted, placed=rel.grip.placed)
    out = [("lift", finger, lifted, None, note)]
    out.append(("relocate", finger, hover_grip, rel.hover, "the finger above its new site"))
    out.append(("place", finger, rel.grip, None, f"placed: T = {ctx.evaluate(rel.grip)[0].T:.3f}"))
    return out


def _lookahead(ctx: rules.Context, grip: rules.Grip, ds: float, steps: int | None = None) -> float:
    """How far, in rule-2 steps of ``ds``, the grip follows the motion from ``grip`` within
    the envelope, at most ``steps`` (default LOOKAHEAD; all of them when the goal comes
    first): steps of ``ds`` one after the other, a step that fails tried again at ``ds /
    2^h`` (h <= HALVINGS, as the sequence does), so a grip that follows a quarter step
    more counts ``0.25`` more: rule 1 ranks gaits by it, and a gait that takes the motion
    farther without letting a whole step pass (a second blocking finger still blocks) is
    told from one that does not."""
    steps = LOOKAHEAD if steps is None else steps
    done = 0.0
    while done < steps - 1e-9:
        if _reached(ctx.motion, grip.s):
            return float(steps)
        for h in range(HALVINGS + 1):
            d = min(ds / 2**h, (steps - done) * ds)
            trial = rules.move(ctx, grip, min(d, 1.0 - grip.s))
            if _envelope(ctx, trial) is None:
                break
        else:
            return done
        grip = trial.grip
        done += d / ds
    return float(steps)


def _rule1(ctx: rules.Context, grip: rules.Grip, ds: float, trial: rules.Move, why, placed=None):
    """A gait that restores the conditioning, as ``[(kind, finger, grip, theta, note)]``
    for the lift, relocate and place events; None when no gait improves the state.
    ``placed`` (a set) collects the fingers with a relocation that met the task."""
    placed = set() if placed is None else placed
    T0 = ctx.evaluate(grip)[0].T
    blocking = _blocking(ctx, grip, trial, why)
    in_contact = [f for f in ctx.fingers if f in grip.sites]
    liftable = [
        f for f in in_contact if rules.hold(ctx, grip, [g for g in in_contact if g != f]).ok
    ]
    order = [f for f in blocking if f in liftable] + [f for f in liftable if f not in blocking]
    here = _lookahead(ctx, grip, ds)  # how far the motion gets without a gait
    best = None
    for f in order:
        lifted = replace(grip, sites={g: sp for g, sp in grip.sites.items() if g != f})
        reset = rules.reset_point(ctx, grip, f)
        starts = [reset]
        if np.linalg.norm(reset - grip.sites[f].position) > 1e-3:
            starts.append(grip.sites[f].position)  # from where it is
        tries = [(start, None, None) for start in starts]
        # then, while none lets the next LOOKAHEAD steps pass: the joints kept off their
        # limits, the links kept farther off the object and the other digits
        later = [(reset, max(ctx.setup.joint_margin, RELOCATION_JOINT_MARGIN), None)]
        if ctx.clearance is not None and f in blocking:
            later.append((reset, None, max(ctx.clearance.margin, RELOCATION_CLEARANCE_MARGIN)))
        steps = 0.0
        while tries:
            start, g, c = tries.pop(0)
            rel = rules.relocate(ctx, lifted, f, start, joint_margin=g, clearance_margin=c)
            if rel.grip is not None:
                placed.add(f)
                moved = np.linalg.norm(rel.grip.sites[f].position - grip.sites[f].position)
                key = (_lookahead(ctx, rel.grip, ds), ctx.evaluate(rel.grip)[0].T)
                steps = max(steps, key[0])
                # a gait must take the motion farther, or move the site (a gait that only
                # raises T where the finger is would be taken again and again)
                if (key[0] > here + 1e-9 or moved >= MIN_RELOCATION) and (
                    best is None or key > best[0]
                ):
                    best = (key, f, rel)
            if not tries and later and steps < LOOKAHEAD:
                tries.append(later.pop(0))
        if best is not None and best[1] == f and best[0][0] >= LOOKAHEAD and f in blocking:
            break  # the blocking finger's own gait lets the next steps pass: taken
    # taken when it takes the motion farther than it gets without it, or when it is the
    # blocking finger's and raises T
    if best is not None and (
        best[0][0] > here + 1e-9 or (best[1] in blocking and best[0][1] > T0 + 1e-9)
    ):
        _, f, rel = best
        note = f"{why[1]}; the others hold alone"
        return _gait_events(ctx, grip, f, rel, note)
    # the blocking finger cannot be lifted: make it redundant by relocating another
    for b in blocking:
        if b in liftable:
            continue
        others = [g for g in in_contact if g != b]
        for g in liftable:
            if g == b:
                continue
            lifted = replace(grip, sites={h: sp for h, sp in grip.sites.items() if h != g})
            hold_task = replace(ctx.problem.task, robustness=0.0, min_epsilon=0.0)
            rel = rules.relocate(ctx, lifted, g, grip.sites[g].position, others, hold_task)
            if rel.grip is None:
                continue
            # relocate() checked the full task with b; b must now be liftable
            if not rules.hold(ctx, rel.grip, [h for h in in_contact if h != b]).ok:
                continue
            note = f"{why[1]}; {b} cannot be lifted: {g} moves so that it can"
            return _gait_events(ctx, grip, g, rel, note)
    return None


def _relax(ctx: rules.Context, grip: rules.Grip, trial: rules.Move, why, placed=()):
    """The requirement the task must relax, and why (one line each); ``placed``: the
    fingers of which rule 1 found a relocation that meets the task (none let the step
    pass)."""
    kind, note = why
    if kind == "manipulability":
        return "motion.min_manipulability", note
    if kind == "joint_margin":
        return "motion.min_joint_margin", note
    in_contact = [f for f in ctx.fingers if f in grip.sites]
    if kind == "hold":  # the step would lose the task's hold, and no gait restores it
        verdicts = {f: rules.hold(ctx, grip, [g for g in in_contact if g != f]) for f in in_contact}
        liftable = [f for f, h in verdicts.items() if h.ok]
        if liftable:
            return "task.hold", f"{note}; no relocation of {', '.join(liftable)} restores it"
        refused = list(verdicts.values())
        h = next((h for h in refused if h.passive is False), refused[0] if refused else None)
        return _lift_key(h), f"{note}; no finger can be lifted ({h.reason if h else 'none'})"
    blocking = _blocking(ctx, grip, trial, why)
    for b in blocking:
        h = rules.hold(ctx, grip, [g for g in in_contact if g != b])
        if not h.ok:
            return _lift_key(h), f"{note}; {b} cannot be lifted ({h.reason})"
    # liftable, but no relocation of it converged or let the step pass
    theta = grip.theta
    lo, hi = ctx.hand.lower, ctx.hand.upper
    for b in blocking:
        idx = list(ctx.hand.finger(b).joint_indices)
        gap = {ctx.hand.joint_names[i]: min(theta[i] - lo[i], hi[i] - theta[i]) for i in idx}
        near = min(gap, key=gap.get)
        if gap[near] < 1e-3 or b in placed:
            head = f"relocations of {b} meet the task but none" if b in placed else "no relocation"
            return f"joint limit {near}", (
                f"{note}; {head} lets the step pass ({near} {gap[near]:.3g} rad from its limit)"
            )
    return "task.robustness", f"{note}; no relocation of {', '.join(blocking)} meets the task"


def _lift_key(h) -> str:
    """The requirement to relax when the contacts left by a lift do not hold (``h``:
    :class:`dexqp.manipulation.rules.Hold`, not ok)."""
    if h is None or not h.closure:
        return "contact.friction"
    if h.passive is False:
        return "motion.lift_hold"
    return "motion.wrench" if h.forces is False else "motion.min_hold_epsilon"


__all__ = ["manipulate"]
