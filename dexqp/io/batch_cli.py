"""``dexqp batch SPEC [--workers N] [--ray ADDRESS] [--store PATH] [--export OUT.jsonl]
[--report [--json]]``: parse, call :func:`dexqp.io.batch_run.run_batch`, print.

Without ``--export`` or ``--report`` it runs the batch (resuming the store); with either
it only reads the store (a store that a running batch is writing, too).

Exit status: 0 every planned grasp is stored (whatever their statuses: a grasp that
does not converge is data, its status says so); 1 every grasp is stored but some
raised an error (status "error", their message in ``result``); 2 bad input (one line);
130 stopped by Ctrl-C (a one-line summary; the same command continues).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dexqp.errors import InputError

EXIT_OK, EXIT_ERRORS, EXIT_INTERRUPTED = 0, 1, 130


def default_store(spec_path) -> Path:
    """The store next to the spec: ``SPEC`` with the suffix ``.sqlite``."""
    return Path(spec_path).with_suffix(".sqlite")


def report_text(r: dict) -> str:
    """The terminal form of a report (:meth:`dexqp.io.batch_store.BatchStore.report`)."""
    rate = r["grasps_per_second"]
    conv = r["converged_per_second"]
    lines = [
        f"{r['store']}: {r['done']}/{r['planned']} grasps stored, {r['converged']} converged, "
        f"{r['errors']} errors, in {r['runs']} run(s)",
        "  statuses: " + (", ".join(f"{k} {v}" for k, v in r["statuses"].items()) or "none yet"),
        "  rate: "
        + (
            "-"
            if rate is None
            else f"{rate:.3g} grasps/s, {conv:.3g} converged/s over {r['seconds']:.1f} s"
        ),
    ]
    if r["held"] is not None:
        lines.append(f"  validated {r['validated']}, held {r['held']}")
    width = max((len(n) for n in r["objects"]), default=6)
    lines.append(f"  {'object':<{width}}  done/planned  converged")
    for name, o in r["objects"].items():
        lines.append(f"  {name:<{width}}  {o['done']:>5}/{o['planned']:<6}  {o['converged']:>9}")
    return "\n".join(lines)


def export_jsonl(store, out: str) -> int:
    """Write every stored grasp to ``out``, one JSON object a line: ``object``, ``index``,
    ``seed``, ``status``, ``converged``, ``worker``, ``validation`` and the grasp's
    ``result`` (dexqp.result/1). Returns the number of lines."""
    n = 0
    try:
        with open(out, "w", encoding="utf-8") as fh:
            for row in store.rows():
                line = {
                    "object": row["object"],
                    "index": row["idx"],
                    "seed": row["seed"],
                    "status": row["status"],
                    "converged": row["converged"],
                    "worker": row["worker"],
                    "validation": row["validation"],
                    "result": row["result"],
                }
                fh.write(json.dumps(line, allow_nan=False) + "\n")
                n += 1
    except OSError as exc:
        raise InputError("--export", f"a writable path ({exc.strerror})", out) from None
    return n


def run_cli(args) -> int:
    from dexqp.io.batch_spec import load_spec
    from dexqp.io.batch_store import BatchStore

    if args.json and not args.report:
        raise InputError("--json", "--report beside it (dexqp batch SPEC --report --json)", True)
    if args.workers is not None and args.workers < 0:
        raise InputError("--workers", "an integer >= 0", args.workers)
    store_path = Path(args.store) if args.store else default_store(args.spec)
    if args.report or args.export:
        if not Path(args.spec).is_file():
            raise InputError("", "an existing batch spec", args.spec, file=args.spec)
        store = BatchStore(store_path, create=False)
        try:
            if args.export:
                n = export_jsonl(store, args.export)
                print(f"dexqp batch: {n} grasps written to {args.export}", file=sys.stderr)
            if args.report:
                r = store.report()
                print(json.dumps(r, indent=1) if args.json else report_text(r))
        finally:
            store.close()
        return EXIT_OK

    from dexqp.io.batch_run import run_batch

    spec = load_spec(args.spec)
    if hasattr(args, "warning_lines"):  # the spec is accepted: warnings print as they come
        args.warning_lines.release()
    outcome = run_batch(spec, store_path, workers=args.workers, ray=args.ray)
    print(outcome.summary(), file=sys.stderr)
    if outcome.interrupted:
        return EXIT_INTERRUPTED
    if outcome.stored == 0 and outcome.finished:
        print(f"dexqp batch: nothing to do: {store_path} holds every grasp", file=sys.stderr)
    errors = BatchStore(store_path, create=False)
    try:
        failed = errors.report()["errors"]
    finally:
        errors.close()
    if failed:
        print(
            f"dexqp batch: {failed} grasps raised an error (SELECT object, idx, result FROM "
            f"grasps WHERE status = 'error')",
            file=sys.stderr,
        )
        return EXIT_ERRORS
    return EXIT_OK
