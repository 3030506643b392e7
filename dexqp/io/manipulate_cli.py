"""``dexqp manipulate TASK``: carry out a task file's commanded ``[motion]`` (paper
section 4, :func:`dexqp.manipulation.manipulate`) and report it.

Options: ``--json OUT`` (``dexqp.manipulation/1``), ``--plot OUT.png`` (the path through
M-space, :func:`dexqp.io.manipulation_plot.plot_m_space`), ``--animate OUT.gif`` (the
object, fingertips and links per state), ``--progress`` (one line per event as it
happens), ``--solver`` (the QP backend), ``--quiet`` (the status line only),
``--validate fingertips|hand|both`` (the states before and after each gait squeezed and
pushed in MuJoCo, with their link clearance: :mod:`dexqp.manipulation.simulation`). Every
output is checked before anything is read or planned. Exit status: 0 when the goal was
reached, 1 when not (``relax_task``, ``max_events``) or a computation failed, 2 on bad
input.
"""

from __future__ import annotations

import sys

import numpy as np

from dexqp import limits as L
from dexqp.manipulation.result import KINDS

#: the frames an --animate GIF holds at most (states are subsampled above it)
ANIMATION_FRAMES_MAX = 120


def add_parser(sub) -> None:
    """The ``manipulate`` sub-command's arguments."""
    p = sub.add_parser(
        "manipulate",
        help="carry out a task file's [motion]: rules 1 and 2, finger gaits (paper section 4)",
    )
    p.add_argument("task", help="task file (.toml or .json) with [hand] and [motion]")
    p.add_argument("--solver", help="QP backend (overrides the task file)")
    p.add_argument("--json", metavar="OUT", help="write the result (dexqp.manipulation/1) here")
    p.add_argument("--plot", metavar="OUT.png", help="draw the path through M-space")
    p.add_argument("--animate", metavar="OUT.gif", help="animate the object and the hand")
    p.add_argument("--progress", action="store_true", help="print one line per event")
    p.add_argument("--quiet", action="store_true", help="print only the status line")
    p.add_argument(
        "--validate",
        choices=("fingertips", "hand", "both"),
        help="squeeze and push the states before and after each gait in MuJoCo (dexqp validate's"
        " modes) and report their link clearance",
    )
    p.add_argument(
        "--grip",
        type=float,
        default=3.0,
        metavar="N",
        help="with --validate: the largest squeeze force [N] (3), as in dexqp validate",
    )


def rotation_about(quaternion_xyzw, axis) -> float:
    """The signed rotation [deg] of a unit quaternion about a unit axis ``a`` (its twist):
    ``2 atan2(v . a, w)`` with ``q = (v, w)``, wrapped to (-180, 180]; for a rotation about
    ``a`` itself, its angle."""
    q = np.asarray(quaternion_xyzw, dtype=float)
    angle = float(np.degrees(2.0 * np.arctan2(float(q[:3] @ np.asarray(axis)), q[3])))
    wrapped = (angle + 180.0) % 360.0 - 180.0
    return 180.0 if wrapped == -180.0 else wrapped


def reached_motion(result) -> tuple[float, float]:
    """What the final state did of the commanded motion, from its object pose: the
    rotation about the commanded axis [deg] (the twist of :func:`rotation_about`, plus
    whole turns as the states' progress says) and the centre of mass's displacement
    along the commanded translation [m] (``p + R c - c``, projected)."""
    m = result.motion
    final = result.states[-1]
    twist = rotation_about(final.object.quaternion_xyzw, m.rotation_axis)
    expected = final.progress * m.rotation_angle_deg
    turns = np.round((expected - twist) / 360.0)  # a multi-turn motion
    c = np.asarray(result.model["center_of_mass"], dtype=float)
    moved = final.object.position + final.object.matrix() @ c - c
    t = np.asarray(m.translation, dtype=float)
    norm = float(np.linalg.norm(t))
    along = float(moved @ t / norm) if norm > 0 else 0.0
    return twist + 360.0 * float(turns), along


