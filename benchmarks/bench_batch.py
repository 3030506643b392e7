"""Converged grasps per second of ``dexqp batch`` with 1 and 2 workers, and where the time goes.

    python benchmarks/bench_batch.py --objects DIR [--grasps N] [--workers 1,2]
        [--guidance auto] [--metrics-linf never] [--max-iterations K] [--repeat R]

Every mesh of the objects folder (``--objects`` or $DEXQP_BENCH_OBJECTS: *.obj, *.stl,
*.ply), N grasps per object, 4 free sites with seeded random starts, robustness 0.5,
mu 0.5, k 4, clarabel: a spec written to a temporary folder and run as the command
``python -m dexqp batch SPEC --workers W`` in a subprocess with a fresh store and a
fresh model cache (``DEXQP_CACHE_DIR``), so every run builds the objects' models
itself. The worker counts run back to back (1, 2, 1, 2, ... with ``--repeat``), so a
machine shared with other work loads them alike.

Reported per run: wall time of the command, its CPU time (user + system: the
command's own, from ``getrusage(RUSAGE_CHILDREN)``, plus the workers' ``cpu_s`` of
every grasp), converged grasps and grasps per second over the
whole command, the rate the store reports (first to last stored grasp of the run),
distinct converged grasps (site sets equal to 0.1 mm count once), and per grasp: model
build (the parent's build of each object's models / grasps), planning (the result's
``timing.total_s``), the rest of the worker's time for the grasp (problem, metrics,
JSON: ``wall_s - total_s``), storing a row (timed apart: inserts of a typical row into
a fresh store) and what is left of the wall time (start-up, scheduling).
"""

from __future__ import annotations

import json
import os
import resource
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import ROOT, machine, parser

MESH_SUFFIXES = (".obj", ".stl", ".ply")


def write_spec(folder: Path, objects: list[Path], args) -> Path:
    planner = [f'metrics_linf = "{args.metrics_linf}"', f'guidance = "{args.guidance}"']
    if args.max_iterations:
        planner.append(f"max_iterations = {args.max_iterations}")
    text = "\n".join(
        [
            "[batch]",
            f"objects = {json.dumps([str(p) for p in objects])}",
            f"grasps_per_object = {args.grasps}",
            "seed = 0",
            "sites = 4",
            "[contact]",
            "friction = 0.5",
            "cone_edges = 4",
            "[task]",
            "robustness = 0.5",
            "[planner]",
            *planner,
            "",
        ]
    )
    path = folder / "spec.toml"
    path.write_text(text)
    return path


def cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(spec: Path, workers: int, folder: Path, tag: str) -> dict:
    store = folder / f"{tag}.sqlite"
    env = dict(os.environ, PYTHONPATH=str(ROOT), DEXQP_CACHE_DIR=str(folder / f"cache-{tag}"))
    cmd = [sys.executable, "-m", "dexqp", "batch", str(spec), "--workers", str(workers)]
    c0, t0 = cpu_children(), time.perf_counter()
    proc = subprocess.run(
        cmd + ["--store", str(store)], env=env, cwd=ROOT, capture_output=True, text=True
    )
    wall, cpu = time.perf_counter() - t0, cpu_children() - c0
    if proc.returncode not in (0, 1):
        raise SystemExit(f"dexqp batch failed ({proc.returncode}): {proc.stderr.strip()}")
    report = json.loads(
        subprocess.run(
            cmd[:5] + ["--store", str(store), "--report", "--json"],
            env=env,
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    db = sqlite3.connect(store)
    n, plan_s, wall_s, worker_cpu = db.execute(
        "SELECT COUNT(*), SUM(total_s), SUM(wall_s), SUM(cpu_s) FROM grasps"
    ).fetchone()
    model_s = db.execute("SELECT SUM(model_s) FROM objects").fetchone()[0] or 0.0
    distinct = set()
    for obj, sites in db.execute("SELECT object, sites FROM grasps WHERE converged = 1"):
        key = tuple(sorted(tuple(round(v, 4) for v in p) for p in json.loads(sites)))
        distinct.add((obj, key))
    db.close()
    return {
        "workers": workers,
        "wall_s": wall,
        "cpu_s": cpu + worker_cpu,
        "grasps": n,
        "converged": report["converged"],
        "distinct": len(distinct),
        "store_rate": report["converged_per_second"],
        "model_ms": 1e3 * model_s / n,
        "plan_ms": 1e3 * plan_s / n,
        "rest_ms": 1e3 * (wall_s - plan_s) / n,
        "left_ms": 1e3 * (wall * workers - wall_s - model_s) / n,
    }


def store_ms(folder: Path, count: int = 200) -> float:
    """Milliseconds per row stored (one transaction each) of a typical grasp's row."""
    sys.path.insert(0, str(ROOT))
    from dexqp.io.batch_store import BatchStore, GraspRow

    src = sqlite3.connect(next(folder.glob("*.sqlite")))
    cols = src.execute(
        "SELECT object, idx, seed, status, converged, objective, epsilon_l1, force_closure, "
        "sites, q, total_s, wall_s, cpu_s, worker, result FROM grasps LIMIT 1"
    ).fetchone()
    src.close()
    store = BatchStore(folder / "store-timing.sqlite")
    run_id = store.start_run(1, "timing")
    t0 = time.perf_counter()
    for i in range(count):
        row = GraspRow(
            cols[0], i, cols[2], cols[3], bool(cols[4]), cols[5], cols[6], bool(cols[7]),
            json.loads(cols[8]), None, cols[10], cols[11], cols[12], cols[13], None, None,
            json.loads(cols[14]),
        )  # fmt: skip
        store.insert(row, run_id)
    dt = time.perf_counter() - t0
    store.close()
    return 1e3 * dt / count


def main():
    ap = parser(__doc__, repeat=1, objects=True)
    ap.add_argument("--grasps", type=int, default=20, help="grasps per object")
    ap.add_argument("--workers", default="1,2", help="worker counts, run back to back")
    ap.add_argument("--guidance", default="auto", choices=("auto", "off"))
    ap.add_argument("--metrics-linf", default="never", choices=("auto", "always", "never"))
    ap.add_argument("--max-iterations", type=int, default=0, help="0: the planner's default")
    args = ap.parse_args()
    if args.objects is None:
        raise SystemExit("no --objects folder (or $DEXQP_BENCH_OBJECTS): nothing to measure")
    objects = sorted(
        p.resolve() for p in Path(args.objects).iterdir() if p.suffix.lower() in MESH_SUFFIXES
    )
    counts = [int(w) for w in args.workers.split(",")]
    print(machine())
    print(
        f"{len(objects)} objects x {args.grasps} grasps, 4 free sites, robustness 0.5, "
        f"planner.guidance = {args.guidance!r}, metrics_linf = {args.metrics_linf!r}"
        + (f", max_iterations = {args.max_iterations}" if args.max_iterations else "")
    )
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    print()
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        folder = Path(tmp)
        spec = write_spec(folder, objects, args)
        rows = []
        for r in range(args.repeat):
            for w in counts:
                rows.append(run(spec, w, folder, f"w{w}-r{r}"))
        per_row = store_ms(folder)
    print(
        "| workers | wall | CPU | converged / grasps | distinct converged | converged/s (wall) "
        "| converged/s (store) | model build | planning | metrics, JSON, problem | store | "
        "start-up, scheduling |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for x in rows:
        print(
            f"| {x['workers']} | {x['wall_s']:.1f} s | {x['cpu_s']:.1f} s | "
            f"{x['converged']}/{x['grasps']} | {x['distinct']} | "
            f"{x['converged'] / x['wall_s']:.2f} | {x['store_rate']:.2f} | "
            f"{x['model_ms']:.1f} ms | {x['plan_ms']:.1f} ms | {x['rest_ms']:.1f} ms | "
            f"{per_row:.2f} ms | {x['left_ms']:.1f} ms |"
        )
    print()
    print("per grasp: model build, planning, the rest of the worker's time and start-up are")
    print("worker-seconds per grasp (divide by the workers for wall time); store is the")
    print("parent's time per row.")
    for base in (w for w in counts if w == 1):
        for x in rows:
            if x["workers"] != base:
                ones = [y for y in rows if y["workers"] == base]
                one = min(ones, key=lambda y: abs(rows.index(y) - rows.index(x)))
                gain = (x["converged"] / x["wall_s"]) / (one["converged"] / one["wall_s"])
                print(
                    f"speed-up of {x['workers']} workers over 1 (converged/s, wall, run next "
                    f"to it): {gain:.2f}x"
                    f"; by the store's rate: {x['store_rate'] / one['store_rate']:.2f}x"
                )
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
