"""``dexqp validate``: one result or many, a table, a summary line, the batch JSON.

One result prints the six directions (held, displacement [mm], rotation [deg]) and the
settle, penetration, peak-force and timing lines; several results (files, or folders
meaning their ``*.json`` files whose schema is ``dexqp.result/1``) print one row per
result and the summary line ``N results: H held 6/6, F failed, E refused; ...``.
Exit status: 0 when every result holds in all six directions, 1 when one does not, 2 on
bad input (a listed file that is not a result, a refused object or site, MuJoCo missing).
``--json`` writes ``dexqp.validation/1`` for one result, ``dexqp.validation_batch/1``
(docs/definitions.md) for several.
"""

from __future__ import annotations

import json
from pathlib import Path

from dexqp.errors import InputError

BATCH_SCHEMA = "dexqp.validation_batch/1"


def expand(sources: list[str]) -> tuple[list[str], int]:
    """The result files of the command line: files as given, folders as their ``*.json``
    results (sorted; files of another schema skipped); (files, how many were skipped)."""
    files, skipped = [], 0
    for s in sources:
        path = Path(s)
        if path.is_dir():
            for f in sorted(path.glob("*.json")):
                if _is_result(f):
                    files.append(str(f))
                else:
                    skipped += 1
        else:
            files.append(s)
    return files, skipped


def _is_result(path: Path) -> bool:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("schema") == "dexqp.result/1"


def _mm(x) -> str:
    return "     nan" if x is None else f"{x * 1e3:8.2f}"


def _deg(x) -> str:
    return "    nan" if x is None else f"{x:7.2f}"


def _newton(x) -> str:
    return "nan" if x is None else f"{x:.3g} N"


def single_report(v) -> str:
    """The table of one :class:`dexqp.validation.protocol.Validation`."""
    j = v.to_json()
    obj = j["object"]
    lines = [
        f"{v.result or 'result'}: {'HELD' if v.held else 'NOT HELD'} {v.held_count}/6 "
        f"({v.mode}, grip {v.grip_force:g} N, disturbance {v.disturbance:.3g} N)",
        "  direction  held  displacement [mm]  rotation [deg]",
    ]
    for d in j["directions"]:
        lines.append(
            f"  {d['direction']:<9}  {'yes' if d['held'] else 'no ':<4}  "
            f"{_mm(d['displacement_m'])}           {_deg(d['rotation_deg'])}"
        )
    lines.append(
        f"  settle drift {_mm(j['settle_drift_m']).strip()} mm, "
        f"{_deg(j['settle_rotation_deg']).strip()} deg; penetration at rest "
        f"{_mm(j['penetration_m']).strip()} mm; peak contact force "
        f"{_newton(j['max_contact_force'])}"
    )
    lines.append(f"  squeeze: {j['internal_forces']['message']}")
    if v.rest is not None:
        lines.append(f"  {v.rest.summary()}")
    lines.append(
        f"  object: {obj['kind']} as {obj['shape']} ({obj['parts']} part(s)), "
        f"{obj['mass']:g} kg ({obj['mass_source']}); sites within "
        f"{max(abs(d) for d in v.site_distances_m) * 1e3:.2f} mm of the collision shape"
    )
    t = v.timing
    lines.append(
        f"  time {t['total_s']:.3f} s (prepare {t['prepare_s']:.3f}, compile "
        f"{t['build_s']:.3f}, settle {t['settle_s']:.3f}, six directions "
        f"{t['directions_s']:.3f})"
    )
    if v.reason:
        lines.append(f"  {v.reason}")
    return "\n".join(lines)


