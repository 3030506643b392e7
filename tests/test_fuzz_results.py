"""Property-based tests of ``dexqp metrics`` on mutated result files, in process.

A result JSON with one to three values replaced (wrong types, huge, tiny or non-finite
numbers, deep nesting), keys removed or added: exit 0 with a valid metrics JSON, or exit
2 with exactly one stderr line naming the file; never a traceback.
"""

from __future__ import annotations

import copy
import itertools
import json

import pytest
from conftest import SPHERE_TASK, cli, strict_json, write_task
from fuzzing import assert_one_error_line, examples, weird_values
from hypothesis import given
from hypothesis import strategies as st

_counter = itertools.count()


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz-result")
    task = write_task(folder, SPHERE_TASK + '[planner]\nguidance = "off"\nmax_iterations = 5\n')
    status, _, err = cli("solve", task, "--json", folder / "r.json")
    assert status in (0, 1), err
    data = json.loads((folder / "r.json").read_text())
    data["history"] = data["history"][:2]  # keep the mutations on what metrics reads
    return data


def _paths(value, prefix=()):
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _paths(v, (*prefix, i))


READ = ("schema", "model", "task", "sites", "object")


@st.composite
def mutations(draw, data):
    data = copy.deepcopy(data)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(data) if p and (p[0] in READ)]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for step in path[:-1]:
            parent = parent[step]
        action = draw(st.sampled_from(["replace", "replace", "delete", "null"]))
        if action == "delete":
            del parent[path[-1]]
        else:
            parent[path[-1]] = None if action == "null" else draw(weird_values)
    return data


@examples(200)
@given(data=st.data())
def test_mutated_results_give_metrics_or_one_line(tmp_path, result, data):
    mutated = data.draw(mutations(result))
    path = tmp_path / f"r{next(_counter)}.json"
    path.write_text(json.dumps(mutated))
    out = tmp_path / f"m{next(_counter)}.json"
    status, stdout, err = cli("metrics", path, "--json", out)
    if status == 2:
        assert_one_error_line(status, stdout, err)
        assert str(path) in err and not out.exists()
    else:
        assert status == 0, (status, err)
        assert "epsilon_l1" in strict_json(out.read_text())
        assert all(line.startswith("dexqp: warning: ") for line in err.splitlines()), err
