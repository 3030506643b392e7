"""Robustness of converged grasps under each task direction set (issue 10, part 2).

    python benchmarks/bench_robust.py --objects DIR [--starts N] [--robustness 0.5,1.0]
        [--variants axes,sphere:0.5,sphere:1.0,eps:0.1] [--seed K] [--sites 4]

For every mesh in the objects folder (``--objects`` or $DEXQP_BENCH_OBJECTS), every
robustness r and every variant, ``--starts`` seeded start sets (those of
benchmarks/bench_success.py: each site ``c + a u``, u uniform on the sphere, projected),
each a separate :func:`dexqp.plan` (mu 0.5, k 4, clarabel, guidance auto). A variant is
``axes`` (the twelve thresholds r), ``sphere:F`` (``task.directions = "sphere"`` with
``direction_robustness = F r``) or ``eps:E`` (the axes and ``task.min_epsilon = E`` [N]).
Reported per variant and r over all meshes: converged / planned, the distinct converged
grasps (guidance picks the same best set from most starts), time per converged grasp
(sum of ``timing.total_s`` over all plans / converged), and the Ferrari-Canny epsilon
(L1, :func:`dexqp.grasp.metrics.epsilon_l1`) of the converged grasps: median, 10th
percentile, fraction >= 0.10 and >= 0.12. Also the smallest support over the 72 sphere
directions (the worst in-between direction) of the converged grasps, median. Prints
markdown; ``--json OUT`` appends every plan's record as it finishes (JSON lines),
``--table OUT`` prints the table of such a file (also of a partial run).
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

import numpy as np
from bench_success import MESH_SUFFIXES, start_sets
from common import machine, parser

from dexqp.geometry.mesh import MeshSurface
from dexqp.grasp.metrics import epsilon_l1
from dexqp.grasp.wrench_set import sphere_directions, support
from dexqp.planning.planner import plan
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task
from dexqp.planning.state import PlanContext


def task_for(variant: str, robustness: float) -> Task:
    """The task of a variant name (module docstring) at robustness r."""
    if variant == "axes":
        return Task(robustness)
    kind, _, value = variant.partition(":")
    if kind == "sphere" and value:
        return Task(robustness, directions="sphere", direction_robustness=float(value) * robustness)
    if kind == "eps" and value:
        return Task(robustness, min_epsilon=float(value))
    raise SystemExit(f"bench_robust: unknown variant {variant!r} (axes, sphere:F or eps:E)")


def run_case(surface, variant: str, robustness: float, starts) -> dict:
    sites = tuple(SiteSpec(f"s{i}", p) for i, p in enumerate(starts))
    problem = GraspProblem(
        surface,
        task_for(variant, robustness),
        ContactModel(0.5, 4),
        sites,
        PlannerSettings(guidance="auto"),
    )
    r = plan(problem, analyse=False)
    W, _ = PlanContext.from_problem(problem).wrenches(list(r.sites))
    eps = epsilon_l1(W)[0] if r.converged else None
    worst = float(support(W, sphere_directions()).min())
    return {
        "sites": np.round(r.positions(), 6).tolist(),
        "status": r.status,
        "total_s": r.timing.total_s,
        "epsilon_l1": eps,
        "min_sphere_support": worst,
    }


def summary(records: list[dict]) -> dict:
    conv = [r for r in records if r["status"] == "converged"]
    r0 = records[0] if records else {}
    eps = np.array([r["epsilon_l1"] for r in conv])
    total = sum(r["total_s"] for r in records)
    return {
        "distinct": len({json.dumps(r["sites"]) for r in conv}) if "sites" in r0 else None,
        "converged": len(conv),
        "planned": len(records),
        "per_grasp_s": total / len(conv) if conv else None,
        "eps_median": float(np.median(eps)) if eps.size else None,
        "eps_p10": float(np.percentile(eps, 10)) if eps.size else None,
        "eps_ge_010": float(np.mean(eps >= 0.10)) if eps.size else None,
        "eps_ge_012": float(np.mean(eps >= 0.12)) if eps.size else None,
        "min_sphere_median": (
            statistics.median(r["min_sphere_support"] for r in conv) if conv else None
        ),
    }


def table(records: list[dict], robustness, variants) -> None:
    print(
        "| variant | robustness | converged | distinct | time per converged grasp | "
        "eps_l1 median | eps_l1 p10 | eps_l1 >= 0.10 | eps_l1 >= 0.12 | "
        "worst sphere support (median) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for variant in variants:
        for rob in [*robustness, None]:
            sel = [r for r in records if r["variant"] == variant and rob in (None, r["robustness"])]
            s = summary(sel)
            pct = 100 * s["converged"] / s["planned"]
            print(
                f"| {variant} | {'all' if rob is None else f'{rob:g}'} | "
                f"{s['converged']}/{s['planned']} ({pct:.0f} %) | {fmt(s['distinct'], '{}')} | "
                f"{fmt(s['per_grasp_s'], '{:.2f} s')} | {fmt(s['eps_median'])} | "
                f"{fmt(s['eps_p10'])} | {fmt(s['eps_ge_010'], '{:.0%}')} | "
                f"{fmt(s['eps_ge_012'], '{:.0%}')} | {fmt(s['min_sphere_median'])} |"
            )


def fmt(x, spec="{:.3f}"):
    return "-" if x is None else spec.format(x)


def main():
    ap = parser(__doc__, repeat=1, objects=True)
    ap.add_argument("--starts", type=int, default=10, help="seeded start sets per case")
    ap.add_argument("--sites", type=int, default=4, help="free sites")
    ap.add_argument("--robustness", default="0.5,1.0")
    ap.add_argument("--variants", default="axes,sphere:0.5,sphere:1.0")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--json", type=Path, default=None, help="append every plan's record (JSON lines)"
    )
    ap.add_argument(
        "--table", type=Path, default=None, help="only print the table of a --json file"
    )
    args = ap.parse_args()
    robustness = [float(s) for s in args.robustness.split(",")]
    variants = args.variants.split(",")
    if args.table is not None:
        print(machine())
        print()
        lines = args.table.read_text().splitlines()
        table([json.loads(x) for x in lines if x.strip()], robustness, variants)
        return
    if args.objects is None:
        raise SystemExit("bench_robust: needs --objects DIR or $DEXQP_BENCH_OBJECTS")
    print(machine())
    print()
    files = sorted(p for p in Path(args.objects).iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    records = []
    for path in files:
        surface = MeshSurface.from_file(path)
        center = surface.default_center_of_mass()
        sets = start_sets(surface, center, args.starts, args.sites, args.seed)
        for rob in robustness:
            for variant in variants:
                for k, starts in enumerate(sets):
                    rec = run_case(surface, variant, rob, starts)
                    rec.update(mesh=path.name, robustness=rob, variant=variant, start=k)
                    records.append(rec)
                    if args.json is not None:  # one line per plan, as it finishes
                        with args.json.open("a") as out:
                            out.write(json.dumps(rec) + "\n")
                    print(
                        f"{path.name} r={rob:g} {variant} #{k}: {rec['status']} "
                        f"{rec['total_s']:.2f} s eps {rec['epsilon_l1']}",
                        file=sys.stderr,
                        flush=True,
                    )
    table(records, robustness, variants)


if __name__ == "__main__":
    main()
