"""Start-up time: fresh interpreters importing numpy, dexqp, and dexqp's quick-use names.

    python benchmarks/bench_import.py [--repeat N] [--checkout DIR ...]

Each row is the median wall time over N fresh interpreters (``python -c CODE`` started
in a checkout of dexqp, so that it imports that checkout; timed from outside with
``time.perf_counter``, so the interpreter's own start-up is included), after one untimed
run that warms the file system cache. The runs of all rows are interleaved (round
robin), so that a change in the machine's load shifts every row alike. ``--checkout``
adds the dexqp rows of other checkouts (for example a before/after pair); the default
is this one. The baseline is ``python -c "pass"``; the issue's goal is ``import dexqp``
at most 3 times ``import numpy``. Prints a markdown table.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

from common import ROOT, machine, parser

BASELINES = ("pass", "import numpy")
DEXQP = ("import dexqp", "from dexqp import load_task, plan")


def run(code: str, cwd: Path) -> float:
    """Wall time [s] of ``python -c code`` started in ``cwd``."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], cwd=cwd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = parser(__doc__, repeat=21)
    ap.add_argument("--checkout", type=Path, action="append", metavar="DIR")
    args = ap.parse_args()
    checkouts = [c.resolve() for c in args.checkout or [ROOT]]
    rows = [(code, ROOT) for code in BASELINES]
    rows += [(code, c) for c in checkouts for code in DEXQP]
    for code, cwd in rows:
        run(code, cwd)  # warm-up
    times: dict[tuple[str, Path], list[float]] = {row: [] for row in rows}
    for _ in range(args.repeat):
        for row in rows:
            times[row].append(run(*row))
    med = {row: statistics.median(t) for row, t in times.items()}
    numpy = med["import numpy", ROOT]
    print(f"{machine()}; median of {args.repeat} fresh interpreters per row\n")
    print("| command | checkout | median [ms] | / import numpy |")
    print("|---|---|---:|---:|")
    for (code, cwd), t in med.items():
        where = "" if code in BASELINES else cwd.name
        print(f'| `python -c "{code}"` | {where} | {1e3 * t:.1f} | {t / numpy:.2f} |')


if __name__ == "__main__":
    main()
