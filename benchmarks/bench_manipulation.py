"""The Utah/MIT hand turns the sphere example 90 degrees about the vertical (the base
frame's z) with finger gaits: the time of the whole sequence (the initial grasp planned,
then the rules), and, with --validate, the grips just before and after every gait (and the
lifted ones) squeezed and pushed in MuJoCo.

    python benchmarks/bench_manipulation.py [--seed 3] [--validate fingertips|hand]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dexqp.io.taskfile import load_task
from dexqp.manipulation import Motion, manipulate

TASK = Path(__file__).resolve().parents[1] / "examples" / "tasks" / "utah_mit_sphere.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=3, help="planner.seed (the approach search)")
    ap.add_argument("--angle", type=float, default=90.0, help="rotation about z [deg]")
    ap.add_argument("--step", type=float, default=5.0, help="motion.step_deg")
    ap.add_argument("--min-manipulability", type=float, default=0.1)
    ap.add_argument("--min-joint-margin", type=float, default=0.02)
    ap.add_argument("--min-hold-epsilon", type=float, default=0.0)
    ap.add_argument("--validate", choices=("fingertips", "hand"), default=None)
    args = ap.parse_args()
    problem = load_task(TASK).with_settings(seed=args.seed)
    motion = Motion(
        rotation_axis=(0.0, 0.0, 1.0),
        rotation_angle_deg=args.angle,
        step_deg=args.step,
        min_manipulability=args.min_manipulability,
        min_joint_margin=args.min_joint_margin,
        min_hold_epsilon=args.min_hold_epsilon,
    )
    w0, c0 = time.perf_counter(), time.process_time()
    result = manipulate(problem, motion)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    kinds = [e.kind for e in result.events]
    print(f"status {result.status} ({result.message}); relax {result.relax}")
    print(
        f"events {len(kinds)}: moves {kinds.count('move')}, gaits {result.gaits()};"
        f" states {len(result.states)}"
    )
    t = result.timing
    print(
        f"wall {wall:.1f} s (grasp {t['grasp']:.1f} s, rules {t['rules']:.1f} s), CPU {cpu:.1f} s"
    )
    if args.validate is None:
        return
    from dexqp.manipulation.snapshot import state_result
    from dexqp.validation import validate

    rows = []
    for e in result.events:
        if e.kind == "lift":
            rows += [("before", e.state - 1), ("lifted", e.state)]
        elif e.kind == "place":
            rows.append(("after", e.state))
    held = {"before": [0, 0], "lifted": [0, 0], "after": [0, 0]}
    for what, i in rows:
        st = result.states[i]
        v = validate(state_result(problem, st, hand=args.validate == "hand"), mode=args.validate)
        held[what][0] += bool(v.held)
        held[what][1] += 1
        sites = "+".join(c.site for c in st.contacts)
        print(f"  state {i:3d} {what:6s} {sites:26s} held {v.held} {v.reason}")
    print(
        "held: " + ", ".join(f"{k} {a}/{b}" for k, (a, b) in held.items()) + f" ({args.validate})"
    )


if __name__ == "__main__":
    main()