def batch_rows(outcomes: list) -> list[str]:
    """One row per result: (file, Validation or the InputError it raised)."""
    from dexqp.validation.protocol import DIRECTIONS

    names = " ".join(f"{n:>3}" for n, _ in DIRECTIONS)
    lines = [f"  held  {names}   max disp [mm]  max rot [deg]  time [s]  result"]
    for file, v in outcomes:
        if isinstance(v, InputError):
            lines.append(f"  refused: {v}")
            continue
        marks = " ".join(f"{'ok' if d.held else 'X':>3}" for d in v.directions)
        disp = max((d.displacement_m for d in v.directions), default=0.0)
        rot = max((d.rotation_deg for d in v.directions), default=0.0)
        lines.append(
            f"  {v.held_count}/6   {marks}   {disp * 1e3:13.2f}  {rot:13.2f}  "
            f"{v.timing['total_s']:8.3f}  {file}"
        )
    return lines


def summary_line(outcomes: list, skipped: int = 0) -> str:
    """``N results: H held 6/6, F failed, E refused; failures per direction ...``."""
    from dexqp.validation.protocol import DIRECTIONS

    done = [v for _, v in outcomes if not isinstance(v, InputError)]
    held = sum(v.held for v in done)
    refused = len(outcomes) - len(done)
    per = {n: sum(not v.directions[k].held for v in done) for k, (n, _) in enumerate(DIRECTIONS)}
    text = (
        f"{len(outcomes)} results: {held} held 6/6, {len(done) - held} failed, "
        f"{refused} refused; failures per direction "
        + ", ".join(f"{n} {c}" for n, c in per.items())
    )
    if done:
        times = sorted(v.timing["total_s"] for v in done)
        text += f"; median time {times[len(times) // 2]:.3f} s per result"
    if skipped:
        text += f"; {skipped} non-result JSON file(s) skipped"
    return text


def batch_json(outcomes: list) -> dict:
    """``dexqp.validation_batch/1``."""
    results = []
    for file, v in outcomes:
        if isinstance(v, InputError):
            results.append({"result": file, "error": str(v)})
        else:
            results.append(v.to_json())
    done = [v for _, v in outcomes if not isinstance(v, InputError)]
    return {
        "schema": BATCH_SCHEMA,
        "results": results,
        "held": sum(v.held for v in done),
        "total": len(outcomes),
        "refused": len(outcomes) - len(done),
    }


def run_cli(args, check_outputs) -> int:
    """The ``dexqp validate`` command (exit statuses in the module docstring).

    ``check_outputs(args, inputs)`` checks ``--json`` and ``--plot`` before any simulation
    (neither may replace a result being read); both are written atomically."""
    from dexqp.io.output import write_json_atomic
    from dexqp.validation import require_mujoco, validate

    files, skipped = expand(args.results)
    if not files:
        raise InputError("RESULT", "a result JSON or a folder holding some", args.results)
    check_outputs(args, files)
    written = getattr(args, "written", [])

    def write_json(path, data):
        write_json_atomic(path, data)
        written.append(path)

    if args.plot:
        if len(files) != 1:
            raise InputError("--plot", "a single result (the trajectory of one validation)", None)
        from dexqp.io.plotting import require_matplotlib

        require_matplotlib()
    require_mujoco()
    if len(files) == 1:
        v = validate(files[0], mode=args.mode, grip=args.grip, squeeze=args.squeeze)
        if args.json:
            write_json(args.json, v.to_json())
        if args.plot:
            from dexqp.io.plotting import plot_validation

            plot_validation(v, args.plot)
            written.append(args.plot)
        print(single_report(v))
        return 0 if v.held else 1
    outcomes = []
    for f in files:
        try:
            outcomes.append((f, validate(f, mode=args.mode, grip=args.grip, squeeze=args.squeeze)))
        except InputError as exc:
            outcomes.append((f, exc.with_file(f)))
    if args.json:
        write_json(args.json, batch_json(outcomes))
    print("\n".join(batch_rows(outcomes)))
    print(summary_line(outcomes, skipped))
    if any(isinstance(v, InputError) for _, v in outcomes):
        return 2
    return 0 if all(v.held for _, v in outcomes) else 1
