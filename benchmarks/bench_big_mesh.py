"""Peak memory and time of a big mesh's planning model: cold build, then from the cache.

Run:  python benchmarks/bench_big_mesh.py [--subdivisions 8] [--max-faces N]

Writes ``trimesh.creation.icosphere(subdivisions)`` (8: 1310720 faces, radius 5 cm) as a
binary STL into a temporary folder, then in two fresh interpreters (so each peak is its
own) loads it with ``MeshSurface.from_file(path, face_budget=N)``: first with an empty
disk cache (cold), then from the entry the first wrote. ``--max-faces`` defaults to
dexqp.geometry.mesh.DEFAULT_FACE_BUDGET; a budget above the mesh's faces (e.g.
``--max-faces 2000000``) builds the whole mesh, as before the budget existed. Peak memory
is ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` of the interpreter (imports included).
Prints one markdown table row per run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from common import ROOT, machine

CHILD = """
import json, resource, sys, time
from dexqp.geometry.mesh import MeshSurface
path, budget = sys.argv[1], int(sys.argv[2])
t0 = time.perf_counter()
m = MeshSurface.from_file(path, face_budget=budget)
dt = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"faces": len(m.faces), "source": m.cache_source, "time_s": dt,
                  "peak_bytes": peak}))
"""


def run(path: Path, budget: int, cache: Path) -> dict:
    env = {"DEXQP_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT)}
    import os

    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(path), str(budget)],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
    )
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    import trimesh

    from dexqp.geometry.mesh import DEFAULT_FACE_BUDGET

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subdivisions", type=int, default=8)
    ap.add_argument("--max-faces", type=int, default=DEFAULT_FACE_BUDGET)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tm = trimesh.creation.icosphere(subdivisions=args.subdivisions, radius=0.05)
        path = tmp / "ball.stl"
        tm.export(str(path))
        cache = tmp / "cache"
        print(machine())
        print(
            f"icosphere(subdivisions={args.subdivisions}): {len(tm.faces)} faces, budget "
            f"{args.max_faces}"
        )
        print("| run | model faces | time [s] | peak memory [GB] | cache entry [MB] |")
        print("|---|---|---|---|---|")
        for label in ("cold build", "from the disk cache"):
            r = run(path, args.max_faces, cache)
            entry = sum(f.stat().st_size for f in cache.glob("mesh-*.npz")) / 1e6
            print(
                f"| {label} ({r['source']}) | {r['faces']} | {r['time_s']:.1f} | "
                f"{r['peak_bytes'] / 1e9:.2f} | {entry:.0f} |"
            )


if __name__ == "__main__":
    main()
