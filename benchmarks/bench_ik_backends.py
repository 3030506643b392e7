"""The IK backend: accuracy and time of inverse kinematics and of whole hand plans per backend.

    python benchmarks/bench_ik_backends.py [--repeat 5] [--ik clarabel,osqp,daqp]

IK alone: 20 reachable targets (the fingertips of seeded random configurations of the
Utah/MIT hand, joints 0.1 rad inside their limits), each solved from the neutral
configuration with the palm fixed at the target's palm pose; reports how many converge
(every fingertip within 1e-4 m), the largest residual and the median time of one solve.
Hand plans: each hand example (global guidance off, the task's step backend) with
``hand.ik_solver`` set to each backend; the median planning time (``timing.total_s``),
the status and steps, and the largest distance of the final sites from those planned
with the first backend of ``--ik``. Prints two markdown tables.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace

import numpy as np
from common import TASKS, machine, parser

from dexqp import load_task, plan
from dexqp.errors import DexqpError, SolverFailure
from dexqp.hand.ik import solve_ik
from dexqp.hand.model import utah_mit_hand
from dexqp.solvers import available_solvers


def ik_table(backends, count=20):
    hand = utah_mit_hand()
    rng = np.random.default_rng(0)
    cases = []
    for _ in range(count):
        q = hand.neutral()
        q[7:] = rng.uniform(hand.lower + 0.1, hand.upper - 0.1)
        cases.append((q, hand.fingertip_positions(q)))
    print("| IK backend | converged | largest residual [m] | median solve [ms] | iterations |")
    print("|---|---|---|---|---|")
    for b in backends:
        times, worst, ok, its, failed = [], 0.0, 0, [], 0
        for q, targets in cases:
            q0 = hand.neutral()
            q0[:7] = q[:7]
            t0 = time.perf_counter()
            try:
                r = solve_ik(hand, q0, targets, palm="fixed", solver=b)
            except SolverFailure:  # the gateway's answer check refused the backend's answer
                failed += 1
                continue
            times.append(time.perf_counter() - t0)
            worst = max(worst, float(r.residuals.max()))
            ok += r.converged
            its.append(r.iterations)
        if not times:
            print(f"| {b} | 0/{count} ({failed} refused by the answer check) | - | - | - |")
            continue
        print(
            f"| {b} | {ok}/{count}"
            + (f" ({failed} refused by the answer check)" if failed else "")
            + f" | {worst:.2e} | {statistics.median(times) * 1e3:.1f} | "
            f"{statistics.median(its):g} (median) |"
        )


def plan_table(backends, repeat):
    print("\n| example | IK backend | status (steps) | median plan [ms] | sites vs first [m] |")
    print("|---|---|---|---|---|")
    for name in ("utah_mit_sphere", "utah_mit_mesh"):
        problem = load_task(TASKS / f"{name}.toml")
        problem = replace(problem, settings=replace(problem.settings, guidance="off"))
        first = None
        for b in backends:
            p = replace(problem, hand=replace(problem.hand, ik_solver=b))
            try:
                r = plan(p, analyse=False)
            except DexqpError as exc:
                print(f"| {name} | {b} | failed: {str(exc)[:60]} | - | - |")
                continue
            times = [plan(p, analyse=False).timing.total_s for _ in range(repeat)]
            pos = r.positions()
            first = pos if first is None else first
            d = float(np.linalg.norm(pos - first, axis=1).max())
            print(
                f"| {name} | {b} | {r.status} ({r.iterations}) | "
                f"{statistics.median(times) * 1e3:.0f} | {d:.2e} |"
            )


def main():
    ap = parser(__doc__, repeat=5)
    ap.add_argument("--ik", default="clarabel,osqp,daqp")
    args = ap.parse_args()
    backends = [s for s in args.ik.split(",") if s in available_solvers()]
    print(machine() + "\n")
    ik_table(backends)
    plan_table(backends, args.repeat)


if __name__ == "__main__":
    main()
