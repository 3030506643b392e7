"""Per-backend step and plan times, the cvxpy routes, and a profile of one step (issue 4).

    python benchmarks/bench_backends.py [--repeat N] [--solvers a,b,...] [--no-profile]

Cases: fig3_1, fig3_2 and four free sites on a sphere (the cases of bench_planner.py,
without the mesh). For each case and backend (every installed qpsolvers backend, the cvxpy
Parameters routes ``cvxpy-*`` and the rebuild-every-step baselines ``cvxpy-rebuild-*``):

* step solve: median over the steps of ``repeat`` whole plans of one step QP's backend
  call (``QPResult.solve_time_s``: the wrapper and the solver; the first plan, which pays
  imports and cvxpy's compilation, is excluded when repeat >= 2);
* step build: median dexqp-side preparation of that call (``QPResult.build_time_s``);
* plan: median whole-plan wall time over ``repeat`` plans;
* steps, status, final objective.

Then the cvxpy ratios (route / direct qpsolvers call to the same solver, and rebuild /
route) and a profile of one step of the four-site case: ``wrenches_at`` (wrenches and
derivatives), ``build_step``, the solve (split into dexqp's preparation, qpsolvers'
wrapper and the backend's own time), and ``surface.move`` (retraction). Prints markdown.
"""

from __future__ import annotations

import statistics
import time

from bench_planner import cases
from common import machine, parser

from dexqp.errors import SolverFailure
from dexqp.planning.planner import Planner, plan
from dexqp.planning.starts import project_starts
from dexqp.planning.step import build_step
from dexqp.solvers import available_solvers, cvxpy_routes, recording, solve_qp


def bench_plan(problem, solver: str, repeat: int) -> dict:
    """Median step solve/build and plan times of ``repeat`` plans with ``solver``."""
    p = problem.with_solver(solver)
    totals, solves, builds, r = [], [], [], None
    for k in range(repeat):
        with recording() as log:
            t0 = time.perf_counter()
            r = plan(p, analyse=False)
            totals.append(time.perf_counter() - t0)
        if k > 0 or repeat == 1:
            ok = [e for e in log if not isinstance(e, SolverFailure)]
            solves += [e.solve_time_s for e in ok]
            builds += [e.build_time_s for e in ok]
    if repeat > 1:
        totals = totals[1:]
    med = statistics.median
    return {
        "solve": med(solves) if solves else float("nan"),
        "build": med(builds) if builds else float("nan"),
        "plan": med(totals),
        "steps": r.iterations,
        "status": r.status,
        "objective": r.objective,
    }


def profile_step(problem, solver: str, repeat: int) -> dict:
    """Median [s] of each part of one step at the start sites of ``problem``."""
    planner = Planner(problem)
    ctx = planner.context
    start = planner.start(project_starts(problem))
    parts = {k: [] for k in ("wrenches", "build_step", "prepare", "wrapper", "backend", "move")}
    for _ in range(repeat):
        t0 = time.perf_counter()
        state = start.with_derivatives()
        t1 = time.perf_counter()
        qp = build_step(state)
        t2 = time.perf_counter()
        res = solve_qp(qp.P, qp.q, qp.G, qp.h, qp.lb, qp.ub, solver)
        t3 = time.perf_counter()
        ds = qp.displacements(res.x)
        ctx.move(state.sites, ds)
        t4 = time.perf_counter()
        backend = res.backend_time_s if res.backend_time_s is not None else res.solve_time_s
        parts["wrenches"].append(t1 - t0)
        parts["build_step"].append(t2 - t1)
        parts["prepare"].append(res.build_time_s)
        parts["wrapper"].append(max(res.solve_time_s - backend, 0.0))
        parts["backend"].append(backend)
        parts["move"].append(t4 - t3)
        parts.setdefault("call", []).append(t3 - t2)
        parts.setdefault("step", []).append(t4 - t0)
    return {k: statistics.median(v) for k, v in parts.items()}


def main():
    ap = parser(__doc__, repeat=5)
    ap.add_argument("--solvers", help="comma-separated (default: all + cvxpy routes)")
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args()
    if args.solvers:
        names = args.solvers.split(",")
    else:
        names = available_solvers() + cvxpy_routes() + cvxpy_routes(rebuild=True)
    print(f"{machine()}; repeat {args.repeat}")
    the_cases = [(n, p) for n, p in cases(None) if "mesh" not in n]
    results = {}
    for case, problem in the_cases:
        print(f"\n### {case}\n")
        print(
            "| backend | step solve [ms] | step build [ms] | plan [ms] | steps | status "
            "| objective |"
        )
        print("|---|---|---|---|---|---|---|")
        for name in names:
            b = bench_plan(problem, name, args.repeat)
            results[case, name] = b
            print(
                f"| {name} | {b['solve'] * 1e3:.3f} | {b['build'] * 1e3:.3f} "
                f"| {b['plan'] * 1e3:.1f} | {b['steps']} | {b['status']} "
                f"| {b['objective']:.4g} |"
            )
    routes = [n for n in names if n.startswith("cvxpy-") and not n.startswith("cvxpy-rebuild-")]
    if routes:
        print("\n### cvxpy routes: per-step (solve + build) time ratios\n")
        print(
            "| case | solver | direct [ms] | cvxpy Parameters [ms] | rebuild [ms] "
            "| Parameters / direct | rebuild / Parameters |"
        )
        print("|---|---|---|---|---|---|---|")
        for case, _ in the_cases:
            for route in routes:
                base = route[len("cvxpy-") :]
                rb = "cvxpy-rebuild-" + base

                def step(n, case=case):
                    b = results.get((case, n))
                    return b["solve"] + b["build"] if b else float("nan")

                d, c, r = step(base), step(route), step(rb)
                print(
                    f"| {case} | {base} | {d * 1e3:.3f} | {c * 1e3:.3f} | {r * 1e3:.3f} "
                    f"| {c / d:.2f} | {r / c:.2f} |"
                )
    if not args.no_profile:
        case, problem = the_cases[-1]
        print(f"\n### profile of one step: {case} (median of {20 * args.repeat} steps, ms)\n")
        print(
            "| backend | wrenches_at | build_step | dexqp prepare | qpsolvers/cvxpy wrapper "
            "| backend solve | surface.move | whole step | step minus backend solve |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for name in names:
            if name.startswith("cvxpy-rebuild-"):
                continue
            try:
                p = profile_step(problem, name, 20 * args.repeat)
            except SolverFailure as exc:
                print(f"| {name} | failed: {exc} | | | | | | | |")
                continue
            print(
                f"| {name} | {p['wrenches'] * 1e3:.3f} | {p['build_step'] * 1e3:.3f} "
                f"| {p['prepare'] * 1e3:.3f} | {p['wrapper'] * 1e3:.3f} "
                f"| {p['backend'] * 1e3:.3f} | {p['move'] * 1e3:.3f} | {p['step'] * 1e3:.3f} "
                f"| {(p['step'] - p['backend']) * 1e3:.3f} |"
            )


if __name__ == "__main__":
    main()
