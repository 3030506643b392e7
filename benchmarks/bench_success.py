"""How often one call finds a grasp, and what a converged grasp costs (issue 9's targets).

    python benchmarks/bench_success.py --objects DIR [--starts N] [--sites 4,3]
        [--robustness 0.5,1.0] [--baseline-budget S] [--seed K] [--diversity off,starts]

For every mesh in the objects folder (``--objects`` or $DEXQP_BENCH_OBJECTS: *.obj,
*.stl, *.ply), robustness and number of free sites, ``--starts`` seeded start sets (each
site: a random direction u from the centre of mass, the point ``c + a u`` with a the
bounding box's half-diagonal, projected onto the surface), every plan a separate call of
:func:`dexqp.plan` (mu 0.5, k 4, clarabel, the planner's defaults: whatever guidance the
defaults switch on is used). Reported per case: converged / planned, the statuses, the
median planning time per plan and per converged grasp (``timing.total_s``: planning only;
the object model's build is reported apart, once per mesh), and the random-sampling
baseline beside it:

    baseline: draw n points uniformly on the surface (area-weighted, located on it) and
    keep the set if it meets the same task as a converged plan: the library's own check
    (:func:`dexqp.planning.strategies.meets_task`, what the planner's closure phase and
    final check decide "converged" with): its deficiencies all <= the planner's
    tolerance, the task's epsilon (``task.min_epsilon``: signed epsilon >= min_epsilon -
    tolerance), force closure and, when the task asks one (``task.hold``, "auto" site
    only), the passive-hold margin >= 0. Time per grasp = CPU spent / grasps found,
    drawing for ``--baseline-budget`` seconds (wall) per case. Issue 9's 10x target is
    against this baseline: it finds a grasp that meets the same task, as the issue asks.

    the weaker baseline, reported beside it ("thresholds and closure only"): the same
    draws kept when the twelve deficiencies are <= tolerance and the set is in force
    closure, no epsilon, no hold (the script's baseline before), timed apart: its time
    per grasp = (CPU of the draws + of its own checks) / its grasps, the full check's
    CPU not counted in it, nor its checks' in the full one's.

The summary's ratios are each baseline's CPU per grasp over the planner's CPU per
converged grasp (every plan's CPU, the failed ones included, over the converged grasps);
">R" when the baseline found none (as if one were found at the budget's end).

CPU: ``time.process_time()`` around each ``plan()`` call (the whole call: bounds, the
object model's look-up, planning); "median CPU per converged plan" is the median over
the converged plans, "CPU per converged grasp" the case's total over its converged ones.

With ``--diversity A,B`` every start set is planned once per ``planner.diversity``
value, one after the other (so that a busy machine slows both alike), one row each.
``distinct`` counts the different converged grasps of a case: ``1 mm`` the sets of
sites rounded to 1 mm (as a set, whatever the order), ``5 mm`` the grasps none of whose
earlier ones has every site within 5 mm of its own (matched over the site orders).

Then Figure 3-1 started every 30 degrees around the cylinder: where the site ends.
Prints markdown. Times are wall clock on one core.
"""

from __future__ import annotations

import itertools
import json
import statistics
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
from common import TASKS, machine, parser

from dexqp.geometry.mesh import MeshSurface
from dexqp.grasp.contact import Contacts
from dexqp.grasp.metrics import force_closure
from dexqp.grasp.wrench_set import DIRECTIONS, support
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import plan
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task
from dexqp.planning.starts import random_starts
from dexqp.planning.state import PlanContext
from dexqp.planning.strategies import meets_task

MESH_SUFFIXES = (".obj", ".stl", ".ply")


def start_sets(surface, center, count: int, n: int, seed: int) -> list[list[tuple]]:
    """``count`` sets of n start points (:func:`dexqp.planning.starts.random_starts`:
    ``c + a u``, u uniform on the sphere, a the bounding box's largest half-extent,
    projected onto the surface), from one generator seeded with ``seed``."""
    rng = np.random.default_rng(seed)
    return [[tuple(x) for x in random_starts(surface, center, n, rng)] for _ in range(count)]


def problem_for(
    surface, robustness: float, starts, guidance: str = "auto", diversity: str | None = None
) -> GraspProblem:
    sites = tuple(SiteSpec(f"s{i}", p) for i, p in enumerate(starts))
    settings = PlannerSettings(guidance=guidance)
    if diversity is not None:
        settings = replace(settings, diversity=diversity)
    return GraspProblem(surface, Task(robustness), ContactModel(0.5, 4), sites, settings)


