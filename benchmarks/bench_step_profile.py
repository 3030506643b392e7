"""Where one migration step's time goes, for the four-finger Utah/MIT plan.

    python benchmarks/bench_step_profile.py [--solver daqp] [--repeat 100]

Times each part of one step at the start sites of examples/tasks/utah_mit_sphere.toml
(median over repeats, ms): primitive wrenches and their derivatives, the hand's QP
terms (Jacobians, their derivatives, the manipulability residual), QP assembly, the
solve call (and, inside it, the backend's own solve), the sites' retraction, the
hand's relaxation (inverse kinematics) and the evaluation of the candidate (true
deficiencies and the manipulability residuals with their derivatives, which the next
step's QP terms reuse when the candidate is accepted: the "hand terms" column is then
the assembly of the rows). The issue's budget is the step minus the backend's own
solve.
"""

from __future__ import annotations

import statistics
import time

from common import TASKS, machine, parser

from dexqp.grasp.contact import wrenches_at
from dexqp.hand.setup import hand_blocks
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import Planner
from dexqp.planning.starts import project_starts
from dexqp.planning.step import build_step, solve_step

TASK = TASKS / "utah_mit_sphere.toml"
PARTS = (
    "wrenches",
    "hand terms",
    "assembly",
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
    pts = project_starts(p)
    q = pl.initial_configuration(pts)
    st = p.settings
    radius = st.trust_region * pl.rho
    times = {k: [] for k in PARTS}
    for _ in range(args.repeat):
        # as in the planner after an accepted step: the state's finger terms (Jacobians,
        # their derivatives, residuals) were computed when it was evaluated as a candidate
        p.hand.__dict__.pop("_terms_memo", None)
        p.hand.finger_terms(q, pts, pl.mu)
        t = [time.perf_counter()]
        W, dW = wrenches_at(pts, pl.mu, pl.k, pl.center, pl.rho, True, pl.gamma)
        t.append(time.perf_counter())
        blocks = hand_blocks(p.hand, q, pts, pl.free, pl.mu, pl.rho, radius)
        t.append(time.perf_counter())
        qp = build_step(
            W,
            dW,
            pl.free,
            pl.thresholds,
            pl.weights,
            pl.rho,
            radius,
            st.margin,
            st.regularization,
            st.formulation,
            hand=blocks,
            linear_weight=p.hand.task_priority,
        )
        t.append(time.perf_counter())
        ds, res = solve_step(qp, p.solver)
        t.append(time.perf_counter())
        cand = pl._moved(pts, ds)
        t.append(time.perf_counter())
        q_new = pl._relax(p.hand.hand.integrate(q, qp.joint_step(res.x)), cand)
        t.append(time.perf_counter())
        pl.deficiencies(cand)
        pl._hand_error(q_new, cand)
        t.append(time.perf_counter())
        d = [b - a for a, b in zip(t, t[1:])]
        for k, v in zip(PARTS[:4], d[:4]):
            times[k].append(v)
        times["backend solve"].append(res.solve_time_s)
        for k, v in zip(PARTS[5:], d[4:]):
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
