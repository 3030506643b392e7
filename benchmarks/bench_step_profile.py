"""Where one migration step's time goes, for the four-finger Utah/MIT plan.

    python benchmarks/bench_step_profile.py [--solver daqp] [--repeat 100]

Times each part of one step at the start sites of examples/tasks/utah_mit_sphere.toml
(median over repeats, ms): primitive wrenches and their derivatives, the step QP's
terms (with the hand's Jacobians, their derivatives, the manipulability residual) and
their assembly, the solve call (and, inside it, the backend's own solve), the sites' retraction, the
hand's relaxation (inverse kinematics) and the evaluation of the candidate (true
deficiencies and the manipulability residuals with their derivatives, which the next
step's QP terms reuse when the candidate is accepted: the "step QP" column is then
the assembly of the rows). The issue's budget is the step minus the backend's own
solve.
"""

from __future__ import annotations

import statistics
import time

from common import TASKS, machine, parser

from dexqp.io.taskfile import load_task
from dexqp.planning.planner import Planner
from dexqp.planning.starts import project_starts
from dexqp.planning.state import evaluate
from dexqp.planning.step import build_step, solve_step

TASK = TASKS / "utah_mit_sphere.toml"
PARTS = (
    "wrenches",
    "step QP (terms, assembly)",
    "solve call",
    "backend solve",
    "retraction",
    "relaxation (IK)",
    "evaluation",
)


def main():
    ap = parser(__doc__, repeat=100)
    ap.add_argument("--solver", default="daqp")
    args = ap.parse_args()
    p = load_task(TASK).with_solver(args.solver)
    pl = Planner(p)
    ctx = pl.context
    pts = project_starts(p)
    start = pl.start(pts)
    q = start.q
    times = {k: [] for k in PARTS}
    for _ in range(args.repeat):
        # as in the planner after an accepted step: the state's finger terms (Jacobians,
        # their derivatives, residuals) were computed when it was evaluated as a candidate
        p.hand.__dict__.pop("_terms_memo", None)
        p.hand.finger_terms(q, start.sites, ctx.mu)
        t = [time.perf_counter()]
        state = start.with_derivatives()
        t.append(time.perf_counter())
        qp = build_step(state)
        t.append(time.perf_counter())
        ds, res = solve_step(qp, p.solver)
        t.append(time.perf_counter())
        cand = ctx.move(state.sites, ds)
        t.append(time.perf_counter())
        q_new = ctx.relax(p.hand.hand.integrate(q, qp.joint_step(res.x)), cand)
        t.append(time.perf_counter())
        evaluate(ctx, cand, q_new, state.targets, state.radius, "qp")
        t.append(time.perf_counter())
        d = [b - a for a, b in zip(t, t[1:])]
        for k, v in zip(PARTS[:3], d[:3]):
            times[k].append(v)
        times["backend solve"].append(res.solve_time_s)
        for k, v in zip(PARTS[4:], d[3:]):
            times[k].append(v)
    med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
    step = sum(v for k, v in med.items() if k != "backend solve")
    print(machine())
    print(f"four-finger step, solver {args.solver}, median of {args.repeat} [ms]")
    print()
    print("| " + " | ".join(PARTS) + " | whole step | step minus backend solve |")
    print("|" + "---|" * (len(PARTS) + 2))
    print(
        "| "
        + " | ".join(f"{med[k]:.3f}" for k in PARTS)
        + f" | {step:.3f} | {step - med['backend solve']:.3f} |"
    )


if __name__ == "__main__":
    main()
