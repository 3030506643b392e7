"""Timings of dexqp.geometry.mesh on the benchmark objects: model build, locate, move.

Run:  python benchmarks/bench_mesh.py [--repeat N] [--objects DIR] [files ...]

Without files: duck.obj and blob_010.obj of the benchmark objects folder (``--objects``
or $DEXQP_BENCH_OBJECTS; skipped when neither is given). The disk cache is
redirected to a temporary directory, so the user's cache is neither read nor
written. Prints one markdown table; every time is the median over the repeats.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import trimesh
from common import machine, median_time, object_file, parser

DEFAULT_FILES = ("duck.obj", "blob_010.obj")  # in the benchmark objects folder


def bench_file(path: Path, repeat: int, rng: np.random.Generator) -> dict:
    from dexqp.geometry import mesh as meshmod
    from dexqp.geometry.mesh import MeshSurface
    from dexqp.grasp.object_model import vertex_wrenches

    tm = trimesh.load(str(path), force="mesh")

    def cold():
        meshmod.clear_memory_cache()
        for f in meshmod.cache_directory().glob("mesh-*.npz"):
            f.unlink()
        m = MeshSurface(tm)
        assert m.cache_source == "built"

    def disk():
        meshmod.clear_memory_cache()
        m = MeshSurface(tm)
        assert m.cache_source == "disk"

    def memory():
        m = MeshSurface(tm)
        assert m.cache_source == "memory"

    t_cold = median_time(cold, repeat)
    t_disk = median_time(disk, repeat)
    t_mem = median_time(memory, repeat)
    t_load = median_time(lambda: MeshSurface.from_file(path), repeat)

    m = MeshSurface(tm)
    m.locate(np.zeros(3))  # builds the R-tree once
    # query points near the surface (as in the planner): surface points offset by ~1% of L
    faces = rng.integers(len(m.faces), size=200)
    bary = rng.dirichlet([1.0, 1.0, 1.0], size=200)
    on = np.einsum("mk,mkx->mx", bary, m.vertices[m.faces[faces]])
    queries = on + rng.normal(scale=0.01 * m.length_scale, size=on.shape)  # (200, 3) [m]
    t_locate = median_time(lambda: [m.locate(q) for q in queries], repeat) / len(queries)
    t_project = median_time(lambda: m.project(queries), repeat) / len(queries)

    sites = [m.locate(q) for q in queries[:50]]
    angles = rng.uniform(0.0, 2.0 * np.pi, size=len(sites))
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (50, 2)
    short = 1e-3 * m.length_scale  # [m]
    long = 2.0 * m.length_scale  # [m]
    t_short = median_time(
        lambda: [m.move(s, short * d) for s, d in zip(sites, dirs, strict=True)], repeat
    ) / len(sites)
    t_long = median_time(
        lambda: [m.move(s, long * d) for s, d in zip(sites, dirs, strict=True)], repeat
    ) / len(sites)
    crossings = np.mean(
        [
            len(m.walk(*s.patch, s.dp @ (long * d)).path) - 2
            for s, d in zip(sites, dirs, strict=True)
        ]
    )
    t_table = median_time(
        lambda: (
            m._model.pop("_vertex_points", None),
            m._model.pop("_vertex_frames", None),
            m.memo.clear(),
            vertex_wrenches(m, 0.5, 4, np.zeros(3), 0.05),
        ),
        max(1, repeat // 2),
    )
    return {
        "file": path.name,
        "V": len(m.vertices),
        "F": len(m.faces),
        "cold": t_cold,
        "disk": t_disk,
        "memory": t_mem,
        "from_file": t_load,
        "locate": t_locate,
        "project": t_project,
        "short": t_short,
        "long": t_long,
        "long_len": long,
        "crossings": crossings,
        "table": t_table,
    }


def main(argv=None) -> None:
    ap = parser(__doc__, repeat=7, objects=True)
    ap.add_argument("files", nargs="*", type=Path)
    args = ap.parse_args(argv)
    files = args.files or [f for f in (object_file(args.objects, n) for n in DEFAULT_FILES) if f]
    if not files:
        print("bench_mesh: no mesh files (give them, or --objects DIR / $DEXQP_BENCH_OBJECTS)")
        return
    print(machine() + "\n")
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(prefix="dexqp-bench-cache-") as cache:
        os.environ["DEXQP_CACHE_DIR"] = cache
        rows = [bench_file(f, args.repeat, rng) for f in files]
    print(
        "| mesh | V | F | model build cold [ms] | cached: disk [ms] | cached: memory [ms] "
        "| from_file (memory hit) [ms] | locate [us] | project, batch of 200 [us/point] "
        "| move 0.001 L [us] | move 2 L [ms] (faces crossed) | vertex wrench table [ms] |"
    )
    print("|" + "---|" * 12)
    for r in rows:
        print(
            f"| {r['file']} | {r['V']} | {r['F']} | {1e3 * r['cold']:.1f} | {1e3 * r['disk']:.2f} "
            f"| {1e3 * r['memory']:.2f} | {1e3 * r['from_file']:.2f} | {1e6 * r['locate']:.0f} "
            f"| {1e6 * r['project']:.0f} | {1e6 * r['short']:.0f} "
            f"| {1e3 * r['long']:.2f} ({r['crossings']:.0f}) | {1e3 * r['table']:.1f} |"
        )
    print(f"\nL = half the bounding-box diagonal; median of {args.repeat} repeats.")


if __name__ == "__main__":
    main()
