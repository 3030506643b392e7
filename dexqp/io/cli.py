"""Command line: ``dexqp solve``, ``check``, ``solvers``, ``compare``, ``metrics``, ``validate``,
``batch``, ``cache``, ``manipulate``.

The CLI only parses and prints; everything it does is callable from Python.
Exit status (docs/definitions.md): 0 success (solve: converged); 1 ran but did not
converge (the message names the deficient DOF), or the task is "infeasible" (a threshold
above its bound); manipulate: 0 the goal reached, 1 not (:mod:`dexqp.io.manipulate_cli`);
2 bad input (one line naming
the file and key, no traceback); 130 interrupted (Ctrl-C). ``dexqp batch``'s statuses:
:mod:`dexqp.io.batch_cli`.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np

from dexqp import limits as L
from dexqp.errors import DexqpError, InputError
from dexqp.io.output import check_output, write_json_atomic

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
#: characters of an argparse error line shown (it may quote a very long argument)
ARGUMENT_SHOWN_MAX = 300


class _Parser(argparse.ArgumentParser):
    """argparse that exits with status 2 and one line on bad arguments."""

    def error(self, message):  # noqa: D401
        """One line, whatever the arguments hold (newlines, a 50 MB argument)."""
        one_line = " ".join(str(message).split())
        self.exit(EXIT_BAD_INPUT, f"dexqp: error: {L.shorten(one_line, ARGUMENT_SHOWN_MAX)}\n")


def _parser() -> argparse.ArgumentParser:
    from dexqp.version import __version__

    p = _Parser(
        prog="dexqp", description="Grasp synthesis by migrating interaction sites (sequential QPs)."
    )
    p.add_argument("--version", action="version", version=f"dexqp {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser("solve", help="plan a task file")
    s.add_argument("task", help="task file (.toml or .json)")
    s.add_argument("--solver", help="QP backend (overrides the task file)")
    s.add_argument("--json", metavar="OUT", help="write the result (dexqp.result/1) here")
    s.add_argument("--plot", metavar="OUT.png", help="draw the sites' paths and the objective")
    s.add_argument(
        "--multistart",
        type=int,
        metavar="N",
        help="extra start points (overrides planner.multistart)",
    )
    s.add_argument("--quiet", action="store_true", help="print only the status line")
    c = sub.add_parser("check", help="validate a task file and summarise it without solving")
    c.add_argument("task")
    sub.add_parser("solvers", help="list the installed QP backends")
    m = sub.add_parser("compare", help="plan a task with every backend and compare the answers")
    m.add_argument("task", help="task file (.toml or .json)")
    m.add_argument("--solvers", metavar="A,B,...", help="backends to compare (default: all)")
    m.add_argument("--repeat", type=int, default=3, metavar="N", help="plans per backend")
    m.add_argument("--json", metavar="OUT", help="write the comparison (dexqp.compare/1) here")
    m.add_argument("--plot", metavar="OUT.png", help="draw the time per step per backend")
    g = sub.add_parser(
        "metrics", help="grasp metrics of a result's final sites or a task's start sites"
    )
    g.add_argument("source", help="a result JSON (dexqp solve --json) or a task file")
    g.add_argument("--json", metavar="OUT", help="write the metrics block here")
    b = sub.add_parser(
        "batch", help="plan many grasps of many objects into a store (docs/batch.md)"
    )
    b.add_argument("spec", help="batch spec (.toml or .json): a [batch] table and task sections")
    b.add_argument(
        "--workers", type=int, metavar="N", help="local worker processes (default: all CPUs)"
    )
    b.add_argument("--ray", metavar="ADDRESS", help="run on a Ray cluster ('local' starts one)")
    b.add_argument("--store", metavar="PATH", help="the SQLite store (default: SPEC.sqlite)")
    b.add_argument("--export", metavar="OUT.jsonl", help="write the stored grasps, one JSON a line")
    b.add_argument(
        "--report", action="store_true", help="print the summary of the store (plans nothing)"
    )
    b.add_argument("--json", action="store_true", help="with --report: print it as JSON")
    k = sub.add_parser("cache", help="the model cache: its folder and size, or empty it")
    k.add_argument("action", choices=("info", "clear"), help="info: folder, entries, size")
    v = sub.add_parser("validate", help="squeeze and push results' grasps in MuJoCo: do they hold?")
    v.add_argument("results", nargs="+", metavar="RESULT", help="result JSONs or folders of them")
    v.add_argument("--mode", choices=("hand", "fingertips"), help="default: hand if planned")
    v.add_argument(
        "--grip", type=float, default=3.0, metavar="N", help="largest squeeze force [N] (3)"
    )
    v.add_argument(
        "--squeeze",
        choices=("loads", "reserve"),
        default="loads",
        help="the internal forces: the squeeze that carries the six pushes as sticking "
        "springs (loads, default) or the one of largest smallest friction reserve",
    )
    v.add_argument("--json", metavar="OUT", help="write dexqp.validation/1 (or _batch/1) here")
    v.add_argument("--plot", metavar="OUT.png", help="draw the object's trajectory (one result)")
    from dexqp.io.manipulate_cli import add_parser as add_manipulate

    add_manipulate(sub)
    return p


def _fmt(x: float) -> str:
    return f"{x:10.4g}"


def summary(result) -> str:
    """The terminal summary of a :class:`dexqp.planning.result.PlanResult`."""
    from dexqp.grasp.wrench_set import DOF_NAMES

    p = result.problem
    lines = [
        f"{L.shorten(p.name)}: {result.status} after {result.iterations} steps "
        f"({result.timing.total_s * 1e3:.1f} ms, solver {p.solver}); "
        f"objective {result.objective:.6g}"
    ]
    lines.append("  DOF      t+        delta+       t-        delta-")
    for j, name in enumerate(DOF_NAMES):
        lines.append(
            f"  {name:<4}{_fmt(p.task.t_plus[j])}{_fmt(result.deficiency_plus[j])}"
            f"{_fmt(p.task.t_minus[j])}{_fmt(result.deficiency_minus[j])}"
        )
    worst = result.worst_direction()
    if worst is not None:
        lines.append(
            f"  {result.direction_deficiency.size} further directions ({p.task.directions}): "
            f"worst {worst['name']}, t {worst['threshold']:.4g}, delta {worst['deficiency']:.4g}"
        )
    eps = result.epsilon_json()
    if eps is not None:
        verdict = "met" if eps["deficiency"] <= p.settings.tolerance else "short"
        lines.append(
            f"  epsilon L1 target {eps['target']:.4g} (task.min_epsilon): e = "
            f"{eps['value']:.4g}, {verdict}"
        )
    hold = result.hold_json()
    if hold is not None:
        margin = "none (no squeeze)" if hold["margin"] is None else f"{hold['margin']:.4g} N per N"
        lines.append(
            f"  passive hold {hold['load']:.4g} N per N (task.hold): margin {margin}, "
            f"{'met' if hold['met'] else 'short'}"
        )
    if p.contact.center_of_mass is None and getattr(p.surface, "kind", "") == "mesh":
        lines.append("  centre of mass: computed from the closed mesh (uniform density)")
    lines.append("  sites:")
    for spec, s in zip(p.sites, result.sites):
        pos = ", ".join(f"{v:+.5f}" for v in s.position)
        nrm = ", ".join(f"{v:+.3f}" for v in s.normal)
        tag = " (fixed)" if spec.fixed else ""
        lines.append(f"    {spec.name:<12} p = [{pos}] m   n = [{nrm}]{tag}")
    if result.manipulability is not None:
        start, end = result.manipulability["start"], result.manipulability["end"]
        lines.append(
            f"  manipulability error |r|^2: start {start['error']:.4g}, end "
            f"{end['error']:.4g} (weight {p.hand.manipulability_weight:g})"
        )
        lines.append("    finger        yoshikawa start/end [m^3]   error start/end   sufficient")
        for f, e in end["fingers"].items():
            s0 = start["fingers"][f]
            lines.append(
                f"    {f:<12}{s0['yoshikawa']:11.3e} {e['yoshikawa']:10.3e}   "
                f"{s0['error']:8.4f} {e['error']:8.4f}   {e['sufficient']}"
            )
    if result.metrics is not None:
        m = result.metrics
        linf = "not computed" if m.epsilon_linf is None else f"{m.epsilon_linf:.4g}"
        lines.append(
            f"  grasp: force closure {'yes' if m.force_closure else 'no'} "
            f"(rank {m.rank}), epsilon L1 {m.epsilon_l1:.4g}, L-inf {linf}, "
            f"isotropy {m.isotropy:.3g}"
        )
    if result.forces is not None:
        f = result.forces
        if f["feasible"]:
            text = (
                f"  load {np.linalg.norm(f['external_wrench'][:3]):.4g} N: forces in the "
                f"{f['cone']} cone, largest normal force {f['max_normal_force']:.4g} N"
            )
            if "torques_within_limits" in f:
                text += (
                    f"; joint torques {'within' if f['torques_within_limits'] else 'OVER'}"
                    f" the efforts (largest ratio {f['max_torque_ratio']:.3g})"
                )
        elif f["status"] == "failed":
            text = f"  load: the force optimisation failed ({f['message']})"
        else:
            text = f"  load: the sites cannot hold it ({f['status']}; certificate in the JSON)"
        lines.append(text)
    lines.append(f"  {result.message}")
    return "\n".join(lines)


def check_summary(problem) -> str:
    """What ``dexqp check`` prints for a valid task file: it runs the checks planning
    starts with (:func:`dexqp.planning.starts.prepare`: backends, start points)."""
    from dexqp.planning.starts import prepare

    pts = prepare(problem)
    lines = [
        f"{L.shorten(problem.source or problem.name)}: valid",
        f"  object: {problem.surface.describe()}",
        f"  friction {problem.contact.friction:g}, {problem.contact.cone_edges} cone edges, "
        f"torque scale {problem.rho:.6g} m, centre of mass "
        f"{[round(float(v), 6) for v in problem.center]}"
        + (" (given)" if problem.contact.center_of_mass is not None else " (computed)"),
        f"  task t+ = {problem.task.t_plus.tolist()}",
        f"  task t- = {problem.task.t_minus.tolist()}",
        f"  solver {problem.solver}, formulation {problem.settings.formulation}, "
        f"max {problem.settings.max_iterations} iterations",
    ]
    if problem.hand is not None:
        h = problem.hand
        if h.approach == "auto":
            palm = f"palm pose by automatic approach ({h.approach_candidates} poses at most)"
        else:
            palm = f"palm at {[round(float(v), 4) for v in h.palm_position]} m"
        lines.append(
            f"  hand {h.hand.name}: fingers {list(h.fingers)}, {palm}, "
            f"{h.hand.m} joints, manipulability weight {h.manipulability_weight:g}, "
            f"palm {h.palm}"
        )
    if problem.load is not None:
        lines.append(
            f"  load: {problem.load.mass:g} kg along {list(problem.load.gravity_direction)}"
            f", {problem.load.cone} cone"
        )
    closure = "required" if problem.settings.require_force_closure else "not required"
    lines.append(
        f"  force closure {closure}, torsional friction {problem.contact.torsional_friction:g} m"
    )
    if not pts and problem.sites:
        lines.append(f"  sites {[s.name for s in problem.sites]}: placed by the approach search")
    for spec, sp in zip(problem.sites, pts):
        d = float(((sp.position - spec.start) ** 2).sum() ** 0.5)
        lines.append(
            f"  site {spec.name}: start projected {d:.3g} m onto the surface"
            f"{' (fixed)' if spec.fixed else ''}"
        )
    lines += bounds_lines(problem, pts)
    return "\n".join(lines)


def bounds_lines(problem, pts) -> list[str]:
    """The task's bounds beside its thresholds (:mod:`dexqp.planning.bounds`)."""
    from dexqp.grasp.wrench_set import DOF_NAMES
    from dexqp.planning.bounds import task_bounds

    b = task_bounds(problem, pts or None)
    lines = [
        f"  bounds with {b.contacts} contacts ({b.single.method}, {b.single.cells} cells, "
        f"{b.time_s * 1e3:.0f} ms):",
        "  DOF      t+     bound+        t-     bound-",
    ]
    for j, name in enumerate(DOF_NAMES):
        lines.append(
            f"  {name:<4}{_fmt(b.thresholds[j])}{_fmt(b.upper[j])}"
            f"{_fmt(b.thresholds[6 + j])}{_fmt(b.upper[6 + j])}"
        )
    if b.upper.size > 12:
        margin = b.upper[12:] - b.thresholds[12:]
        j = 12 + int(np.argmin(margin))
        lines.append(
            f"  {b.upper.size - 12} further directions: tightest {b.names[j]}, "
            f"t {b.thresholds[j]:.4g}, bound {b.upper[j]:.4g}"
        )
    lines.append(f"  {b.message()}" if b.infeasible else "  every threshold is within its bound")
    return lines