@dataclass
class Baseline:
    """What the random-sampling baseline found within its budget: ``found`` sets meeting
    the task (:func:`dexqp.planning.strategies.meets_task`) and ``found_weak`` meeting
    the twelve thresholds in force closure; ``draws`` sets drawn; CPU [s] of the draws
    (sampling and locating), of the full checks and of the weak checks; wall [s] spent."""

    found: int
    found_weak: int
    draws: int
    draw_s: float
    check_s: float
    weak_s: float
    wall_s: float

    @property
    def per_grasp(self) -> float | None:
        return (self.draw_s + self.check_s) / self.found if self.found else None

    @property
    def per_grasp_weak(self) -> float | None:
        return (self.draw_s + self.weak_s) / self.found_weak if self.found_weak else None


def baseline(problem: GraspProblem, n: int, budget_s: float, seed: int) -> Baseline:
    """Random area-weighted n-point sets drawn for ``budget_s`` seconds (wall), each
    checked for the task (:func:`meets_task`) and, apart, for the thresholds in force
    closure (module docstring)."""
    import trimesh

    mesh: trimesh.Trimesh = problem.surface.mesh
    ctx = PlanContext.from_problem(problem)
    rng = np.random.default_rng(seed)
    thresholds = ctx.thresholds[:12]
    tol = problem.settings.tolerance
    mu, k, c, rho = (
        problem.contact.friction,
        problem.contact.cone_edges,
        problem.center,
        problem.rho,
    )
    out = Baseline(0, 0, 0, 0.0, 0.0, 0.0, 0.0)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < budget_s:
        c0 = time.process_time()
        pts, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
        sites = [problem.surface.locate(p) for p in pts]
        c1 = time.process_time()
        out.found += meets_task(ctx, sites)
        c2 = time.process_time()
        contacts = Contacts.from_points(sites, derivatives=False)
        W = contacts.wrenches(mu, k, c, rho)
        h = support(W, DIRECTIONS)
        if np.all(thresholds - h <= tol) and force_closure(W, distance=False).force_closure:
            out.found_weak += 1
        c3 = time.process_time()
        out.draws += 1
        out.draw_s += c1 - c0
        out.check_s += c2 - c1
        out.weak_s += c3 - c2
    out.wall_s = time.perf_counter() - t0
    return out


def distinct_grasps(sites: list[np.ndarray], tol: float | None = None) -> int:
    """How many different grasps (n, 3) [m] there are: with ``tol`` None the sets of
    sites rounded to 1 mm (as sets), else greedily the grasps none of whose earlier
    distinct ones has every site within ``tol`` [m] of its own, matched over the orders."""
    if tol is None:
        return len({frozenset(map(tuple, np.round(s * 1e3).astype(int))) for s in sites})
    kept: list[np.ndarray] = []
    for s in sites:
        perms = [list(p) for p in itertools.permutations(range(len(s)))]
        near = (min(np.linalg.norm(s[p] - o, axis=1).max() for p in perms) <= tol for o in kept)
        if not any(near):
            kept.append(s)
    return len(kept)


