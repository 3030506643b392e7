"""A manipulation sequence timed in two or more checkouts, alternated: same states? how fast?

    python benchmarks/bench_manipulation_time.py --checkout OLD --checkout NEW
        [--case example --case pads] [--task FILE] [--rounds 3] [--profile N]

The cases (``--case``, default both):

* ``example``: ``examples/tasks/utah_mit_rotate_sphere_point_contact.toml`` as shipped
  (point contacts, ``motion.clearance = false``; before 2026-12-21's fifth session this
  was utah_mit_rotate_sphere.toml with seed 6 and no passive hold);
* ``pads``: the same file with the shipped hand's rolling pads (``description =
  "utah_mit"``), ``planner.seed = 3`` and ``motion.clearance = true`` (written to a
  temporary folder: the three lines replaced, nothing else);

and any ``--task FILE`` (a task file with [hand] and [motion], as it is).

For each round, case and checkout (the checkouts take turns case by case, so that load on
the machine falls on all of them alike), a fresh interpreter started in the checkout
(``PYTHONPATH`` set to it) plans the initial grasp (``dexqp.planning.planner.plan``, not
timed) and then times ``manipulate(problem, motion, weights, grasp=grasp)`` alone, in CPU
(``time.process_time``) and wall time. Reported: per case and checkout the CPU of every
round and their median, the median over the rounds of its CPU over the first checkout's
in the same round; then the answers: every checkout's grasp and sequence (status, relax,
message, every event and every state's numbers: sites, normals, joints, progress, palm,
M-space point, fingertips: ``ManipulationResult.to_dict`` without ``timing``) against the
first checkout's first round: identical (every number equal, bit for bit through JSON's
round-trip float text), or the largest difference of a number and the first key path
where they differ. ``--profile N``: also print the N functions of the most cumulative
time of a cProfile of each case's sequence in each checkout (one extra run). Prints
markdown.
"""

from __future__ import annotations

import statistics
import tempfile
from pathlib import Path

from common import ROOT, machine, parser, run_in_checkout

EXAMPLE = ROOT / "examples" / "tasks" / "utah_mit_rotate_sphere_point_contact.toml"
#: the ``pads`` case: lines of the example replaced (start of the line -> new line)
PADS = {
    "description = ": 'description = "utah_mit"',
    "seed = ": "seed = 3",
    "clearance = ": "clearance = true",
}

CHILD = r"""
import json, sys, time
task, profile = sys.argv[1], int(sys.argv[2])
from dexqp.io.motion_file import load_manipulation
from dexqp.manipulation import manipulate
from dexqp.planning.planner import plan
problem, motion, weights = load_manipulation(task)
grasp = plan(problem)
w0, c0 = time.perf_counter(), time.process_time()
result = manipulate(problem, motion, weights, grasp=grasp)
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
top = []
if profile:
    import cProfile, io, pstats
    prof = cProfile.Profile()
    prof.enable()
    manipulate(problem, motion, weights, grasp=grasp)
    prof.disable()
    stats = pstats.Stats(prof, stream=io.StringIO())
    total = max(s[3] for s in stats.stats.values())
    rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][3])[:profile]
    top = [[f"{k[0].split('dexqp/')[-1]}:{k[1]}({k[2]})", v[3], v[3] / total] for k, v in rows]
d = result.to_dict()
d.pop("timing", None)
d["grasp"] = [grasp.status, grasp.positions().tolist()]
print(json.dumps({"cpu": cpu, "wall": wall, "answer": d, "profile": top}))
"""


