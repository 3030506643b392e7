"""Time one migration step and whole plans.

    python benchmarks/bench_planner.py [--repeat N] [--objects DIR] [--solver NAME]

Cases: the Utah/MIT hand examples, the paper's Figures 3-1 and 3-2, four free sites
on a sphere, and four free sites on duck.obj of the benchmark objects folder
(``--objects`` or $DEXQP_BENCH_OBJECTS; skipped without it or when the file is absent).
For each case and formulation ("support", the default, and "forces") it reports the
median over N repeats of: one step at the start sites (wrenches and their derivatives,
the hand's terms, QP assembly, backend solve, retraction of the sites, the hand's
relaxation), the whole plan, the steps taken and the final status and objective.
Prints a markdown table.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np
from common import TASKS, machine, object_file, parser

from dexqp.geometry.analytic import Sphere
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import Planner, plan
from dexqp.planning.problem import ContactModel, GraspProblem, SiteSpec, Task
from dexqp.planning.starts import project_starts
from dexqp.planning.step import build_step, solve_step

#: unit directions of the four start points: azimuths 0, 60, 120, 180 deg, elevations +-30 deg
FOUR = [
    (
        np.cos(np.radians(el)) * np.cos(np.radians(az)),
        np.cos(np.radians(el)) * np.sin(np.radians(az)),
        np.sin(np.radians(el)),
    )
    for az, el in ((0, 30), (60, -30), (120, 30), (180, -30))
]


def cases(objects: Path | None):
    yield (
        "Utah/MIT hand, sphere (4 fingers)",
        load_task(TASKS / "utah_mit_sphere.toml"),
    )
    yield (
        "Utah/MIT hand, egg mesh (4 fingers)",
        load_task(TASKS / "utah_mit_mesh.toml"),
    )
    yield "fig3_1 (1 site, cylinder)", load_task(TASKS / "fig3_1_single_site.toml")
    yield "fig3_2 (2 sites, cylinder)", load_task(TASKS / "fig3_2_two_sites.toml")
    s = Sphere(0.04)
    sites = tuple(SiteSpec(f"s{i}", tuple(0.04 * np.array(p))) for i, p in enumerate(FOUR))
    yield "4 free sites, sphere", GraspProblem(s, Task(1.4), ContactModel(0.5, 4), sites)
    duck = object_file(objects, "duck.obj")
    if duck is not None:
        from dexqp.geometry.mesh import MeshSurface

        m = MeshSurface.from_file(duck)
        c = m.default_center_of_mass()
        r = 0.5 * m.length_scale
        sites = tuple(SiteSpec(f"s{i}", tuple(c + r * np.array(p))) for i, p in enumerate(FOUR))
        yield "4 free sites, duck.obj mesh", GraspProblem(m, Task(1.0), ContactModel(0.5, 4), sites)


def time_step(problem, repeat: int) -> tuple[float, float, float]:
    """Median [s] of one full step, of its backend solve, and of everything else.

    A step: wrenches and derivatives, the hand's terms (with a hand), QP assembly, the
    solve, the sites' retraction and (with a hand) the relaxation of the hand."""
    planner = Planner(problem)
    ctx = planner.context
    start = planner.start(project_starts(problem))
    full, solve = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        state = start.with_derivatives()
        qp = build_step(state)
        ds, res = solve_step(qp, problem.solver)
        moved = ctx.move(state.sites, ds)
        if problem.hand is not None:
            ctx.relax(problem.hand.hand.integrate(state.q, qp.joint_step(res.x)), moved)
        full.append(time.perf_counter() - t0)
        solve.append(res.solve_time_s)
    f, s = statistics.median(full), statistics.median(solve)
    return f, s, f - s


def main():
    ap = parser(__doc__, repeat=20, objects=True)
    ap.add_argument("--solver", default="clarabel")
    args = ap.parse_args()
    print(f"{machine()}, solver {args.solver}")
    print()
    print(
        "| case | formulation | step [ms] | of which solve [ms] | rest of step [ms] "
        "| plan [ms] | steps | status | objective |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, base in cases(args.objects):
        for form in ("support", "forces"):
            problem = base.with_settings(formulation=form).with_solver(args.solver)
            step, solve, rest = time_step(problem, args.repeat)
            runs = []
            for _ in range(max(3, args.repeat // 4)):
                t0 = time.perf_counter()
                r = plan(problem, analyse=False)
                runs.append(time.perf_counter() - t0)
            print(
                f"| {name} | {form} | {step * 1e3:.2f} | {solve * 1e3:.2f} | {rest * 1e3:.2f} "
                f"| {statistics.median(runs) * 1e3:.1f} | {r.iterations} | {r.status} "
                f"| {r.objective:.4g} |"
            )


if __name__ == "__main__":
    main()