def _solve(args) -> int:
    from dexqp.io.motion_file import task_and_motion
    from dexqp.planning.planner import plan
    from dexqp.planning.starts import prepare
    from dexqp.solvers import check_solver

    _check_outputs(args, [args.task])
    problem, motion, _ = task_and_motion(args.task)  # a [motion] is checked, then left
    if args.solver:
        problem = problem.with_solver(check_solver(args.solver))
    if args.multistart is not None:
        L.MULTISTART.check("--multistart", args.multistart)
        problem = problem.with_settings(multistart=args.multistart)
    prepare(problem)  # backends and start points: one line naming the file, before planning
    args.warning_lines.release()  # the inputs are accepted: their warnings, then the plan's
    result = plan(problem)
    if args.json:
        write_json_atomic(args.json, result.to_json())
        args.written.append(args.json)
    if args.plot:
        from dexqp.io.plotting import plot_result

        plot_result(result, args.plot)
        args.written.append(args.plot)
    name = L.shorten(problem.name)
    print(summary(result) if not args.quiet else f"{name}: {result.message}")
    if motion is not None and not args.quiet:
        print(MOTION_NOTE)
    return EXIT_OK if result.converged else EXIT_NOT_CONVERGED


#: what solve and check say of a task file's [motion] (checked, not carried out)
MOTION_NOTE = "  [motion] is carried out by `dexqp manipulate`; this command plans the grasp only"


