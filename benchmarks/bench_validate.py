"""Do converged grasps hold? Site-only grasps on meshes, validated in MuJoCo (issue 10).

    python benchmarks/bench_validate.py --objects DIR [--starts N] [--sites 4]
        [--robustness 0.5,1.0] [--grip 3] [--seed K] [--guidance auto|off]

For every mesh in the objects folder (``--objects`` or $DEXQP_BENCH_OBJECTS), robustness
and number of free sites: ``--starts`` seeded start sets (the generator of
bench_success.py: random directions from the centre of mass, projected), each planned
by :func:`dexqp.plan` (mu 0.5, k 4, the planner's defaults), and every converged grasp
validated by :func:`dexqp.validation.validate` in fingertips mode at ``--grip`` newtons
(0.15 kg object, the protocol of docs/validation.md). Reported per case: converged /
planned, held 6/6 / converged (survival), failures per direction, the median
epsilon_l1 of held and of failed grasps, the largest penetration at rest, and the
median validation time per grasp split into prepare (object, internal forces, scene),
compile, settle and the six directions. A mesh's first validation builds its convex
decomposition (cached by content, reported apart as "first"). Also per case: how many
distinct grasps the converged plans are (final sites rounded to 1 mm), the deviation
[deg] between the planner's normals at the final sites and the simulated faces'
normals, and with ``--planned-normals`` how many hold when squeezed along the planner's
normals instead. Prints markdown.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

from bench_success import MESH_SUFFIXES, problem_for, start_sets
from common import machine, parser

from dexqp.geometry.mesh import MeshSurface
from dexqp.planning.planner import plan
from dexqp.validation import validate
from dexqp.validation.protocol import DIRECTIONS


def median(xs):
    return statistics.median(xs) if xs else None


def fmt(x, unit="", digits=3):
    return "-" if x is None else f"{x:.{digits}g}{unit}"


def cases(args):
    files = sorted(p for p in Path(args.objects).iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    for path in files:
        surface = MeshSurface.from_file(path.resolve())
        center = surface.default_center_of_mass()
        first = True
        for n in args.sites:
            for rob in args.robustness:
                row = {"mesh": path.name, "sites": n, "robustness": rob, "planned": 0}
                row.update(converged=0, held=0, eps_held=[], eps_failed=[], times=[])
                row.update(fail={d: 0 for d, _ in DIRECTIONS}, penetration=0.0, split=[])
                row.update(first_s=None, shape="", settle_failures=0, deviation=[])
                row.update(held_planned=0, distinct=set())
                for starts in start_sets(surface, center, args.starts, n, args.seed):
                    r = plan(problem_for(surface, rob, starts, args.guidance))
                    row["planned"] += 1
                    if not r.converged:
                        continue
                    row["converged"] += 1
                    data = r.to_json()
                    row["distinct"].add(tuple(r.positions().round(3).reshape(-1)))
                    t0 = time.perf_counter()
                    v = validate(data, mode="fingertips", grip=args.grip)
                    dt = time.perf_counter() - t0
                    row["deviation"] += v.normal_deviation_deg
                    if args.planned_normals:
                        w = validate(data, mode="fingertips", grip=args.grip, normals="planned")
                        row["held_planned"] += w.held
                    if first:
                        row["first_s"], first = dt, False
                    else:
                        row["times"].append(dt)
                        row["split"].append(v.timing)
                    row["shape"] = f"{v.object['shape']} ({v.object['parts']})"
                    eps = data["metrics"]["epsilon_l1"] if data["metrics"] else None
                    row["held"] += v.held
                    (row["eps_held"] if v.held else row["eps_failed"]).append(eps)
                    for d in v.directions:
                        row["fail"][d.direction] += not d.held
                    row["settle_failures"] += bool(v.reason.startswith("the object moved"))
                    if v.penetration_m == v.penetration_m:  # not NaN
                        row["penetration"] = max(row["penetration"], v.penetration_m)
                yield row


def main():
    ap = parser(__doc__, repeat=1, objects=True)
    ap.add_argument("--starts", type=int, default=20, help="seeded start sets per case")
    ap.add_argument("--sites", default="4", help="numbers of free sites")
    ap.add_argument("--robustness", default="0.5,1.0")
    ap.add_argument("--grip", type=float, default=3.0, help="largest squeeze force [N]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--guidance", default="auto", choices=("auto", "off"), help="planner.guidance")
    ap.add_argument(
        "--planned-normals",
        action="store_true",
        help="also validate squeezing along the planner's normals (validate(normals='planned'))",
    )
    args = ap.parse_args()
    args.sites = [int(s) for s in args.sites.split(",")]
    args.robustness = [float(s) for s in args.robustness.split(",")]
    print(machine())
    import mujoco

    print(f"MuJoCo {mujoco.__version__}; grip {args.grip:g} N; planner.guidance {args.guidance!r}")
    print()
    if args.objects is None:
        print("no --objects folder: nothing to validate")
        return
    names = " | ".join(d for d, _ in DIRECTIONS)
    print(
        "| mesh | sites | robustness | collision shape | converged (distinct) | held 6/6 | "
        "held 6/6, planned normals | "
        f"squeezed out | failures {names} | eps_l1 held | eps_l1 failed | "
        "normal deviation median / max | max penetration | median validation | first |"
    )
    print("|" + "---|" * (14 + len(DIRECTIONS)))
    totals: dict = {}
    for row in cases(args):
        fails = " | ".join(str(row["fail"][d]) for d, _ in DIRECTIONS)
        print(
            f"| {row['mesh']} | {row['sites']} | {row['robustness']:g} | {row['shape']} | "
            f"{row['converged']}/{row['planned']} ({len(row['distinct'])}) | "
            f"{row['held']}/{row['converged']} | "
            f"{row['held_planned'] if args.planned_normals else '-'} | "
            f"{row['settle_failures']} | {fails} | "
            f"{fmt(median([e for e in row['eps_held'] if e is not None]))} | "
            f"{fmt(median([e for e in row['eps_failed'] if e is not None]))} | "
            f"{fmt(median(row['deviation']), ' deg', 2)} / "
            f"{fmt(max(row['deviation'], default=None), ' deg', 2)} | "
            f"{fmt(row['penetration'] * 1e3, ' mm', 2)} | {fmt(median(row['times']), ' s')} | "
            f"{fmt(row['first_s'], ' s')} |",
            flush=True,
        )
        t = totals.setdefault((row["sites"], row["robustness"]), {"rows": []})
        t["rows"].append(row)
    print()
    print(
        "| sites | robustness | converged | held 6/6 (survival) | held 6/6, planned normals | "
        "squeezed out | "
        f"failures {names} | median eps_l1 held | median eps_l1 failed | "
        "max penetration | validation per grasp (median) | prepare | compile | settle | "
        "six directions |"
    )
    print("|" + "---|" * (14 + len(DIRECTIONS)))
    for (n, rob), t in sorted(totals.items()):
        rows = t["rows"]
        conv = sum(r["converged"] for r in rows)
        planned = sum(r["planned"] for r in rows)
        held = sum(r["held"] for r in rows)
        held_p = sum(r["held_planned"] for r in rows) if args.planned_normals else None
        out = sum(r["settle_failures"] for r in rows)
        fails = " | ".join(str(sum(r["fail"][d] for r in rows)) for d, _ in DIRECTIONS)
        eh = [e for r in rows for e in r["eps_held"] if e is not None]
        ef = [e for r in rows for e in r["eps_failed"] if e is not None]
        times = [x for r in rows for x in r["times"]]
        split = [s for r in rows for s in r["split"]]
        part = {k: median([s[k] for s in split]) for k in ("prepare_s", "build_s", "settle_s")}
        part["directions_s"] = median([s["directions_s"] for s in split])
        pen = max((r["penetration"] for r in rows), default=0.0)
        surv = f"{held}/{conv} ({100 * held / conv:.0f} %)" if conv else "-"
        print(
            f"| {n} | {rob:g} | {conv}/{planned} | {surv} | {'-' if held_p is None else held_p} | "
            f"{out} | {fails} | {fmt(median(eh))} | "
            f"{fmt(median(ef))} | {fmt(pen * 1e3, ' mm', 2)} | {fmt(median(times), ' s')} | "
            f"{fmt(part['prepare_s'], ' s')} | {fmt(part['build_s'], ' s')} | "
            f"{fmt(part['settle_s'], ' s')} | {fmt(part['directions_s'], ' s')} |"
        )


if __name__ == "__main__":
    main()
