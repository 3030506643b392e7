"""``dexqp metrics`` of a result file believes nothing (dexqp.io.result_files)."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from conftest import SPHERE_TASK, cli, strict_json, write_task

LOCAL = SPHERE_TASK + '[planner]\nguidance = "off"\nmax_iterations = 5\n'


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    """A result JSON of the sphere task (radius 0.05 m), as dexqp solve writes it."""
    folder = tmp_path_factory.mktemp("result")
    task = write_task(folder, LOCAL)
    status, _, err = cli("solve", task, "--json", folder / "r.json")
    assert status in (0, 1), err
    return json.loads((folder / "r.json").read_text())


def metrics_of(tmp_path, data, raw: bytes | None = None):
    path = tmp_path / "r.json"
    if raw is None:
        path.write_text(json.dumps(data))
    else:
        path.write_bytes(raw)
    out = tmp_path / "m.json"
    status, stdout, err = cli("metrics", path, "--json", out)
    return status, err, (strict_json(out.read_text()) if out.exists() else None)


def edited(data, edit):
    d = copy.deepcopy(data)
    edit(d)
    return d


def _frame(n):
    """(n, t1, t2) lists: an orthonormal frame with normal n."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    t1 = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    return n.tolist(), [t1.tolist(), np.cross(n, t1).tolist()]


def set_site(d, i, position=None, normal=None):
    s = d["sites"][i]
    if position is not None:
        s["position"] = position
    if normal is not None:
        s["normal"], s["tangents"] = _frame(normal)


BAD = [
    ("10x off", lambda d: set_site(d, 0, position=[0.5, 0.0, 0.0]), "sites[0].position"),
    ("1 km away", lambda d: set_site(d, 0, position=[1000.0, 0.0, 0.0]), "sites[0].position"),
    ("at the centre", lambda d: [set_site(d, i, position=[0.0] * 3) for i in (0, 1)], "sites[0]"),
    ("inward", lambda d: set_site(d, 0, normal=[-1.0, 0.0, 0.0]), "sites[0].normal"),
    ("zero normal", lambda d: d["sites"][0].update(normal=[0.0, 0.0, 0.0]), "sites[0].normal"),
    ("not unit", lambda d: d["sites"][0].update(normal=[2.0, 0.0, 0.0]), "sites[0].normal"),
    ("fractional k", lambda d: d["model"].update(cone_edges=4.5), "model.cone_edges"),
    ("huge k", lambda d: d["model"].update(cone_edges=10**9), "model.cone_edges"),
    ("com of 2", lambda d: d["model"].update(center_of_mass=[0.0, 0.0]), "center_of_mass"),
    ("a string", lambda d: d["model"].update(friction="0.5"), "model.friction"),
    ("task a string", lambda d: d["task"].update(positive="x"), "task.positive"),
    ("sites a dict", lambda d: d.update(sites={"a": 1}), "sites"),
    ("no schema", lambda d: d.pop("schema"), "no `schema` key"),
    ("wrong schema", lambda d: d.update(schema="dexqp.result/0"), "schema"),
    ("no model", lambda d: d.pop("model"), "model"),
    ("kind a list", lambda d: d["object"].update(kind=["sphere"]), "object.kind"),
]


@pytest.mark.parametrize("label, edit, key", BAD, ids=[b[0] for b in BAD])
def test_bad_results_exit_2_naming_the_file_and_key(tmp_path, result, label, edit, key):
    status, err, out = metrics_of(tmp_path, edited(result, edit))
    assert status == 2 and out is None
    assert err.count("\n") == 1 and err.startswith(f"dexqp: error: {tmp_path / 'r.json'}: ")
    assert key in err, err
    assert "no file was written" in err


def test_a_binary_result_is_named_binary(tmp_path):
    status, err, _ = metrics_of(tmp_path, None, raw=b"\x89PNG\r\n\x1a\n\x00\x00")
    assert status == 2 and "binary" in err and "r.json" in err


def test_a_nested_result_is_one_line(tmp_path):
    status, err, _ = metrics_of(
        tmp_path, None, raw=b'{"schema": ' + b"[" * 50000 + b"]" * 50000 + b"}"
    )
    assert status == 2 and "levels" in err and err.count("\n") == 1


def test_the_valid_result_has_no_warning(tmp_path, result):
    status, err, out = metrics_of(tmp_path, result)
    assert status == 0 and err == "" and "warnings" not in out


def test_a_mesh_result_cannot_be_checked_on_its_surface_and_warns(tmp_path, result):
    """Without an analytic object (a mesh's file is not read again) the doubts are
    warnings, printed and written into the output."""

    def to_mesh(d):
        d["object"] = {"kind": "mesh", "file": "gone.stl"}
        set_site(d, 0, position=[0.5, 0.0, 0.0], normal=[-1.0, 0.0, 0.0])

    status, err, out = metrics_of(tmp_path, edited(result, to_mesh))
    assert status == 0
    assert "rho from the centre of mass" in err and "towards the centre" in err
    assert len(out["warnings"]) == 2
    assert all(line.startswith("dexqp: warning: ") for line in err.splitlines())
