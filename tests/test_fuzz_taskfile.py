"""Property-based tests of task files (TOML and JSON) through the CLI, in process.

Invalid input: exit 2 and exactly one stderr line, never a traceback. A plan that
finishes: a valid JSON (no NaN or infinity). The same input twice: the same JSON,
apart from the timings.
"""

from __future__ import annotations

import itertools

from conftest import cli, strict_json
from fuzzing import assert_one_error_line, examples, mutated_tables, to_json, to_toml, valid_tables
from hypothesis import given
from hypothesis import strategies as st

_counter = itertools.count()


def write(tmp_path, table, fmt):
    path = tmp_path / f"task{next(_counter)}.{fmt}"
    path.write_text(to_toml(table) if fmt == "toml" else to_json(table), encoding="utf-8")
    return path


def check_contract(status, out, err):
    """Any task file: valid (0), a computation that failed (1, one line) or bad input."""
    if status == 2:
        assert_one_error_line(status, out, err)
    elif status == 1:
        assert err.count("\n") == 1 and err.startswith("dexqp: "), err
    else:
        assert status == 0 and "valid" in out, (status, out, err)


@examples(200)
@given(table=mutated_tables(), fmt=st.sampled_from(["toml", "json"]))
def test_mutated_task_files_give_one_line(tmp_path, table, fmt):
    status, out, err = cli("check", write(tmp_path, table, fmt))
    check_contract(status, out, err)


@examples(30)
@given(table=valid_tables(), fmt=st.sampled_from(["toml", "json"]))
def test_valid_task_files_pass_check(tmp_path, table, fmt):
    status, out, err = cli("check", write(tmp_path, table, fmt))
    assert status == 0, err
    assert out.splitlines()[0].endswith(": valid")


def without_times(data):
    """A result JSON without what depends on the clock: ``timing``, the history's solve
    times and the bounds' time."""
    data = dict(data)
    data.pop("timing", None)
    data["history"] = [{k: v for k, v in h.items() if k != "solve_time_s"} for h in data["history"]]
    if data.get("bounds"):
        data["bounds"] = {k: v for k, v in data["bounds"].items() if k != "time_s"}
    return data


@examples(16)
@given(table=valid_tables(), fmt=st.sampled_from(["toml", "json"]))
def test_a_finished_plan_writes_valid_json_and_repeats_itself(tmp_path, table, fmt):
    task = write(tmp_path, table, fmt)
    results = []
    for _ in range(2):
        out = tmp_path / f"r{next(_counter)}.json"
        status, stdout, err = cli("solve", task, "--json", out, "--quiet")
        assert status in (0, 1), err
        results.append(strict_json(out.read_text(encoding="utf-8")))
    assert results[0]["schema"] == "dexqp.result/1"
    assert without_times(results[0]) == without_times(results[1])


@examples(60)
@given(table=mutated_tables(), fmt=st.sampled_from(["toml", "json"]))
def test_mutated_task_files_solve_to_one_line_or_a_valid_json(tmp_path, table, fmt):
    """solve: bad input -> one line and no file; otherwise the plan's JSON is valid."""
    out = tmp_path / f"r{next(_counter)}.json"
    status, stdout, err = cli("solve", write(tmp_path, table, fmt), "--json", out, "--quiet")
    if status == 2:
        assert_one_error_line(status, stdout, err)
        assert not out.exists()
    elif out.exists():
        assert strict_json(out.read_text(encoding="utf-8"))["schema"] == "dexqp.result/1"
    else:  # a computation that failed: one line, exit 1
        assert status == 1 and err.count("\n") == 1, err
