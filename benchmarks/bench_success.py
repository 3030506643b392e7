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

    baseline: draw n points uniformly on the surface (area-weighted), keep the set if its
    twelve deficiencies are all <= the planner's tolerance and the set is in force closure
    (the planner's definition of "converged" without the epsilon); time per grasp found =
    time spent / grasps found, within ``--baseline-budget`` seconds per case. The sets
    found that also meet the task's epsilon (``task.min_epsilon``, the planner's full
    definition: signed epsilon >= min_epsilon - tolerance) are counted apart ("baseline
    with epsilon": the same time over those).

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
from dataclasses import fields, replace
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


def baseline(problem: GraspProblem, n: int, budget_s: float, seed: int) -> tuple[int, float, int]:
    """(grasps found, seconds spent, of them meeting the task's epsilon) by random
    area-weighted n-point sets within budget."""
    import trimesh

    from dexqp.grasp.epsilon import signed_epsilon

    mesh: trimesh.Trimesh = problem.surface.mesh
    rng = np.random.default_rng(seed)
    t_plus, t_minus = problem.task.t_plus, problem.task.t_minus
    thresholds = np.concatenate([t_plus, t_minus])
    tol = problem.settings.tolerance
    mu, k, c, rho = (
        problem.contact.friction,
        problem.contact.cone_edges,
        problem.center,
        problem.rho,
    )
    t_e = problem.task.min_epsilon or 0.0
    found, with_epsilon, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < budget_s:
        pts, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
        sites = [problem.surface.locate(p) for p in pts]
        contacts = Contacts.from_points(sites, derivatives=False)
        W = contacts.wrenches(mu, k, c, rho)
        h = support(W, DIRECTIONS)
        if np.all(thresholds - h <= tol) and force_closure(W, distance=False).force_closure:
            found += 1
            with_epsilon += t_e <= 0 or signed_epsilon(W) >= t_e - tol
    return found, time.perf_counter() - t0, with_epsilon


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
                found, spent, found_e = baseline(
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
                            "baseline_found": found,
                            "baseline_s": spent,
                            "baseline_found_epsilon": found_e,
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
            "distinct (5 mm) | baseline: found in | baseline per grasp | model build | "
            "CPU per converged grasp | median CPU per converged plan | "
            "baseline with epsilon: found, per grasp |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        totals = {}
        for row in mesh_cases(args):
            if args.json:
                with open(args.json, "a", encoding="utf-8") as out:
                    out.write(json.dumps(row, default=float) + "\n")
            per_grasp = row["total_s"] / row["converged"] if row["converged"] else None
            base = row["baseline_s"] / row["baseline_found"] if row["baseline_found"] else None
            found_e = row["baseline_found_epsilon"]
            base_e = row["baseline_s"] / found_e if found_e else None
            print(
                f"| {row['mesh']} | {row['sites']} | {row['robustness']:g} | "
                f"{row['diversity']} | "
                f"{row['converged']}/{row['planned']} | {row['infeasible']} | {row['statuses']} | "
                f"{fmt_s(row['median_plan_s'])} | {fmt_s(row['median_converged_s'])} | "
                f"{fmt_s(per_grasp)} | {row['distinct_1mm']} | {row['distinct_5mm']} | "
                f"{row['baseline_found']} in {row['baseline_s']:.1f} s | "
                f"{fmt_s(base)} | {fmt_s(row['model_s'])} | "
                f"{fmt_s(row['cpu_s'] / row['converged'] if row['converged'] else None)} | "
                f"{fmt_s(statistics.median(row['conv_cpu']) if row['conv_cpu'] else None)} | "
                f"{row['baseline_found_epsilon']}, {fmt_s(base_e)} |",
                flush=True,
            )
            key = (row["sites"], row["robustness"], row["diversity"])
            t = totals.setdefault(key, [0, 0, 0.0, 0, 0.0, 0, 0, 0.0, [], 0])
            t[0] += row["converged"]
            t[1] += row["planned"]
            t[2] += row["total_s"]
            t[3] += row["baseline_found"]
            t[4] += row["baseline_s"]
            t[5] += row["distinct_1mm"]
            t[6] += row["distinct_5mm"]
            t[7] += row["cpu_s"]
            t[8] += row["conv_cpu"]
            t[9] += row["baseline_found_epsilon"]
        print()
        print(
            "| sites | robustness | diversity | converged | time per converged grasp | "
            "distinct (1 mm) | distinct (5 mm) | baseline per grasp | ratio | "
            "CPU per converged grasp | median CPU per converged plan | "
            "mean CPU per converged plan | baseline with epsilon per grasp |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for (n, rob, d), (c, p, s, bf, bs, d1, d5, cs, cc, be) in sorted(totals.items()):
            per = s / c if c else None
            base = bs / bf if bf else None
            ratio = f"{base / per:.1f}x" if per and base else "-"
            print(
                f"| {n} | {rob:g} | {d} | {c}/{p} ({100 * c / p:.0f} %) | {fmt_s(per)} | "
                f"{d1} | {d5} | {fmt_s(base)} | {ratio} | {fmt_s(cs / c if c else None)} | "
                f"{fmt_s(statistics.median(cc) if cc else None)} | "
                f"{fmt_s(statistics.mean(cc) if cc else None)} | "
                f"{fmt_s(bs / be if be else None)} |"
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
