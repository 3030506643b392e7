"""Whole four-finger Utah/MIT plans per backend (the speed target of issue 4).

    python benchmarks/bench_hand_plans.py [--repeat 9] [--solvers daqp,quadprog,piqp,clarabel]

For each hand example and backend: one warm-up plan, then the median over repeats of
the planning time the result reports (``timing.total_s``: planning only, without the
final metrics and forces). Prints a markdown table.
"""

from __future__ import annotations

import statistics

from common import TASKS, machine, parser

from dexqp import load_task, plan
from dexqp.solvers import available_solvers


def main():
    ap = parser(__doc__, repeat=9)
    ap.add_argument("--solvers", default="daqp,quadprog,piqp,clarabel")
    args = ap.parse_args()
    solvers = [s for s in args.solvers.split(",") if s in available_solvers()]
    print(machine() + "\n")
    print("| example | " + " | ".join(solvers) + " |")
    print("|---|" + "---|" * len(solvers))
    for name in ("utah_mit_sphere", "utah_mit_mesh"):
        row = [name]
        for s in solvers:
            problem = load_task(TASKS / f"{name}.toml").with_solver(s)
            plan(problem, analyse=False)
            times = [plan(problem, analyse=False).timing.total_s for _ in range(args.repeat)]
            row.append(f"{statistics.median(times) * 1e3:.1f} ms")
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
