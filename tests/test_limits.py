"""The limits of dexqp.limits (docs/limits.md): every value is checked once, with one line.

Each case is a defect found by fuzzing (issue 12): a traceback, unbounded work or a
result that could not be written, now one InputError naming the file and the key.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from conftest import ROOT, SPHERE_TASK, cli, strict_json, write_task

from dexqp import limits as L
from dexqp.errors import DexqpError, InputError
from dexqp.geometry.analytic import CappedCylinder, Ellipsoid, InfiniteCylinder, Sphere
from dexqp.planning.problem import ContactModel, Load, PlannerSettings, SiteSpec, Task

LOCAL = SPHERE_TASK + '[planner]\nguidance = "off"\nmax_iterations = 5\n'
HUGE_INT = "1" + "0" * 400


def one_error_line(tmp_path, text, *, command="check", name="task.toml"):
    """Exit 2 and exactly one stderr line (``dexqp: error: FILE: ...``); the line."""
    task = write_task(tmp_path, text, name)
    status, out, err = cli(command, task)
    assert status == 2, (out, err)
    assert err.count("\n") == 1 and err.startswith("dexqp: error: "), err
    assert "Traceback" not in err and "np.float64" not in err
    return err


BAD_VALUES = [
    # (label, edit of the task, key named)
    ("type a list", ('type = "sphere"', 'type = ["sphere"]'), "object.type"),
    ("type a table", ('type = "sphere"', "type = {a = 1}"), "object.type"),
    ("radius 1e300", ("radius = 0.05", "radius = 1e300"), "object.radius"),
    ("radius tiny", ("radius = 0.05", "radius = 1e-300"), "object.radius"),
    ("radius 400 digits", ("radius = 0.05", f"radius = {HUGE_INT}"), "object.radius"),
    ("radius a string", ("radius = 0.05", 'radius = "0.05"'), "object.radius"),
    ("friction huge int", ("friction = 0.5", f"friction = {HUGE_INT}"), "contact.friction"),
    ("cone edges 10^20", ("cone_edges = 4", "cone_edges = 100000000000000000000"), "cone_edges"),
    ("cone edges 1000", ("cone_edges = 4", "cone_edges = 1000"), "contact.cone_edges"),
    ("robustness 1e300", ("robustness = 0.5", "robustness = 1e300"), "task.robustness"),
    ("start 1e300", ("start = [0.05, 0.0, 0.0]", "start = [1e300, 0.0, 0.0]"), "sites[0].start"),
    ("start nested", ("start = [0.05, 0.0, 0.0]", "start = [[0.05], 0.0, 0.0]"), "sites[0]"),
]


@pytest.mark.parametrize("label, edit, key", BAD_VALUES, ids=[b[0] for b in BAD_VALUES])
def test_bad_values_give_one_line(tmp_path, label, edit, key):
    assert edit[0] in LOCAL
    err = one_error_line(tmp_path, LOCAL.replace(*edit, 1))
    assert key in err and "task.toml" in err


UNBOUNDED = [
    ("multistart 1e9", "[planner]", "[planner]\nmultistart = 1000000000", "planner.multistart"),
    ("multistart 400 digits", "[planner]", f"[planner]\nmultistart = {HUGE_INT}", "multistart"),
    ("iterations 1e9", "max_iterations = 5", "max_iterations = 1000000000", "max_iterations"),
    ("candidates 1e6", "[planner]", "[planner]\ncandidates = 1000000", "planner.candidates"),
    ("samples 1e9", "[planner]", "[planner]\nsample_points = 1000000000", "sample_points"),
]


@pytest.mark.parametrize("label, old, new, key", UNBOUNDED, ids=[u[0] for u in UNBOUNDED])
def test_unbounded_work_is_refused_by_check(tmp_path, label, old, new, key):
    err = one_error_line(tmp_path, LOCAL.replace(old, new, 1))
    assert key in err and L.DOC in err


def test_a_load_pyramid_of_a_million_edges_is_refused(tmp_path):
    text = LOCAL + '[load]\nmass = 0.1\ncone = "pyramid"\ncone_edges = 1000000\n'
    assert "load.cone_edges" in one_error_line(tmp_path, text)


def test_deep_nesting_is_one_line_in_toml_and_json(tmp_path):
    deep = "[" * 100_000 + "]" * 100_000
    err = one_error_line(tmp_path, f"x = {deep}\n")
    assert f"at most {L.NESTING_MAX} levels" in err
    err = one_error_line(tmp_path, '{"x": ' + deep + "}", name="task.json")
    assert f"at most {L.NESTING_MAX} levels" in err
    # just past the limit, below Python's recursion limit: the same line
    err = one_error_line(tmp_path, '{"x": ' + "[" * 40 + "]" * 40 + "}", name="task.json")
    assert "levels" in err


def test_duplicate_json_keys_are_named(tmp_path):
    err = one_error_line(tmp_path, '{"name": "a", "name": "b"}', name="task.json")
    assert "task.json: name:" in err and "duplicate" in err


def test_a_binary_task_file_is_named_binary(tmp_path):
    path = tmp_path / "task.toml"
    path.write_bytes(bytes(range(256)))
    status, _, err = cli("check", path)
    assert status == 2 and "binary" in err and err.count("\n") == 1


def test_a_long_name_is_truncated_when_echoed(tmp_path):
    name = "n" * 5_000_000
    task = write_task(tmp_path, LOCAL.replace('name = "t"', f'name = "{name}"'))
    out_json = tmp_path / "r.json"
    status, out, err = cli("solve", task, "--quiet", "--json", out_json)
    assert status in (0, 1), err
    first = out.splitlines()[0]
    assert first.startswith("n" * L.NAME_SHOWN_MAX + "...:") and len(first) < 400
    assert strict_json(out_json.read_text())["task_file"] == str(task)


def test_messages_show_plain_numbers():
    with pytest.raises(InputError) as info:
        SiteSpec("s", np.array([np.float64(1e300), 0.0, 0.0]))
    assert "np.float64" not in str(info.value) and "1e+300" in str(info.value)
    err = InputError("k", "a thing", [np.float64(0.5), np.int64(3)])
    assert str(err) == "k: expected a thing, got [0.5, 3]"


def test_argparse_errors_are_one_line():
    for args in (
        ["solve"],
        ["bogus"],
        ["solve", "t.toml", "--multistart", "x"],
        ["solve", "a\nb", "--zz\nq"],
    ):
        status, out, err = cli(*args)
        assert status == 2 and out == ""
        assert err.count("\n") == 1 and err.startswith("dexqp: error: "), err


@pytest.mark.parametrize(
    "build",
    [
        lambda: Sphere(radius=1e300),
        lambda: Sphere(radius=10**400),
        lambda: Sphere(radius=[0.1]),
        lambda: Sphere(radius="0.1"),
        lambda: Sphere(radius=1e-12),
        lambda: Ellipsoid([1e-300, 1, 1]),
        lambda: Ellipsoid([0.1, 0.1, 0.1], rotation="x"),
        lambda: InfiniteCylinder(0.1, axis=[0, 0, 1e300]),
        lambda: CappedCylinder(0.1, float("nan")),
        lambda: ContactModel(cone_edges=10**6),
        lambda: ContactModel(friction=None),
        lambda: Task(robustness=1e300),
        lambda: Task(positive=[1, 2]),
        lambda: Load(cone="pyramid", cone_edges=10**6),
        lambda: PlannerSettings(multistart=10**9),
        lambda: PlannerSettings(trust_region=1e300),
        lambda: SiteSpec("s", (0, 0, "x")),
    ],
)
def test_the_python_api_raises_only_dexqp_errors(build):
    with pytest.raises(DexqpError):
        build()


def test_limits_are_documented():
    """Every limit constant of dexqp.limits appears in docs/limits.md with its value."""
    doc = (ROOT / "docs" / "limits.md").read_text()
    for name in dir(L):
        value = getattr(L, name)
        if not name.isupper() or name == "DOC":
            continue
        assert f"`{name}`" in doc, name
        if isinstance(value, L.Limit):
            shown = L.fmt(value.hi)
        elif isinstance(value, L.IntLimit):
            shown = str(value.hi)
        elif isinstance(value, float):
            shown = L.fmt(value)
        else:
            shown = str(value)
        assert re.search(rf"`{name}`[^\n]*{re.escape(shown)}", doc), (name, shown)


def test_huge_allowed_values_still_write_finite_json(tmp_path):
    """The largest thresholds and weights the limits allow: the plan's JSON is finite."""
    text = LOCAL.replace("robustness = 0.5", f"robustness = {L.THRESHOLD.hi:g}")
    weights = ", ".join([f"{L.WEIGHT.hi:g}"] * 6)
    task = write_task(tmp_path, text.replace("[task]", f"[task]\nweights_positive = [{weights}]"))
    out = tmp_path / "r.json"
    status, _, err = cli("solve", task, "--json", out)
    assert status in (0, 1), err
    data = strict_json(out.read_text())
    assert data["schema"] == "dexqp.result/1" and "non_finite" not in data
    assert json.dumps(data, allow_nan=False)


def test_a_huge_contact_force_is_refused_by_check(tmp_path):
    """hand.contact_force = 1e300 made the torque checks infinite and the JSON unwritable."""
    text = (ROOT / "examples" / "tasks" / "utah_mit_sphere.toml").read_text()
    assert "contact_force = 1.0" in text
    err = one_error_line(tmp_path, text.replace("contact_force = 1.0", "contact_force = 1e300"))
    assert "hand.contact_force" in err and L.DOC in err


def test_compare_checks_its_outputs_before_planning(tmp_path):
    task = write_task(tmp_path, LOCAL)
    status, out, err = cli("compare", task, "--json", task)
    assert status == 2 and out == "" and "other than the input" in err
    status, out, err = cli("compare", task, "--repeat", "1000000")
    assert status == 2 and out == "" and "--repeat" in err