def _check(args) -> int:
    """``dexqp check``: the summary, and the commanded motion when the file has one."""
    from dexqp.io.motion_file import describe_motion, task_and_motion

    problem, motion, weights = task_and_motion(args.task)
    args.warning_lines.release()
    text = check_summary(problem)
    if motion is not None:
        text += f"\n  motion: {describe_motion(motion, weights)}\n{MOTION_NOTE}"
    print(text)
    return EXIT_OK


def _check_outputs(args, inputs) -> None:
    """``--json OUT`` and ``--plot OUT`` checked before anything is read or planned
    (:func:`dexqp.io.output.check_output`): neither may replace an input or the other."""
    json_out, plot_out = getattr(args, "json", None), getattr(args, "plot", None)
    if json_out:
        check_output(json_out, inputs)
    if plot_out:
        from dexqp.io.plotting import check_plot_output

        check_plot_output(plot_out, [*inputs, json_out])


def metrics_summary(m, what: str) -> str:
    """What ``dexqp metrics`` prints for a :class:`dexqp.grasp.metrics.GraspMetrics`."""
    linf = "not computed" if m.epsilon_linf is None else f"{m.epsilon_linf:.6g}"
    lines = [
        f"grasp metrics of the {what} ({'soft' if m.gamma else 'hard'} contacts):",
        f"  force closure       {'yes' if m.force_closure else 'no'} (rank {m.rank}, "
        f"LP margin {m.closure_margin:.4g}, distance {m.closure_distance:.4g})",
        f"  epsilon L1          {m.epsilon_l1:.6g}",
        f"  epsilon L-inf       {linf}",
        f"  hull volume (L1)    {m.volume:.6g}",
        f"  min singular value  {m.min_singular_value:.6g}",
        f"  isotropy            {m.isotropy:.6g}",
    ]
    if m.deficiency_positive is not None:
        worst = max(max(m.deficiency_positive), max(m.deficiency_negative))
        lines.append(f"  task coverage       largest deficiency {worst:.4g}")
    return "\n".join(lines)