def pads_task(folder: Path) -> Path:
    """The ``pads`` case's task file, written into ``folder``."""
    lines = []
    for line in EXAMPLE.read_text().splitlines():
        for start, new in PADS.items():
            if line.startswith(start):
                line = new
        lines.append(line)
    path = folder / "utah_mit_rotate_sphere_pads.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def difference(a, b, path: str = "") -> tuple[float, str | None]:
    """(largest |a - b| over the numbers, the first key path where a and b differ, None
    when they are identical); a difference of structure or text counts as inf."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return float("inf"), path or "/"
        worst, where = 0.0, None
        for k in a:
            d, w = difference(a[k], b[k], f"{path}/{k}")
            worst, where = max(worst, d), where or w
        return worst, where
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return float("inf"), path
        worst, where = 0.0, None
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            d, w = difference(x, y, f"{path}/{i}")
            worst, where = max(worst, d), where or w
        return worst, where
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool):
        if a == b or (a != a and b != b):  # equal, or both NaN
            return 0.0, None
        return abs(a - b), path
    return (0.0, None) if a == b else (float("inf"), path)


def main():
    ap = parser(__doc__, repeat=1)
    ap.add_argument("--checkout", action="append", required=True, type=Path, metavar="DIR")
    ap.add_argument("--case", action="append", choices=("example", "pads"), default=None)
    ap.add_argument("--task", action="append", type=Path, default=[], metavar="FILE")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--profile", type=int, default=0, metavar="N")
    args = ap.parse_args()
    folders = [c.resolve() for c in args.checkout]
    tmp = Path(tempfile.mkdtemp(prefix="bench_manipulation_time_"))
    cases = {}
    for name in args.case or ([] if args.task else ["example", "pads"]):
        cases[name] = EXAMPLE if name == "example" else pads_task(tmp)
    for path in args.task:
        cases[path.name] = path.resolve()
    print(machine())
    print()
    runs = {(c, i): [] for c in cases for i in range(len(folders))}
    for _ in range(args.rounds):
        for case, path in cases.items():
            for i, folder in enumerate(folders):  # the checkouts take turns
                runs[case, i].append(run_in_checkout(folder, CHILD, [str(path), "0"]))
    print("| case | checkout | status | reached | CPU per round | median CPU | CPU ratio |")
    print("|---|---|---|---|---|---|---|")
    for case in cases:
        ref = runs[case, 0]
        for i, folder in enumerate(folders):
            rs = runs[case, i]
            ans = rs[0]["answer"]
            states = ans["states"]
            reached = states[-1]["progress"] if states else 0.0
            cpu = [r["cpu"] for r in rs]
            ratio = statistics.median(r["cpu"] / q["cpu"] for r, q in zip(rs, ref, strict=True))
            print(
                f"| {case} | {folder.name} | {ans['status']} | s = {reached:.4f} "
                f"| {', '.join(f'{c:.2f}' for c in cpu)} s | {statistics.median(cpu):.2f} s "
                f"| {ratio:.2f} |"
            )
    print()
    print(
        f"Answers against {folders[0].name}, round 1 (grasp, events, states; every number "
        "compared):"
    )
    print()
    print("| case | checkout | round | events | states | identical | largest difference | where |")
    print("|---|---|---|---|---|---|---|---|")
    for case in cases:
        ref = runs[case, 0][0]["answer"]
        for i, folder in enumerate(folders):
            for r, run in enumerate(runs[case, i]):
                if i == 0 and r == 0:
                    continue
                ans = run["answer"]
                worst, where = difference(ref, ans)
                print(
                    f"| {case} | {folder.name} | {r + 1} | {len(ans['events'])} "
                    f"| {len(ans['states'])} | {'yes' if where is None else 'no'} "
                    f"| {worst:.3g} | {where or '-'} |"
                )
    if args.profile:
        for case, path in cases.items():
            for folder in folders:
                top = run_in_checkout(folder, CHILD, [str(path), str(args.profile)])["profile"]
                print()
                print(f"cProfile, {case}, {folder.name} (cumulative, share of the sequence):")
                print()
                print("| function | cumulative | share |")
                print("|---|---|---|")
                for name, cum, share in top:
                    print(f"| {name} | {cum:.2f} s | {100 * share:.0f}% |")


if __name__ == "__main__":
    main()
