"""Property-based tests of task files (TOML and JSON) through the CLI, in process.

Invalid input: exit 2 and exactly one stderr line, never a traceback. A plan that
finishes: a valid JSON (no NaN or infinity). The same input twice: the same JSON,
apart from the timings. A manipulation's ``[motion]`` (on the Utah/MIT rotate-sphere
task): ``dexqp manipulate`` refuses a bad one in one line, and hands a good one to the
engine (replaced by a stub) as the Motion the parser reads.
"""

from __future__ import annotations

import itertools

import pytest
from conftest import TASKS, cli, strict_json
from fuzzing import (
    assert_one_error_line,
    examples,
    mutated_motions,
    mutated_tables,
    to_json,
    to_toml,
    valid_motions,
    valid_tables,
)
from hypothesis import given
from hypothesis import strategies as st

from dexqp.errors import DexqpError, InputError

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


# -- a manipulation's [motion] ----------------------------------------------------------------


def _hand_table():
    """The rotate-sphere example's table without its [motion]."""
    from dexqp.documents import read_document

    table = read_document(TASKS / "utah_mit_rotate_sphere.toml")
    table.pop("motion")
    return table


@examples(100)
@given(table=mutated_motions())
def test_the_motion_parser_raises_only_one_line_input_errors(table):
    from dexqp.io.motion_file import motion_from_table

    try:
        motion, weights = motion_from_table({"hand": {}, **table})
    except InputError as exc:
        assert "\n" not in str(exc) and exc.key.startswith("motion"), str(exc)
    else:
        assert motion.steps() >= 1 and weights.A + weights.B + weights.C > 0


@pytest.fixture
def stub_engine(monkeypatch):
    """``dexqp.manipulation.manipulate`` replaced by a stub that records the motion and
    fails in one line (exit 1), so that no manipulation is carried out."""
    import dexqp.manipulation as manipulation

    calls = []

    def manipulate(problem, motion, weights=None, **kw):
        calls.append((motion, weights))
        raise DexqpError("stub engine")

    monkeypatch.setattr(manipulation, "manipulate", manipulate, raising=False)
    return calls


@examples(30)
@given(motion=mutated_motions() | st.builds(lambda m: {"motion": m}, valid_motions()))
def test_manipulate_refuses_a_bad_motion_in_one_line_or_runs_it(tmp_path, stub_engine, motion):
    from dexqp.io.motion_file import motion_from_table

    table = {**_hand_table(), **motion}
    path = write(tmp_path, table, "toml")
    out = tmp_path / f"m{next(_counter)}.json"
    before = len(stub_engine)
    status, stdout, err = cli("manipulate", path, "--json", out)
    if status == 2:
        assert_one_error_line(status, stdout, err)
        assert len(stub_engine) == before
    else:
        assert (status, stdout, err) == (1, "", "dexqp: stub engine (no file was written)\n")
        assert stub_engine[-1] == motion_from_table(table)
    assert not out.exists()