def event_counts(result) -> dict[tuple[int, str], int]:
    """How many events of each (rule, kind), in :data:`KINDS` order."""
    counts: dict[tuple[int, str], int] = {}
    for kind in KINDS:
        for rule in (2, 1):
            n = sum(e.rule == rule and e.kind == kind for e in result.events)
            if n:
                counts[(rule, kind)] = n
    return counts


def _point(m) -> str:
    return f"xi {m.xi:.3f}, pi {m.pi:.3f}, zeta {m.zeta:.3f}, T {m.T:.3f}"


def event_line(event, state) -> str:
    """One ``--progress`` line: the event, the state it led to and why the rule fired."""
    finger = event.finger or ""
    note = f"  {L.shorten(event.note)}" if event.note else ""
    return (
        f"  event {event.index:4d}: rule {event.rule} {event.kind:<8} {finger:<8} "
        f"s {state.progress:.3f}  {_point(state.m_space)}{note}"
    )


def summary(result, name: str) -> str:
    """The terminal summary of a :class:`ManipulationResult`: the status, the events by
    rule and kind, the gaits, what was reached of the motion, the M-space end points,
    the time, and what to relax when the status is ``relax_task``."""
    m = result.motion
    rot, tr = reached_motion(result)
    total = result.timing.get("total")
    time = f" ({total:.1f} s)" if total is not None and np.isfinite(total) else ""
    lines = [f"{L.shorten(name)}: {result.status} after {len(result.events)} events{time}"]
    goal = []
    if m.rotation_angle_deg:
        axis = ", ".join(f"{v:.3g}" for v in m.rotation_axis)
        goal.append(f"rotation {rot:.2f} of {m.rotation_angle_deg:g} deg about [{axis}]")
    if any(m.translation):
        goal.append(f"translation {tr:.4g} of {float(np.linalg.norm(m.translation)):.4g} m")
    lines.append(f"  reached: {'; '.join(goal)} (progress s = {result.states[-1].progress:.3f})")
    counts = event_counts(result)
    text = ", ".join(f"rule {r} {k} {n}" for (r, k), n in counts.items()) or "none"
    lines.append(f"  events: {text}")
    fingers = sorted({e.finger for e in result.events if e.kind == "place" and e.finger})
    lines.append(
        f"  gaits: {result.gaits()}" + (f" (fingers {', '.join(fingers)})" if fingers else "")
    )
    first, last = result.states[0].m_space, result.states[-1].m_space
    lines.append(f"  M-space start: {_point(first)}")
    lines.append(f"  M-space end:   {_point(last)}")
    if result.status == "relax_task" and result.relax:
        lines.append(f"  relax: {L.shorten(result.relax, 300)}")
    if result.message:
        lines.append(f"  {L.shorten(result.message, 300)}")
    return "\n".join(lines)


def validate_modes(option) -> tuple[str, ...]:
    """The MuJoCo modes of ``--validate`` (none without it)."""
    if not option:
        return ()
    return ("fingertips", "hand") if option == "both" else (option,)


def _offset(x) -> str:
    """`` (rest offset X mm)``: the largest site's distance from its simulated contacts at
    rest (:class:`dexqp.manipulation.simulation.StateCheck`), or "" when not measured."""
    return "" if x is None else f" (rest offset {x * 1e3:.2f} mm)"


