"""What every benchmark shares: paths, the command line, median timing, the machine line.

The benchmarks are scripts (``python benchmarks/bench_NAME.py``); their folder is on
``sys.path`` then, so they import this module as ``common``.

Benchmark objects (meshes that are not part of the repository) come from a folder given
with ``--objects DIR`` or the environment variable ``DEXQP_BENCH_OBJECTS``; the cases
that need them are skipped when neither is given.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the repository
TASKS = ROOT / "examples" / "tasks"
OBJECTS_ENV = "DEXQP_BENCH_OBJECTS"


def median_time(fn: Callable[[], object], repeat: int, warmup: bool = False) -> float:
    """Median wall time [s] (``time.perf_counter``) of ``fn()`` over ``repeat`` calls,
    after one untimed call if ``warmup`` (imports, caches)."""
    if warmup:
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    """One line naming the machine and the software the times were taken with."""
    import numpy as np

    return (
        f"machine: {cpu_model()}, {os.cpu_count()} CPUs (nproc), {platform.system()}, "
        f"Python {platform.python_version()}, numpy {np.__version__}"
    )


def parser(doc: str | None, repeat: int, objects: bool = False) -> argparse.ArgumentParser:
    """An argument parser described by the first line of ``doc`` with ``--repeat N``
    (default ``repeat``) and, with ``objects``, ``--objects DIR``."""
    ap = argparse.ArgumentParser(description=(doc or "").strip().splitlines()[0])
    ap.add_argument("--repeat", type=int, default=repeat, help=f"timed repeats (default {repeat})")
    if objects:
        ap.add_argument(
            "--objects",
            type=Path,
            default=os.environ.get(OBJECTS_ENV) or None,
            metavar="DIR",
            help=f"folder of the benchmark objects (default: ${OBJECTS_ENV}; "
            "the cases that need it are skipped without it)",
        )
    return ap


def object_file(objects: Path | None, name: str) -> Path | None:
    """``objects / name`` if that file exists, else None (the case is skipped)."""
    if objects is None:
        return None
    path = Path(objects) / name
    return path if path.is_file() else None


def run_in_checkout(folder: Path, child: str, argv: list[str]) -> object:
    """Run the Python source ``child`` with ``argv`` in a checkout ``folder`` (its dexqp on
    ``PYTHONPATH``, the folder as working directory) and return the JSON of its last
    printed line."""
    proc = subprocess.run(
        [sys.executable, "-c", child, *argv],
        cwd=folder,
        env=dict(os.environ, PYTHONPATH=str(folder)),
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])