def _metrics(args) -> int:
    from dexqp.io.result_files import metrics_of_file

    _check_outputs(args, [args.source])
    m, what, notes = metrics_of_file(args.source)
    for note in notes:  # every time (warnings.warn would show a repeated one once)
        print(f"dexqp: warning: {note}", file=sys.stderr)
    if args.json:
        block = m.to_json()
        if notes:
            block["warnings"] = list(notes)
        write_json_atomic(args.json, block)
        args.written.append(args.json)
    print(metrics_summary(m, what))
    return EXIT_OK


def _cache(args) -> int:
    """``dexqp cache info`` (folder, entries, total size) and ``dexqp cache clear``."""
    from dexqp.cache import cache_directory, cache_info, clear_cache

    if args.action == "clear":
        print(f"removed {clear_cache()} entries from {cache_directory()}")
    else:
        print("\n".join(cache_info().lines()))
    return EXIT_OK


class WarningLines:
    """The ``dexqp: warning: ...`` lines of one command, held back until its inputs are
    accepted (:meth:`release`), so that bad input gives exactly one line, the error: a
    warning about a file that then fails its checks (a mesh that is not watertight, and
    no centre of mass given) is the error's own story. After :meth:`release` warnings
    print as they come. A computation that fails before (exit 1) carries the held
    warnings on its one line."""

    def __init__(self):
        self.held: list[str] = []
        self.live = False

    def show(self, message, category, filename, lineno, file=None, line=None):
        text = str(message)
        if self.live:
            print(f"dexqp: warning: {text}", file=sys.stderr)
        else:
            self.held.append(text)

    def release(self) -> None:
        """Print the held warnings; from now on warnings print at once."""
        for text in self.held:
            print(f"dexqp: warning: {text}", file=sys.stderr)
        self.held, self.live = [], True

    def suffix(self) -> str:
        """The held warnings as the end of a failure's line (`` (warning: ...)``)."""
        return "".join(f" (warning: {t})" for t in self.held)