def validation_report(checks, modes, grip: float | None = None) -> str:
    """``--validate``: one line per gait state (its role, the fingers in contact, the
    smallest link clearance beyond its allowance [mm], per mode the directions held of 6,
    the verdict (held when all six held and the grip settled, docs/validation.md) and the
    largest rest offset of a site [mm]), then per mode and role how many were held; the
    reasons of the states not held."""
    from dexqp.manipulation.simulation import ROLES

    squeeze = "" if grip is None else f", squeezed with {grip:g} N"
    lines = [
        f"  gait states (link clearance >= 0: the links out of the object by their margin"
        f"{squeeze}):"
    ]
    for c in checks:
        held = ", ".join(
            f"{m} {c.directions[m]}/6 {'held' if c.held[m] else 'not held'}"
            f"{_offset(c.rest_offset.get(m))}"
            for m in modes
        )
        lines.append(
            f"    state {c.state:4d} {c.role:<6} gait {c.gait:2d} {'+'.join(c.sites):<28}"
            f" clearance {c.clearance.links * 1e3:7.2f} mm  {held}"
        )
    for c in checks:
        for m in modes:
            if not c.held[m] and c.reasons[m]:
                lines.append(f"    state {c.state} {m}: {L.shorten(c.reasons[m])}")
    for m in modes:
        counts = []
        for role in ROLES:
            sel = [c for c in checks if c.role == role]
            if sel:
                counts.append(f"{role} {sum(c.held[m] for c in sel)}/{len(sel)}")
        lines.append(f"  held ({m}): {', '.join(counts) or 'no state'}")
    return "\n".join(lines)


def check_animation_output(path, inputs) -> None:
    """``--animate OUT.gif``: a writable path (:func:`dexqp.io.output.check_output`)
    ending in ``.gif``, and matplotlib present, checked before planning."""
    from pathlib import Path

    from dexqp.errors import InputError
    from dexqp.io.output import check_output
    from dexqp.io.plotting import require_matplotlib

    check_output(path, inputs, "--animate")
    if Path(path).suffix.lower() != ".gif":
        raise InputError("--animate", "a file ending in .gif", str(path))
    require_matplotlib()


def run_cli(args, check_outputs) -> int:
    """``dexqp manipulate``: ``check_outputs(args, inputs)`` checks ``--json`` and
    ``--plot`` (:func:`dexqp.io.cli._check_outputs`); the exit status as in the module
    docstring."""
    from dexqp.io.motion_file import load_manipulation
    from dexqp.io.output import write_json_atomic
    from dexqp.planning.starts import prepare
    from dexqp.solvers import check_solver

    check_outputs(args, [args.task])
    if args.animate:
        check_animation_output(args.animate, [args.task, args.json, args.plot])
    problem, motion, weights = load_manipulation(args.task)
    if args.solver:
        problem = problem.with_solver(check_solver(args.solver))
    prepare(problem)  # backends and start points: one line naming the file, first
    modes = validate_modes(args.validate)
    grip = getattr(args, "grip", 3.0)
    if not (np.isfinite(grip) and grip > 0):
        from dexqp.errors import InputError

        raise InputError("--grip", "a finite force > 0 [N]", grip)
    if modes:
        from dexqp.validation import require_mujoco

        require_mujoco()  # an InputError naming the extra, before anything is planned
    if hasattr(args, "warning_lines"):  # the inputs are accepted: warnings print as they come
        args.warning_lines.release()

    def progress(event, state):
        print(event_line(event, state), flush=True)

    import dexqp.manipulation as manipulation  # the engine (a test may stand in for it)

    result = manipulation.manipulate(
        problem, motion, weights, progress=progress if args.progress and not args.quiet else None
    )
    if args.json:
        write_json_atomic(args.json, result.to_dict())
        args.written.append(args.json)
    if args.plot:
        from dexqp.io.manipulation_plot import plot_m_space

        plot_m_space(result, args.plot, title=L.shorten(problem.name))
        args.written.append(args.plot)
    if args.animate:
        from dexqp.io.manipulation_plot import animate_manipulation

        animate_manipulation(result, problem, args.animate, max_frames=ANIMATION_FRAMES_MAX)
        args.written.append(args.animate)
    name = problem.name
    if args.quiet:
        print(f"{L.shorten(name)}: {result.status} after {len(result.events)} events")
    else:
        print(summary(result, name))
    if modes:
        from dexqp.manipulation.simulation import check_gait_states

        checks = check_gait_states(problem, result, modes, grip=grip)
        print(validation_report(checks, modes, grip))
    sys.stdout.flush()
    return 0 if result.reached else 1