def mesh_cases(args):
    files = sorted(p for p in Path(args.objects).iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    rows = []
    for path in files:
        t0 = time.perf_counter()
        surface = MeshSurface.from_file(path)
        if args.fingertip_radius:
            from dexqp.geometry.offset import OffsetMeshSurface

            surface = OffsetMeshSurface(surface, args.fingertip_radius)
        load_s = time.perf_counter() - t0
        center = surface.default_center_of_mass()
        for n in args.sites:
            for rob in args.robustness:
                cases = {d: ([], [], [], [], [], []) for d in args.diversity}
                cpu = {d: 0.0 for d in args.diversity}
                conv_cpu = {d: [] for d in args.diversity}
                for starts in start_sets(surface, center, args.starts, n, args.seed):
                    for d in args.diversity:
                        statuses, times, conv_times, model_s, tried, sites = cases[d]
                        problem = problem_for(surface, rob, starts, args.guidance, d)
                        c0 = time.process_time()
                        r = plan(problem, analyse=False)
                        spent_cpu = time.process_time() - c0
                        cpu[d] += spent_cpu
                        if r.converged:
                            conv_cpu[d].append(spent_cpu)
                        statuses.append(r.status)
                        times.append(r.timing.total_s)
                        model_s.append(getattr(r.timing, "model_s", 0.0) or 0.0)
                        tried.append(getattr(r, "candidates_tried", None))
                        if r.converged:
                            conv_times.append(r.timing.total_s)
                            sites.append(r.positions())
                base = baseline(
                    problem_for(surface, rob, starts), n, args.baseline_budget, args.seed
                )
                for d, (statuses, times, conv_times, model_s, tried, sites) in cases.items():
                    rows.append(
                        {
                            "mesh": path.name,
                            "sites": n,
                            "robustness": rob,
                            "diversity": d or "default",
                            "converged": sum(s == "converged" for s in statuses),
                            "planned": len(statuses),
                            "infeasible": sum(s == "infeasible" for s in statuses),
                            "statuses": {s: statuses.count(s) for s in sorted(set(statuses))},
                            "median_plan_s": statistics.median(times),
                            "median_converged_s": (
                                statistics.median(conv_times) if conv_times else None
                            ),
                            "total_s": sum(times),
                            "cpu_s": cpu[d],
                            "model_s": max(model_s),
                            "load_s": load_s,
                            "tried": [t for t in tried if t is not None],
                            "distinct_1mm": distinct_grasps(sites),
                            "distinct_5mm": distinct_grasps(sites, 0.005),
                            "baseline_found": base.found,
                            "baseline_cpu_s": base.draw_s + base.check_s,
                            "baseline_found_weak": base.found_weak,
                            "baseline_weak_cpu_s": base.draw_s + base.weak_s,
                            "baseline_draws": base.draws,
                            "baseline_wall_s": base.wall_s,
                            "conv_cpu": conv_cpu[d],
                        }
                    )
                    yield rows[-1]


def fig31_sweep(**settings):
    """(start angle, end angle, status) of Figure 3-1 from starts every 30 degrees (4 cm
    up the axis, as the example), with the task file's planner settings changed by
    ``settings``."""
    base = load_task(TASKS / "fig3_1_single_site.toml")
    base = replace(base, settings=replace(base.settings, **settings))
    r0 = base.surface.radius
    out = []
    for deg in range(0, 360, 30):
        a = np.radians(deg)
        spec = replace(base.sites[0], start=(r0 * np.cos(a), r0 * np.sin(a), 0.04))
        r = plan(replace(base, sites=(spec,)), analyse=False)
        p = r.positions()[0]
        out.append((deg, float(np.degrees(np.arctan2(p[1], p[0])) % 360), r.status))
    return out


def fmt_s(x):
    return "-" if x is None else f"{1e3 * x:.0f} ms"


def per_found(cpu_s: float, found: int) -> str:
    """CPU per grasp found, or "none in S s" (a lower bound of S s) when none was."""
    return fmt_s(cpu_s / found) if found else f"none in {cpu_s:.1f} s"


def ratio(cpu_s: float, found: int, planner_s: float | None) -> str:
    """The baseline's CPU per grasp over the planner's; ">R" (a lower bound: as if a
    grasp were found at the budget's end) when the baseline found none."""
    if not planner_s:
        return "-"
    if not found:
        return f">{cpu_s / planner_s:.1f}x" if cpu_s > 0 else "-"
    return f"{cpu_s / found / planner_s:.1f}x"


def main():
    ap = parser(__doc__, repeat=1, objects=True)
    ap.add_argument("--starts", type=int, default=20, help="seeded start sets per case")
    ap.add_argument("--sites", default="4,3", help="numbers of free sites")
    ap.add_argument("--robustness", default="0.5,1.0")
    ap.add_argument("--baseline-budget", type=float, default=5.0, help="[s] per case")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--guidance", default="auto", choices=("auto", "off"), help="planner.guidance")
    ap.add_argument(
        "--diversity",
        default="",
        help="planner.diversity values, comma-separated (default: the default)",
    )
    ap.add_argument("--no-figure", action="store_true", help="skip the Figure 3-1 sweep")
    ap.add_argument(
        "--json",
        default=None,
        help="append every case's row (with the per-plan CPU of the converged plans) to "
        "this file, one JSON object a line",
    )
    ap.add_argument(
        "--fingertip-radius",
        type=float,
        default=0.0,
        help="[m] plan the meshes' fingertip contact (object.fingertip_radius; 0: smooth)",
    )
    args = ap.parse_args()
    args.diversity = [d for d in args.diversity.split(",") if d] or [None]
    args.sites = [int(s) for s in args.sites.split(",")]
    args.robustness = [float(s) for s in args.robustness.split(",")]
    print(machine())
    print(f"planner.guidance = {args.guidance!r}")
    print()
    if args.objects is None:
        print("no --objects folder: mesh cases skipped")
    else:
        print(
            "| mesh | sites | robustness | diversity | converged | certified infeasible | "
            "statuses | median plan | "
            "median per converged | time per converged grasp | distinct (1 mm) | "
            "distinct (5 mm) | model build | "
            "CPU per converged grasp | median CPU per converged plan | "
            "baseline (same task): found in draws, CPU per grasp | "
            "baseline (thresholds and closure only): found, CPU per grasp |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        totals = {}
        for row in mesh_cases(args):
            if args.json:
                with open(args.json, "a", encoding="utf-8") as out:
                    out.write(json.dumps(row, default=float) + "\n")
            per_grasp = row["total_s"] / row["converged"] if row["converged"] else None
            print(
                f"| {row['mesh']} | {row['sites']} | {row['robustness']:g} | "
                f"{row['diversity']} | "
                f"{row['converged']}/{row['planned']} | {row['infeasible']} | {row['statuses']} | "
                f"{fmt_s(row['median_plan_s'])} | {fmt_s(row['median_converged_s'])} | "
                f"{fmt_s(per_grasp)} | {row['distinct_1mm']} | {row['distinct_5mm']} | "
                f"{fmt_s(row['model_s'])} | "
                f"{fmt_s(row['cpu_s'] / row['converged'] if row['converged'] else None)} | "
                f"{fmt_s(statistics.median(row['conv_cpu']) if row['conv_cpu'] else None)} | "
                f"{row['baseline_found']} in {row['baseline_draws']}, "
                f"{per_found(row['baseline_cpu_s'], row['baseline_found'])} | "
                f"{row['baseline_found_weak']}, "
                f"{per_found(row['baseline_weak_cpu_s'], row['baseline_found_weak'])} |",
                flush=True,
            )
            key = (row["sites"], row["robustness"], row["diversity"])
            t = totals.setdefault(key, [0, 0, 0.0, 0, 0.0, 0, 0, 0.0, [], 0, 0.0])
            t[0] += row["converged"]
            t[1] += row["planned"]
            t[2] += row["total_s"]
            t[3] += row["baseline_found"]
            t[4] += row["baseline_cpu_s"]
            t[5] += row["distinct_1mm"]
            t[6] += row["distinct_5mm"]
            t[7] += row["cpu_s"]
            t[8] += row["conv_cpu"]
            t[9] += row["baseline_found_weak"]
            t[10] += row["baseline_weak_cpu_s"]
        print()
        print(
            "| sites | robustness | diversity | converged | time per converged grasp | "
            "distinct (1 mm) | distinct (5 mm) | "
            "CPU per converged grasp | median CPU per converged plan | "
            "mean CPU per converged plan | "
            "baseline (same task): found, CPU per grasp | ratio (same task) | "
            "baseline (thresholds and closure only): found, CPU per grasp | "
            "ratio (thresholds and closure only) |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for (n, rob, d), (c, p, s, bf, bs, d1, d5, cs, cc, bw, bws) in sorted(totals.items()):
            per = s / c if c else None
            cpu = cs / c if c else None
            print(
                f"| {n} | {rob:g} | {d} | {c}/{p} ({100 * c / p:.0f} %) | {fmt_s(per)} | "
                f"{d1} | {d5} | {fmt_s(cpu)} | "
                f"{fmt_s(statistics.median(cc) if cc else None)} | "
                f"{fmt_s(statistics.mean(cc) if cc else None)} | "
                f"{bf}, {per_found(bs, bf)} | {ratio(bs, bf, cpu)} | "
                f"{bw}, {per_found(bws, bw)} | {ratio(bws, bw, cpu)} |"
            )
    if args.no_figure:
        return
    variants = {"the task file's settings": {}}
    if "guidance" in {f.name for f in fields(PlannerSettings)}:
        variants = {"guidance off": {"guidance": "off"}, "guidance auto": {"guidance": "auto"}}
        for d in args.diversity:
            if d is not None:
                variants[f"guidance auto, diversity {d}"] = {"guidance": "auto", "diversity": d}
    for label, settings in variants.items():
        print()
        print(f"Figure 3-1, one site, starts every 30 degrees, {label} (the top is 90 deg):")
        print()
        print("| start [deg] | end [deg] | status |")
        print("|---|---|---|")
        for deg, end, status in fig31_sweep(**settings):
            print(f"| {deg} | {end:.1f} | {status} |")


if __name__ == "__main__":
    main()
