"""A manipulation example over approach seeds: per seed what was reached, why it stopped,
the time of the sequence (the initial grasp planned first, not counted), and, with
--validate, the states around every gait (the first and last when there is none) with their
link clearance, squeezed (with each --grip) and pushed in MuJoCo. With --initial motion
(the default, what manipulate() does) the initial grasp is planned for the motion
(dexqp.manipulation.initial_grasp; its CPU printed apart), with --initial plan by
plan(problem) alone.

    python benchmarks/bench_manipulation.py [--task examples/tasks/utah_mit_rotate_sphere.toml]
        [--seeds 0,1,2,3,4] [--clearance on|off|file] [--validate fingertips|hand|both]
        [--initial motion|plan] [--grasp-candidates N] [--grasp-velocities auto|motion|task]
        [--grip 3,4]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from dexqp.io.motion_file import load_manipulation
from dexqp.manipulation import manipulate
from dexqp.planning.planner import plan

TASK = Path(__file__).resolve().parents[1] / "examples" / "tasks" / "utah_mit_rotate_sphere.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default=str(TASK), help="a task file with [hand] and [motion]")
    ap.add_argument("--seeds", default=None, help="planner.seed values, e.g. 0,1,2")
    ap.add_argument(
        "--clearance",
        choices=("on", "off", "file"),
        default="file",
        help="motion.clearance (default: the file's)",
    )
    ap.add_argument("--validate", choices=("fingertips", "hand", "both"), default=None)
    ap.add_argument("--initial", choices=("plan", "motion"), default="motion")
    ap.add_argument("--grip", default="3", help="with --validate: squeeze forces [N], e.g. 3,4")
    ap.add_argument("--grasp-candidates", type=int, default=None, help="motion.grasp_candidates")
    ap.add_argument("--grasp-velocities", choices=("auto", "motion", "task"), default=None)
    args = ap.parse_args()
    problem0, motion, weights = load_manipulation(args.task)
    if args.clearance != "file":
        motion = replace(motion, clearance=args.clearance == "on")
    if args.grasp_candidates is not None:
        motion = replace(motion, grasp_candidates=args.grasp_candidates)
    if args.grasp_velocities is not None:
        motion = replace(motion, grasp_velocities=args.grasp_velocities)
    seeds = [None] if args.seeds is None else [int(s) for s in args.seeds.split(",")]
    unit = "deg" if motion.rotation_angle_deg else "mm"
    total = motion.rotation_angle_deg or float(np.linalg.norm(motion.translation)) * 1e3
    for seed in seeds:
        problem = problem0 if seed is None else problem0.with_settings(seed=seed)
        g0 = time.process_time()
        grasp = plan(problem) if args.initial == "plan" else None
        if grasp is None:  # manipulate() plans it: its CPU apart from the sequence's
            from dexqp.manipulation.initial_grasp import initial_grasp
            from dexqp.manipulation.sequence import _lookahead

            chosen = initial_grasp(problem, motion, weights, _lookahead)
            grasp = chosen.grasp
            print(f"seed {problem.settings.seed}: {chosen.note()}")
        g_cpu = time.process_time() - g0
        w0, c0 = time.perf_counter(), time.process_time()
        result = manipulate(problem, motion, weights, grasp=grasp)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        kinds = [e.kind for e in result.events]
        done = result.states[-1].progress * total if result.states else 0.0
        print(
            f"seed {problem.settings.seed}: {result.status} {done:.1f} {unit}, events {len(kinds)}"
            f" (moves {kinds.count('move')}, gaits {result.gaits()}), sequence CPU {cpu:.1f} s"
            f" wall {wall:.1f} s, initial grasp CPU {g_cpu:.1f} s; relax {result.relax}"
        )
        if args.validate is None:
            continue
        from dexqp.io.manipulate_cli import validate_modes, validation_report
        from dexqp.manipulation.simulation import check_gait_states

        modes = validate_modes(args.validate)
        for grip in (float(g) for g in args.grip.split(",")):
            checks = check_gait_states(problem, result, modes, grip=grip)
            print(validation_report(checks, modes, grip))


if __name__ == "__main__":
    main()
