"""A hand with automatic approach: converged fraction and time on a sphere and meshes.

    python benchmarks/bench_approach.py [--objects DIR] [--robustness R] [--radius M]
        [--fingertip-radius 0|pad] [--modes auto,given]

The Utah/MIT hand of examples/tasks/utah_mit_sphere.toml (its preshape, task velocities,
manipulability weight), no load, robustness ``R`` (default 0.5), planned by
:func:`dexqp.plan` on a sphere of radius ``--radius`` (default 0.04 m) and on every mesh
of the objects folder (``--objects`` or $DEXQP_BENCH_OBJECTS), twice: with
``hand.approach = "auto"`` (the palm pose searched for) and with the example's fixed
palm pose. Reported per object: status, poses planned, the search's share and the whole
plan's wall time. The meshes are planned as a task file with a hand plans them: on their
offset by the pads' radius (``--fingertip-radius pad``, the default), or as they are
(``0``). Prints markdown.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

from common import TASKS, machine, parser

from dexqp.errors import DexqpError
from dexqp.geometry.analytic import Sphere
from dexqp.geometry.mesh import MeshSurface
from dexqp.geometry.offset import OffsetMeshSurface
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import plan
from dexqp.planning.problem import Task

MESH_SUFFIXES = (".obj", ".stl", ".ply")


def objects(args, pad_radius: float):
    yield f"sphere r = {args.radius:g} m", Sphere(args.radius)
    if args.objects is not None:
        for path in sorted(Path(args.objects).iterdir()):
            if path.suffix.lower() in MESH_SUFFIXES:
                mesh = MeshSurface.from_file(path)
                if args.fingertip_radius == "pad" and pad_radius > 0:
                    mesh = OffsetMeshSurface(mesh, pad_radius)
                yield path.name, mesh


def main():
    ap = parser(__doc__, repeat=1, objects=True)
    ap.add_argument("--robustness", type=float, default=0.5)
    ap.add_argument("--radius", type=float, default=0.04)
    ap.add_argument(
        "--fingertip-radius",
        choices=("0", "pad"),
        default="pad",
        help="plan on the meshes' offset by the hand's pad radius (pad, the default, as "
        'object.fingertip_radius = "auto" does with a hand) or on the meshes themselves (0)',
    )
    ap.add_argument("--modes", default="auto,given", help="approach modes, comma-separated")
    args = ap.parse_args()
    base = load_task(TASKS / "utah_mit_sphere.toml")
    base = replace(base, task=Task(robustness=args.robustness), load=None)
    print(machine())
    print()
    print("| object | approach | status | poses planned | search [s] | plan [s] |")
    print("|---|---|---|---|---|---|")
    totals = {mode: [0, 0, 0.0] for mode in args.modes.split(",")}
    pad = float(max(base.hand.hand.pad_radii, default=0.0))
    for name, surface in objects(args, pad):
        for mode in args.modes.split(","):
            problem = replace(base, surface=surface, hand=replace(base.hand, approach=mode))
            t0 = time.perf_counter()
            try:
                r = plan(problem, analyse=False)
                status = r.status
                tried = len(r.starts) if mode == "auto" else 1
                search = r.starts[0]["approach_search"]["total_s"] if mode == "auto" else 0.0
            except DexqpError as exc:
                status, tried, search = f"{type(exc).__name__}: {exc}"[:60], 1, 0.0
            dt = time.perf_counter() - t0
            t = totals[mode]
            t[0] += status == "converged"
            t[1] += 1
            t[2] += dt
            print(f"| {name} | {mode} | {status} | {tried} | {search:.2f} | {dt:.2f} |", flush=True)
    print()
    for mode, (ok, n, s) in totals.items():
        print(f"- {mode}: {ok}/{n} converged, {s:.1f} s in all")


if __name__ == "__main__":
    main()
