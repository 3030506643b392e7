"""A hand with automatic approach: converged fraction and time on a sphere and meshes.

    python benchmarks/bench_approach.py [--objects DIR] [--robustness R] [--radius M]
        [--fingertip-radius 0|pad] [--modes auto,given] [--workspace fallback,off,first]
        [--pincer N] [--hand DESCRIPTION.toml]

The Utah/MIT hand of examples/tasks/utah_mit_sphere.toml (its preshape, task velocities,
manipulability weight), no load, robustness ``R`` (default 0.5), planned by
:func:`dexqp.plan` on a sphere of radius ``--radius`` (default 0.04 m) and on every mesh
of the objects folder (``--objects`` or $DEXQP_BENCH_OBJECTS), twice: with
``hand.approach = "auto"`` (the palm pose searched for) and with the example's fixed
palm pose. Reported per object: status, poses planned, the search's share and the whole
plan's wall time. The meshes are planned as a task file with a hand plans them: on their
offset by the pads' radius (``--fingertip-radius pad``, the default), or as they are
(``0``). ``--workspace`` lists the seat starts of the automatic approach to compare
(``ApproachSettings.workspace``: "last", the default, "fallback", "first", "off" the
preshape only as before the workspace start); each object is planned with each in turn, so that
they alternate. Prints markdown, with the wall and CPU time of each plan.

``--hand`` replaces the Utah/MIT hand description by another of the same joint names
(the example's preshape and task velocities are kept).

``--pincer N`` plans instead the three-digit test hand of tests/test_approach.py (no
collision shapes: the clearance keeps its pads in the cone) with approach "auto" on
3 cm spheres centred at N seeded points within 2 cm of the origin, planner seed = the
case's index, once per ``--workspace`` start.
"""

from __future__ import annotations

import time
from dataclasses import replace
from functools import wraps
from pathlib import Path

from common import ROOT, TASKS, machine, parser

import dexqp.planning.approach as approach_module
from dexqp.errors import DexqpError
from dexqp.geometry.analytic import Sphere
from dexqp.geometry.mesh import MeshSurface
from dexqp.geometry.offset import OffsetMeshSurface
from dexqp.hand.setup import clear_seat_memo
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


def use_workspace(mode: str) -> None:
    """Make the automatic approach's search use ``ApproachSettings(workspace=mode)``
    (:func:`dexqp.planning.planner.approach_plan` looks the search up when it runs)."""
    search = getattr(approach_module.approach_search, "original", approach_module.approach_search)

    @wraps(search)
    def searched(problem, count=4, seed=0, settings=None):
        settings = replace(settings or approach_module.ApproachSettings(), workspace=mode)
        return search(problem, count, seed, settings)

    searched.original = search
    approach_module.approach_search = searched


def pincer_cases(count: int):
    """The pincer hand of tests/test_approach.py on ``count`` seeded 3 cm spheres:
    ``(label, problem)``."""
    import sys
    import tempfile

    import numpy as np

    sys.path.insert(0, str(ROOT / "tests"))
    import test_approach as t  # the hand the tests write themselves

    from dexqp.hand.model import load_hand
    from dexqp.hand.setup import HandSetup

    folder = Path(tempfile.mkdtemp(prefix="pincer"))
    digits = "\n".join(
        [
            t._digit("left", "0.025 0.05 0.01", "1 0 0", [0.05, 0.04], abduction=True),
            t._digit("right", "-0.025 0.05 0.01", "1 0 0", [0.05, 0.04], abduction=True),
            t._digit("thumb", "0 -0.05 0.01", "-1 0 0", [0.045, 0.035, 0.025], abduction=True),
        ]
    )
    (folder / "pincer.urdf").write_text(t.PINCER_URDF.format(digits=digits))
    (folder / "pincer.toml").write_text(t.PINCER_DESCRIPTION)
    hand = load_hand(folder / "pincer.toml")
    rng = np.random.default_rng(0)
    for k in range(count):
        centre = rng.uniform(-0.02, 0.02, size=3)
        setup = HandSetup(hand, None, preshape=t.PINCER_PRESHAPE, approach="auto")
        problem = t.hand_problem(setup, Sphere(0.03, center=tuple(centre)))
        yield f"pincer, sphere {k}", problem.with_settings(seed=k)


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
    ap.add_argument("--pincer", type=int, default=0, metavar="N", help="the test hand instead")
    ap.add_argument("--hand", type=Path, default=None, help="another Utah/MIT description")
    ap.add_argument(
        "--workspace",
        default="last",
        help="seat starts of the automatic approach to compare, comma-separated "
        "(last, fallback, first, off)",
    )
    args = ap.parse_args()
    base = load_task(TASKS / "utah_mit_sphere.toml")
    base = replace(base, task=Task(robustness=args.robustness), load=None)
    if args.hand is not None:
        from dexqp.hand.model import load_hand

        base = replace(base, hand=replace(base.hand, hand=load_hand(args.hand)))
    print(machine())
    print()
    print(
        "| object | approach | seat start | status | poses planned | workspace seats"
        " | search [s] | plan [s] | plan CPU [s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    runs = [
        (mode, ws if mode == "auto" else "-")
        for mode in args.modes.split(",")
        for ws in (args.workspace.split(",") if mode == "auto" else ["-"])
    ]
    pad = float(max(base.hand.hand.pad_radii, default=0.0))
    if args.pincer:  # the test hand has no given palm pose
        cases = pincer_cases(args.pincer)
        runs = [run for run in runs if run[0] == "auto"]
    else:
        cases = ((name, replace(base, surface=surface)) for name, surface in objects(args, pad))
    totals = {run: [0, 0, 0.0, 0.0] for run in runs}
    for name, case in cases:
        for mode, ws in runs:
            if mode == "auto":
                use_workspace(ws)
            problem = replace(case, hand=replace(case.hand, approach=mode))
            clear_seat_memo()  # no run reuses another's seats
            t0, c0 = time.perf_counter(), time.process_time()
            seats = 0
            try:
                r = plan(problem, analyse=False)
                status = r.status
                tried = len(r.starts) if mode == "auto" else 1
                search = r.starts[0]["approach_search"]["total_s"] if mode == "auto" else 0.0
                if mode == "auto":
                    seats = r.starts[0]["approach_search"]["workspace_seats"]
            except DexqpError as exc:
                status, tried, search = f"{type(exc).__name__}: {exc}"[:60], 1, 0.0
            dt, cpu = time.perf_counter() - t0, time.process_time() - c0
            t = totals[(mode, ws)]
            t[0] += status == "converged"
            t[1] += 1
            t[2] += dt
            t[3] += cpu
            print(
                f"| {name} | {mode} | {ws} | {status} | {tried} | {seats} | {search:.2f}"
                f" | {dt:.2f} | {cpu:.2f} |",
                flush=True,
            )
    print()
    for (mode, ws), (ok, n, s, c) in totals.items():
        label = mode if mode != "auto" else f"auto, seat start {ws}"
        print(f"- {label}: {ok}/{n} converged, {s:.1f} s wall, {c:.1f} s CPU in all")


if __name__ == "__main__":
    main()
