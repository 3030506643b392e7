"""Which robustness criterion makes converged grasps hold? Plan, then validate in MuJoCo.

For every object (the meshes of ``--objects`` and three analytic objects: an ellipsoid
of semi-axes 4, 3, 2.5 cm, a capped cylinder of radius 2.5 cm and height 8 cm, a sphere
of radius 3 cm) and every seed s, four free sites start at the closest surface points of
``a u_i`` (u_i ~ N(0, I) normalised, numpy's default_rng(s); a = half the mesh's largest
extent, 4 cm for the ellipsoid and the cylinder, 3 cm for the sphere), mu 0.5, k 4, with
``planner.seed = s``; the task is ``[task] robustness = R`` plus the variant's keys.
Every converged grasp is validated in fingertips mode (``dexqp.validation.validate``,
at each ``--grip`` [N] (default 3), the object 0.15 kg, ``--squeeze`` loads by
default). Printed: one JSON line per plan and a summary line per variant (converged,
held 6/6 at each grip, distinct grasps, plan time, validation CPU time).

    python benchmarks/bench_hold.py --objects DIR --seeds 3 \\
        --variant 'axes:{"min_epsilon": 0}' --variant 'auto:{}' \\
        --variant 'sphere:{"directions": "sphere", "min_epsilon": 0}'
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from common import machine, parser

from dexqp import plan
from dexqp.io.taskfile import problem_from_table

ANALYTIC = {
    "ellipsoid": ({"type": "ellipsoid", "radii": [0.04, 0.03, 0.025]}, 0.04),
    "cylinder": ({"type": "cylinder", "radius": 0.025, "height": 0.08}, 0.04),
    "sphere": ({"type": "sphere", "radius": 0.03}, 0.03),
}


def objects(folder: Path | None, fingertip_radius: float | None = None, only=None) -> dict:
    """{name: (object table, start radius a [m])}: the folder's meshes (with
    ``fingertip_radius`` when given), then ANALYTIC; only the names in ``only`` if given."""
    import trimesh

    found = {}
    for f in sorted(Path(folder).glob("*.obj")) if folder else []:
        extent = trimesh.load(f, force="mesh").extents.max()
        table = {"type": "mesh", "file": str(f)}
        if fingertip_radius is not None:
            table["fingertip_radius"] = fingertip_radius
        found[f.stem] = (table, 0.5 * float(extent))
    found.update(ANALYTIC)
    return {k: v for k, v in found.items() if not only or k in only}


def starts(a: float, seed: int, n: int = 4) -> list[list[float]]:
    u = np.random.default_rng(seed).normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return (a * u).tolist()


def run_variant(
    label, task_keys, cases, seeds, robustness, grips, collision="auto", squeeze="loads"
):
    from dexqp.validation import validate

    rows = []
    for name, (obj, a) in cases.items():
        for s in range(seeds):
            table = {
                "name": name,
                "object": obj,
                "task": {"robustness": robustness, **task_keys},
                "planner": {"metrics_linf": "never", "max_start_distance": 3.0, "seed": s},
                "sites": [{"name": f"s{i}", "start": p} for i, p in enumerate(starts(a, s))],
            }
            t0 = time.perf_counter()
            r = plan(problem_from_table(table, "."))
            row = {
                "variant": label,
                "object": name,
                "seed": s,
                "status": r.status,
                "epsilon_l1": r.metrics.epsilon_l1 if r.metrics else None,
                "plan_s": time.perf_counter() - t0,
                "sites_mm": sorted(np.round(r.positions() * 1e3).astype(int).tolist()),
            }
            if r.converged:
                row["hold_margin"] = (r.hold_json() or {}).get("margin")
                for g in grips:
                    t1 = time.process_time()
                    v = validate(
                        r.to_json(), mode="fingertips", grip=g, collision=collision, squeeze=squeeze
                    )
                    tag = "" if g == grips[0] else f"@{g:g}"
                    row[f"held{tag}"] = v.held
                    row[f"directions{tag}"] = "".join("H."[not d.held] for d in v.directions)
                    row[f"reason{tag}"] = v.reason
                    row[f"validate_cpu_s{tag}"] = time.process_time() - t1
                    row[f"penetration_mm{tag}"] = 1e3 * v.penetration_m
            rows.append(row)
            print(json.dumps(row), flush=True)
    conv = [x for x in rows if x["status"] == "converged"]
    distinct = {(x["object"], str(x["sites_mm"])) for x in conv}
    times = [x["plan_s"] for x in rows]
    held = []
    for g in grips:
        tag = "" if g == grips[0] else f"@{g:g}"
        count = sum(1 for x in conv if x[f"held{tag}"])
        held.append(f"{count}/{len(conv)} at {g:g} N")
    vcpu = [x["validate_cpu_s"] for x in conv]
    depth = [x[f"penetration_mm{'' if g == grips[0] else f'@{g:g}'}"] for x in conv for g in grips]
    print(
        f"SUMMARY {label} (robustness {robustness}, squeeze {squeeze}): converged "
        f"{len(conv)}/{len(rows)}, held 6/6 {', '.join(held)}, distinct converged "
        f"{len(distinct)}; plan time median {np.median(times):.2f} s, total "
        f"{np.sum(times):.1f} s; validation CPU per grasp median "
        f"{np.median(vcpu) if vcpu else float('nan'):.2f} s; penetration at rest max "
        f"{max(depth) if depth else float('nan'):.2f} mm",
        flush=True,
    )


def main():
    ap = parser(__doc__, 1, objects=True)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--robustness", type=float, default=0.5)
    ap.add_argument(
        "--grip",
        default="3",
        help="grip forces [N] to validate every converged grasp at, comma-separated (3)",
    )
    ap.add_argument("--squeeze", default="loads", choices=("loads", "reserve"))
    ap.add_argument(
        "--variant",
        action="append",
        metavar="LABEL:JSON",
        help="a label and the [task] keys it adds, e.g. 'eps:{\"min_epsilon\": 0.1}'",
    )
    ap.add_argument(
        "--fingertip-radius",
        type=float,
        default=None,
        help="object.fingertip_radius [m] of the meshes (default: the task-file default)",
    )
    ap.add_argument("--only", nargs="*", help="object names to run (default: all)")
    ap.add_argument(
        "--collision",
        default="auto",
        choices=("auto", "facets", "decomposition"),
        help="the meshes' collision shape in the validation (default auto: the hull of a "
        "convex mesh, else its facets, or CoACD's parts above 2000 faces)",
    )
    args = ap.parse_args()
    print(f"# {machine()}")
    cases = objects(args.objects, args.fingertip_radius, args.only)
    for v in args.variant or ["default:{}"]:
        label, _, keys = v.partition(":")
        run_variant(
            label,
            json.loads(keys or "{}"),
            cases,
            args.seeds,
            args.robustness,
            [float(g) for g in args.grip.split(",")],
            args.collision,
            args.squeeze,
        )


if __name__ == "__main__":
    main()
