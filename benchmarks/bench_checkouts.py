"""Whole plans of every example task, timed in two or more checkouts of dexqp in one run.

    python benchmarks/bench_checkouts.py --checkout OLD --checkout NEW [--repeat N]
        [--rounds R] [--solvers clarabel,daqp]

For each checkout, a fresh interpreter started in that folder (so it imports that
checkout's dexqp: ``PYTHONPATH`` is set to it) plans every task of examples/tasks (the
checkout's own copy of each file, which keys a later version added may differ in) with
each solver: one untimed plan, then ``--repeat`` timed ones, through the public API
``dexqp.load_task(path).with_solver(name)`` and ``dexqp.plan(problem, analyse=False)``
(which every checkout since the first has). The checkouts take turns, ``--rounds`` times,
so that load on the machine falls on all of them alike. Reported per task and solver:
the median CPU time (``time.process_time``: what the process itself spent, the figure
least disturbed by other work on the machine) and the median wall time, per checkout,
and each checkout's ratio to the first. Prints markdown.
"""

from __future__ import annotations

import statistics
from pathlib import Path

from common import TASKS, machine, parser, run_in_checkout

CHILD = r"""
import json, sys, time, statistics
from dexqp import load_task, plan
out = {}
for path in sys.argv[3:]:
    for solver in sys.argv[2].split(","):
        problem = load_task(path).with_solver(solver)
        plan(problem, analyse=False)
        cpu, wall = [], []
        for _ in range(int(sys.argv[1])):
            c0, w0 = time.process_time(), time.perf_counter()
            r = plan(problem, analyse=False)
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - w0)
        out[f"{path}|{solver}"] = [cpu, wall, r.status, r.iterations]
print(json.dumps(out))
"""


def run_checkout(folder: Path, repeat: int, solvers: str, tasks: list[Path]) -> dict:
    return run_in_checkout(folder, CHILD, [str(repeat), solvers, *map(str, tasks)])


def main():
    ap = parser(__doc__, repeat=7)
    ap.add_argument("--checkout", type=Path, action="append", required=True, metavar="DIR")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--solvers", default="clarabel,daqp")
    args = ap.parse_args()
    from dexqp.documents import read_document

    # the grasp tasks: a manipulation task's [motion] is not read by older checkouts
    tasks = [
        Path("examples") / "tasks" / p.name
        for p in sorted(TASKS.glob("*.toml"))
        if "motion" not in read_document(p)
    ]
    samples: dict[tuple[int, str], list] = {}
    for _ in range(args.rounds):
        for i, folder in enumerate(args.checkout):
            for key, (cpu, wall, status, steps) in run_checkout(
                folder.resolve(), args.repeat, args.solvers, tasks
            ).items():
                entry = samples.setdefault((i, key), [[], [], status, steps])
                entry[0] += cpu
                entry[1] += wall
    print(machine())
    print(
        f"median of {args.rounds} rounds x {args.repeat} plans per checkout; checkouts: "
        + ", ".join(f"[{i}] {c}" for i, c in enumerate(args.checkout))
    )
    print()
    head = " | ".join(f"[{i}] CPU / wall [ms]" for i in range(len(args.checkout)))
    ratios = " | ".join(f"[{i}]/[0] CPU" for i in range(1, len(args.checkout)))
    print(f"| task | solver | steps | {head} | {ratios} |")
    print("|---|---|---|" + "---|" * (2 * len(args.checkout) - 1))
    keys = sorted({key for _, key in samples})
    for key in keys:
        path, solver = key.split("|")
        cells, cpus = [], []
        for i in range(len(args.checkout)):
            cpu, wall, status, steps = samples[(i, key)]
            cpus.append(statistics.median(cpu))
            cells.append(f"{1e3 * cpus[-1]:.1f} / {1e3 * statistics.median(wall):.1f}")
        steps = "/".join(str(samples[(i, key)][3]) for i in range(len(args.checkout)))
        rel = " | ".join(f"{c / cpus[0]:.3f}" for c in cpus[1:])
        print(f"| {Path(path).stem} | {solver} | {steps} | {' | '.join(cells)} | {rel} |")


if __name__ == "__main__":
    main()
