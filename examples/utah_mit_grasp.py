"""Plan a Utah/MIT hand grasp from Python and look at what the planner found.

    python examples/utah_mit_grasp.py [TASK] [--plot OUT.png]

Defaults to examples/tasks/utah_mit_sphere.toml. Prints the status, each finger's
manipulability at the start and the end, the grasp metrics and the forces that hold
the task's load, then the palm pose and joint angles (the ``hand`` block of the JSON).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dexqp import load_task, plan

HERE = Path(__file__).resolve().parent

ap = argparse.ArgumentParser()
ap.add_argument("task", nargs="?", default=str(HERE / "tasks" / "utah_mit_sphere.toml"))
ap.add_argument("--plot", metavar="OUT.png")
args = ap.parse_args()

result = plan(load_task(args.task))
print(f"{result.status}: {result.message}")
start, end = result.manipulability["start"], result.manipulability["end"]
print(f"manipulability error {start['error']:.4f} -> {end['error']:.4f}")
for finger, e in end["fingers"].items():
    s = start["fingers"][finger]
    print(
        f"  {finger:<7} error {s['error']:.4f} -> {e['error']:.4f}, "
        f"Yoshikawa {s['yoshikawa']:.2e} -> {e['yoshikawa']:.2e} m^3"
    )
m = result.metrics
print(
    f"force closure {m.force_closure}, epsilon L1 {m.epsilon_l1:.4f}, "
    f"L-inf {m.epsilon_linf if m.epsilon_linf is None else round(m.epsilon_linf, 4)}"
)
if result.forces is not None and result.forces["feasible"]:
    for c in result.forces["contacts"]:
        print(f"  {c['site']:<7} force {[round(v, 3) for v in c['force']]} N")
hand = result.to_json()["hand"]
print("palm", hand["palm"])
print("q", dict(zip(hand["joint_names"], (round(v, 3) for v in hand["q"]))))
if args.plot:
    from dexqp.io.plotting import plot_result

    plot_result(result, args.plot)
    print(f"wrote {args.plot}")