def _not_written(args) -> str:
    """What a failed command adds to its error line when it wrote none of its outputs
    (an existing OUT is left as it was)."""
    outputs = ("json", "plot", "animate")
    asked = [o for o in (getattr(args, k, None) for k in outputs) if o]
    if not asked or args.written:
        return ""
    return " (no file was written)"


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    args.written = []
    args.warning_lines = lines = WarningLines()
    try:
        with warnings.catch_warnings():
            warnings.showwarning = lines.show
            status = _command(args)
            lines.release()  # a command that does not release them early: at its end
            return status
    except InputError as exc:  # bad input: one line, the held warnings dropped
        print(f"dexqp: error: {exc}{_not_written(args)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except DexqpError as exc:
        print(f"dexqp: {exc}{_not_written(args)}{lines.suffix()}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    except KeyboardInterrupt:  # outside a batch's own handling: no traceback
        print("dexqp: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into a closed reader (e.g. head)
        sys.stderr.close()
        return EXIT_OK


def _command(args) -> int:
    """Run the parsed command; its exit status."""
    if args.command == "solve":
        return _solve(args)
    if args.command == "check":
        return _check(args)
    if args.command == "solvers":
        from dexqp.solvers import format_solvers

        print(format_solvers())
        return EXIT_OK
    if args.command == "compare":
        from dexqp.io.compare import run_cli

        return run_cli(args)
    if args.command == "metrics":
        return _metrics(args)
    if args.command == "batch":
        from dexqp.io.batch_cli import run_cli as batch_cli

        return batch_cli(args)
    if args.command == "cache":
        return _cache(args)
    if args.command == "validate":
        from dexqp.io.validate import run_cli as validate_cli

        return validate_cli(args, _check_outputs)
    if args.command == "manipulate":
        from dexqp.io.manipulate_cli import run_cli as manipulate_cli

        return manipulate_cli(args, _check_outputs)
    return EXIT_BAD_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
