"""The benchmark's site-only plans replanned in two or more checkouts: same answers? how fast?

    python benchmarks/bench_replan.py --objects DIR --checkout OLD --checkout NEW
        [--rounds 2] [--starts 10] [--sites 4] [--robustness 0.5,1.0] [--seed 0]

For each checkout, a fresh interpreter started in that folder (``PYTHONPATH`` set to it,
so that it imports that checkout's dexqp) plans the cases of
``benchmarks/bench_success.py`` (its own ``start_sets`` and ``problem_for``: every mesh
of the objects folder, ``--starts`` seeded start sets per number of free sites and
robustness, every plan a separate ``plan(problem, analyse=False)`` call), timing each
call in CPU (``time.process_time``, the whole call as bench_success times it). The
checkouts take turns mesh by mesh (one interpreter per checkout and mesh: the first plan
of a mesh loads its object model, in every checkout alike), ``--rounds`` times, so that
load on the machine falls on all of them alike.

Reported: per checkout and round, for each (sites, robustness), converged / planned, the
median CPU per converged plan and the CPU per converged grasp (all plans' CPU over the
converged ones); the median over the plans of each plan's CPU over the first checkout's
for the same plan in the same round (the pairs planned closest in time); then every
checkout's answers against the first checkout's first round,
plan by plan: the same status, and the final sites identical (every coordinate equal),
within 1 um, or different (the largest site distance). Prints markdown.
"""

from __future__ import annotations

import statistics
from pathlib import Path

import numpy as np
from common import machine, parser, run_in_checkout

MESH_SUFFIXES = (".obj", ".stl", ".ply")

CHILD = r"""
import json, sys, time
from pathlib import Path
folder, objects, starts, sites, robustness, seed, mesh = sys.argv[1:8]
sys.path.insert(0, str(Path(folder) / "benchmarks"))
from bench_success import MESH_SUFFIXES, problem_for, start_sets
from dexqp.geometry.mesh import MeshSurface
from dexqp.planning.planner import plan
out = []
files = sorted(p for p in Path(objects).iterdir() if p.suffix.lower() in MESH_SUFFIXES)
for path in (p for p in files if p.name == mesh):
    surface = MeshSurface.from_file(path)
    center = surface.default_center_of_mass()
    for n in map(int, sites.split(",")):
        for rob in map(float, robustness.split(",")):
            for i, st in enumerate(start_sets(surface, center, int(starts), n, int(seed))):
                problem = problem_for(surface, rob, st)
                c0 = time.process_time()
                r = plan(problem, analyse=False)
                cpu = time.process_time() - c0
                out.append([path.name, n, rob, i, r.status, cpu, r.positions().tolist()])
print(json.dumps(out))
"""


def run_checkout(folder: Path, args, mesh: str) -> list:
    argv = [str(folder), str(args.objects), str(args.starts), args.sites, args.robustness]
    return run_in_checkout(folder, CHILD, [*argv, str(args.seed), mesh])


def summary(plans: list) -> dict:
    """(sites, robustness) -> (converged, planned, median CPU per converged plan, CPU per
    converged grasp)."""
    out = {}
    for key in sorted({(p[1], p[2]) for p in plans}):
        case = [p for p in plans if (p[1], p[2]) == key]
        conv = [p[5] for p in case if p[4] == "converged"]
        total = sum(p[5] for p in case)
        out[key] = (
            len(conv),
            len(case),
            statistics.median(conv) if conv else None,
            total / len(conv) if conv else None,
        )
    return out


def compare(ref: list, other: list) -> tuple[int, int, int, int, float]:
    """(same status, identical sites, sites within 1 um, different, largest distance [m])
    of ``other``'s plans against ``ref``'s, matched by (mesh, sites, robustness, start)."""
    by_key = {tuple(p[:4]): p for p in ref}
    same_status = identical = close = different = 0
    worst = 0.0
    for p in other:
        q = by_key[tuple(p[:4])]
        same_status += p[4] == q[4]
        a, b = np.asarray(p[6]), np.asarray(q[6])
        if np.array_equal(a, b):
            identical += 1
            continue
        d = float(np.linalg.norm(a - b, axis=1).max())
        worst = max(worst, d)
        if d <= 1e-6:
            close += 1
        else:
            different += 1
    return same_status, identical, close, different, worst


def paired_ratio(ref: list, other: list) -> dict:
    """(sites, robustness) -> the median over the plans converged in both of ``other``'s
    CPU over ``ref``'s for the same plan (the plans matched by mesh, sites, robustness
    and start)."""
    by_key = {tuple(p[:4]): p for p in ref}
    ratios: dict[tuple, list] = {}
    for p in other:
        q = by_key[tuple(p[:4])]
        if p[4] == q[4] == "converged" and q[5] > 0:
            ratios.setdefault((p[1], p[2]), []).append(p[5] / q[5])
    return {k: statistics.median(v) for k, v in sorted(ratios.items())}


def fmt_ms(x) -> str:
    return "-" if x is None else f"{1e3 * x:.0f} ms"


def main():
    ap = parser(__doc__, repeat=1, objects=True)
    ap.add_argument("--checkout", action="append", required=True, type=Path, metavar="DIR")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--starts", type=int, default=10)
    ap.add_argument("--sites", default="4")
    ap.add_argument("--robustness", default="0.5,1.0")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.objects is None:
        ap.error("--objects DIR is required")
    folders = [c.resolve() for c in args.checkout]
    print(machine())
    print()
    meshes = sorted(p.name for p in args.objects.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    runs: dict[int, list] = {i: [] for i in range(len(folders))}
    for _ in range(args.rounds):
        for i in runs:
            runs[i].append([])
        for mesh in meshes:  # the checkouts take turns mesh by mesh
            for i, folder in enumerate(folders):
                runs[i][-1].extend(run_checkout(folder, args, mesh))
    print(
        "| checkout | round | sites | robustness | converged | median CPU per converged plan "
        "| CPU per converged grasp |"
    )
    print("|---|---|---|---|---|---|---|")
    for i, folder in enumerate(folders):
        for r, plans in enumerate(runs[i]):
            for (n, rob), (c, p, med, per) in summary(plans).items():
                print(
                    f"| {folder.name} | {r + 1} | {n} | {rob:g} | {c}/{p} | {fmt_ms(med)} | "
                    f"{fmt_ms(per)} |"
                )
    print()
    print(
        f"Per plan, CPU over {folders[0].name}'s in the same round (median over the plans "
        "converged in both):"
    )
    print()
    print("| checkout | round | sites | robustness | median CPU ratio |")
    print("|---|---|---|---|---|")
    for i, folder in enumerate(folders[1:], start=1):
        for r, plans in enumerate(runs[i]):
            for (n, rob), q in paired_ratio(runs[0][r], plans).items():
                print(f"| {folder.name} | {r + 1} | {n} | {rob:g} | {q:.2f} |")
    print()
    ref = runs[0][0]
    print(
        f"Answers against {folders[0].name}, round 1 (same status; sites identical, within "
        "1 um, different; largest site distance):"
    )
    print()
    print(
        "| checkout | round | plans | same status | identical | within 1 um | different "
        "| largest distance |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for i, folder in enumerate(folders):
        for r, plans in enumerate(runs[i]):
            if i == 0 and r == 0:
                continue
            s, same, close, diff, worst = compare(ref, plans)
            print(
                f"| {folder.name} | {r + 1} | {len(plans)} | {s} | {same} | {close} | {diff} | "
                f"{worst:.3g} m |"
            )


if __name__ == "__main__":
    main()
