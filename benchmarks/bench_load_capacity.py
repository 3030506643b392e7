"""Why grasps slip: each result's load capacity per direction against the simulation.

    python benchmarks/bench_load_capacity.py R1.json [R2.json ...] [--grip 3] [--no-sim]

For each result JSON (``dexqp solve --json``): the internal forces at ``--grip`` newtons
(the validation's squeeze, :mod:`dexqp.grasp.internal_forces`) and, with equal contact
stiffness (the fingertips mode's stiff servos), the largest load along each of +-x,
+-y, +-z that the squeezed grasp carries with every contact sticking
(:func:`dexqp.grasp.load_share.load_capacity`), next to the protocol's disturbance
``m g`` and, unless ``--no-sim``, what ``dexqp validate`` does in fingertips mode and, for
a result with a hand, in hand mode (the directions that held). A direction whose
capacity is below m g is predicted to slip in fingertips mode. Prints markdown.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from common import machine

from dexqp.grasp.internal_forces import internal_forces
from dexqp.grasp.load_share import load_capacity
from dexqp.validation import read_result, validate
from dexqp.validation.protocol import DIRECTIONS, GRAVITY
from dexqp.validation.sim_object import sim_object


def held(path: str, mode: str, grip: float) -> str:
    v = validate(path, mode=mode, grip=grip)
    marks = "".join("H" if o.held else "x" for o in v.directions)
    settle = f", settle {v.settle_drift_m * 1e3:.2f} mm" if v.settle_drift_m is not None else ""
    return f"{v.held_count}/6 {marks}{settle}"


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+")
    ap.add_argument("--grip", type=float, default=3.0)
    ap.add_argument("--no-sim", action="store_true")
    args = ap.parse_args()
    print(f"machine: {machine()}\n")
    names = " / ".join(d for d, _ in DIRECTIONS)
    head = f"| result | m g [N] | eps_l1 | capacity {names} [N] | fingertips | hand |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for path in args.results:
        data, file = read_result(path)
        mu = float(data["model"]["friction"])
        p = np.array([s["position"] for s in data["sites"]], dtype=float)
        n = np.array([s["normal"] for s in data["sites"]], dtype=float)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        obj = sim_object(data, file)
        c = obj.center_of_mass
        n = obj.contact_normals(p, n)  # the simulated surface's, as the validation squeezes
        squeeze = internal_forces(p, n, mu, args.grip, c, "soc", 4)
        cap = load_capacity(p, n, squeeze.forces, mu, [d for _, d in DIRECTIONS], center=c)
        eps = (data.get("metrics") or {}).get("epsilon_l1")
        tips = hand = "-"
        if not args.no_sim:
            tips = held(path, "fingertips", args.grip)
            if isinstance(data.get("hand"), dict):
                hand = held(path, "hand", args.grip)
        caps = " / ".join(f"{x:.2f}" for x in cap)
        eps_s = f"{eps:.3f}" if eps is not None else "-"
        print(
            f"| {Path(path).name} | {obj.mass * GRAVITY:.2f} | {eps_s} | {caps} | {tips} | {hand} |"
        )
    print("\n(H held, x slipped, in the order " + ", ".join(d for d, _ in DIRECTIONS) + ")")


if __name__ == "__main__":
    main()
