"""The two objectives side by side: planner.objective = "deficiency" and "paper_residual".

Cases:

* Figure 3-1 and Figure 3-2 (examples/tasks/fig3_1_single_site.toml and
  fig3_2_two_sites.toml, guidance off as in the examples), 12 starts each: the migrating
  site at 15 + 30 k degrees around the cylinder's axis (k = 0..11), at the example's
  height (4 cm and 2 cm).
* The meshes of ``--objects`` and the analytic objects of bench_hold.py, four free sites
  from seeded random starts (bench_hold.py's), robustness 0.5, the default settings
  (guidance auto, ``min_epsilon = "auto"``); every converged grasp validated in MuJoCo
  (``dexqp.validation.validate``, fingertips mode, grip 3 N, as bench_hold.py).

Printed: one JSON line per plan, then one SUMMARY line per case set and objective:
converged, median steps, CPU time, median |E(T+)|^2 + |E(T-)|^2 and Phi at the final
sites, median epsilon_l1, held 6/6.

    python benchmarks/bench_objective.py --objects DIR --seeds 3
        [--sets fig3_1,fig3_2,objects] [--objectives deficiency,paper_residual]
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
from bench_hold import objects, starts
from common import TASKS, machine, parser

from dexqp import load_task, plan
from dexqp.io.taskfile import problem_from_table

OBJECTIVES = ("deficiency", "paper_residual")


def figure_starts(task: str):
    """(label, problem) for the 12 starts of a figure's migrating site."""
    problem = load_task(TASKS / task)
    R = 0.05
    sites = list(problem.sites)
    z = sites[-1].start[2]
    for k in range(12):
        deg = 15 + 30 * k
        a = np.radians(deg)
        sites[-1] = replace(sites[-1], start=(R * np.cos(a), R * np.sin(a), z))
        yield f"{deg}deg", replace(problem, sites=tuple(sites))


def mesh_problems(folder, seeds: int):
    for name, (obj, a) in objects(folder).items():
        for s in range(seeds):
            table = {
                "name": name,
                "object": obj,
                "task": {"robustness": 0.5},
                "planner": {"metrics_linf": "never", "max_start_distance": 3.0, "seed": s},
                "sites": [{"name": f"s{i}", "start": p} for i, p in enumerate(starts(a, s))],
            }
            yield f"{name}/{s}", problem_from_table(table, ".")


def run(case_set: str, problems, validate_grasps: bool, objectives, grip: float = 3.0):
    from dexqp.validation import validate

    for objective in objectives:
        rows = []
        for label, problem in problems:
            t0 = time.process_time()
            r = plan(problem.with_settings(objective=objective))
            cpu = time.process_time() - t0
            j = r.to_json()
            row = {
                "set": case_set,
                "objective": objective,
                "case": label,
                "status": r.status,
                "steps": r.iterations,
                "cpu_s": round(cpu, 3),
                "E2": j["paper_residual"]["squared_norm"],
                "rank": j["paper_residual"]["rank"],
                "phi": float(r.objective),
                "epsilon_l1": r.metrics.epsilon_l1 if r.metrics else None,
                "sites_mm": np.round(r.positions() * 1e3).astype(int).tolist(),
            }
            if validate_grasps and r.converged:
                row["held"] = bool(validate(j, mode="fingertips", grip=grip).held)
            rows.append(row)
            print(json.dumps(row), flush=True)
        conv = [x for x in rows if x["status"] == "converged"]
        held = sum(bool(x.get("held")) for x in conv)
        eps = [x["epsilon_l1"] for x in rows if x["epsilon_l1"] is not None]
        print(
            f"SUMMARY {case_set} {objective}: converged {len(conv)}/{len(rows)}, "
            f"steps median {np.median([x['steps'] for x in rows]):.0f}, "
            f"CPU {sum(x['cpu_s'] for x in rows):.1f} s, "
            f"|E|^2 median {np.median([x['E2'] for x in rows]):.3g}, "
            f"Phi median {np.median([x['phi'] for x in rows]):.3g}, "
            f"epsilon_l1 median {np.median(eps) if eps else float('nan'):.3g}, "
            + (f"held {held}/{len(conv)}" if validate_grasps else "held n/a"),
            flush=True,
        )


def main():
    ap = parser(__doc__, 1, objects=True)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--sets", default="fig3_1,fig3_2,objects", help="case sets to run")
    ap.add_argument("--objectives", default=",".join(OBJECTIVES), help="objectives to run")
    args = ap.parse_args()
    sets, objectives = args.sets.split(","), args.objectives.split(",")
    print(f"# {machine()}")
    for name, task in (("fig3_1", "fig3_1_single_site.toml"), ("fig3_2", "fig3_2_two_sites.toml")):
        if name in sets:
            run(name, list(figure_starts(task)), False, objectives)
    if "objects" in sets:
        run("objects", list(mesh_problems(args.objects, args.seeds)), True, objectives)


if __name__ == "__main__":
    main()
