"""Task files and the command line: the JSON contract, exit statuses and bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import FIG31, FIG32, ROOT, SPHERE_TASK, run_cli, write_task

from dexqp.errors import InputError
from dexqp.io.cli import main
from dexqp.io.taskfile import load_task, read_table

GOOD = SPHERE_TASK  # the valid task that each bad case edits


def test_solve_fig3_2_json_contract(tmp_path):
    out = tmp_path / "r.json"
    status, stdout, stderr = run_cli("solve", FIG32, "--json", out)
    assert status == 0, stderr
    r = json.loads(out.read_text())
    for key in (
        "schema",
        "status",
        "converged",
        "iterations",
        "solver",
        "model",
        "task",
        "deficiency",
        "objective",
        "manipulability_error",
        "sites",
        "hand",
        "forces",
        "metrics",
        "history",
        "timing",
    ):
        assert key in r
    assert r["schema"] == "dexqp.result/1" and r["status"] == "converged" and r["converged"]
    assert max(r["deficiency"]["positive"] + r["deficiency"]["negative"]) <= 1e-6
    assert r["task"]["positive"] == [0.5] * 6 and r["task"]["negative"] == [0.5] * 6
    assert set(r["model"]) >= {"friction", "cone_edges", "torque_scale", "center_of_mass"}
    assert r["model"]["torque_scale"] == 0.05
    assert [s["name"] for s in r["sites"]] == ["fixed", "migrating"]
    assert r["sites"][0]["fixed"] is True
    assert r["history"][0]["iteration"] == 0
    assert len(r["history"][0]["sites"]) == 2
    assert set(r["timing"]) >= {"total_s", "qp_solve_s", "qp_build_s"}
    # objective is the weighted sum of squared deficiencies (weights 1)
    d = np.array(r["deficiency"]["positive"] + r["deficiency"]["negative"])
    assert r["objective"] == pytest.approx(float(d @ d), abs=1e-15)
    assert "converged" in stdout and "Fy" in stdout


def test_solve_fig3_1_exits_1_naming_deficient_dof(tmp_path):
    out = tmp_path / "r.json"
    status, stdout, _ = run_cli("solve", FIG31, "--json", out)
    assert status == 1
    r = json.loads(out.read_text())
    assert r["status"] == "stalled" and not r["converged"]
    assert r["deficiency"]["negative"][1] == 0.0
    assert "Fy+" in stdout


def test_check_summarises_without_solving():
    status, stdout, _ = run_cli("check", FIG32)
    assert status == 0
    assert "valid" in stdout and "torque scale 0.05" in stdout


BAD = [
    ("unknown top key", GOOD + "\ncolour = 1\n", "colour"),
    (
        "unknown object key",
        GOOD.replace("radius = 0.05", "radius = 0.05\nradus = 1"),
        "object.radus",
    ),
    ("wrong type", GOOD.replace("radius = 0.05", 'radius = "big"'), "object.radius"),
    ("nan", GOOD.replace("robustness = 0.5", "robustness = nan"), "task.robustness"),
    ("inf", GOOD.replace("radius = 0.05", "radius = inf"), "object.radius"),
    (
        "negative threshold",
        GOOD.replace("robustness = 0.5", "robustness = -0.5"),
        "task.robustness",
    ),
    (
        "negative task term",
        GOOD.replace("robustness = 0.5", "robustness = 0.5\nnegative = [0,-1,0,0,0,0]"),
        "task.negative[1]",
    ),
    (
        "short vector",
        GOOD.replace("robustness = 0.5", "robustness = 0.5\npositive = [0, 1]"),
        "task.positive",
    ),
    ("mu zero", GOOD.replace("friction = 0.5", "friction = 0.0"), "contact.friction"),
    ("mu negative", GOOD.replace("friction = 0.5", "friction = -0.2"), "contact.friction"),
    ("k < 3", GOOD.replace("cone_edges = 4", "cone_edges = 2"), "contact.cone_edges"),
    ("k float", GOOD.replace("cone_edges = 4", "cone_edges = 4.5"), "contact.cone_edges"),
    (
        "missing mesh",
        GOOD.replace('type = "sphere"\nradius = 0.05', 'type = "mesh"\nfile = "nothere.stl"'),
        "object.file",
    ),
    (
        "far start",
        GOOD.replace("start = [0.05, 0.0, 0.0]", "start = [1.0, 0.0, 0.0]"),
        "sites[0].start",
    ),
    (
        "start not a list",
        GOOD.replace("start = [0.05, 0.0, 0.0]", 'start = "here"'),
        "sites[0].start",
    ),
    ("duplicate names", GOOD.replace('name = "b"', 'name = "a"'), "sites.name"),
    ("unknown type", GOOD.replace('type = "sphere"', 'type = "torus"'), "object.type"),
    ("missing radius", GOOD.replace("radius = 0.05", ""), "object.radius"),
    (
        "unknown solver",
        GOOD + '\nsolver = "nosuch"\n'.replace("\nsolver", "solver"),
        "solver",
    ),
    ("bad planner key", GOOD + "\n[planner]\nmax_iter = 3\n", "planner.max_iter"),
    (
        "bad planner value",
        GOOD + "\n[planner]\nmax_iterations = 0\n",
        "planner.max_iterations",
    ),
    (
        "bad formulation",
        GOOD + '\n[planner]\nformulation = "magic"\n',
        "planner.formulation",
    ),
    ("bad toml", GOOD + "\n[[sites]\n", ""),
    (
        "fixed not bool",
        GOOD.replace('name = "b"', 'name = "b"\nfixed = 1'),
        "sites[1].fixed",
    ),
]


@pytest.mark.parametrize("label,text,key", BAD, ids=[b[0] for b in BAD])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, label, text, key):
    if label == "unknown solver":
        text = 'solver = "nosuch"\n' + GOOD
    path = write_task(tmp_path, text)
    status = main(["solve", str(path)])
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0]
    assert "expected" in lines[0]
    if key:
        assert key in lines[0]
    assert "Traceback" not in err


# ---------------------------------------------------------------- pure loading
# Reading a task file builds the model; the backends and the start points are checked
# when planning starts (dexqp.planning.starts.prepare), by `dexqp check` and `dexqp solve`.

FAR_START = GOOD.replace("start = [0.05, 0.0, 0.0]", "start = [1.0, 0.0, 0.0]")
NO_SOLVER = 'solver = "nosuch"\n' + GOOD
NO_FALLBACK = GOOD + '\n[planner]\nfallback_solver = "nosuch"\n'
DEFERRED = [
    ("far start", FAR_START, "sites[0].start"),
    ("unknown solver", NO_SOLVER, "solver"),
    ("unknown fallback", NO_FALLBACK, "planner.fallback_solver"),
]


@pytest.mark.parametrize("label,text,key", DEFERRED, ids=[d[0] for d in DEFERRED])
def test_loading_builds_the_model_and_planning_checks_it(tmp_path, label, text, key):
    from dexqp.planning.starts import prepare

    path = write_task(tmp_path, text)
    problem = load_task(path)  # pure: no projection, no backend look-up
    assert problem.source == str(path)
    if label == "far start":
        assert problem.sites[0].start == (1.0, 0.0, 0.0)
    with pytest.raises(InputError) as exc:
        prepare(problem)
    assert exc.value.key == key and exc.value.file == str(path)
    assert str(exc.value).startswith(f"{path}: {key}: expected")


@pytest.mark.parametrize("command", ["check", "solve"])
@pytest.mark.parametrize("label,text,key", DEFERRED, ids=[d[0] for d in DEFERRED])
def test_deferred_checks_exit_2_with_one_line(tmp_path, capsys, command, label, text, key):
    path = write_task(tmp_path, text)
    assert main([command, str(path)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and captured.out == ""
    assert lines[0].startswith(f"dexqp: error: {path}: {key}: expected")
    if "solver" in key:
        assert "'nosuch'" in lines[0] and "clarabel" in lines[0]


def test_prepare_projects_the_starts_onto_the_sphere(tmp_path):
    """Sphere of radius r at the origin: the closest point of x is r x / |x|."""
    from dexqp.planning.starts import prepare

    text = GOOD.replace("start = [0.05, 0.0, 0.0]", "start = [0.03, 0.04, 0.0]")
    text = text.replace("start = [-0.05, 0.0, 0.0]", "start = [0.0, 0.0, -0.07]")
    problem = load_task(write_task(tmp_path, text))
    points = prepare(problem)
    for spec, sp in zip(problem.sites, points):
        x = np.asarray(spec.start)
        np.testing.assert_allclose(sp.position, 0.05 * x / np.linalg.norm(x), atol=1e-12)
        np.testing.assert_allclose(sp.normal, x / np.linalg.norm(x), atol=1e-12)


def test_extra_starts_lie_on_the_surface_and_follow_the_seed(tmp_path):
    from dexqp.planning.starts import extra_starts

    path = write_task(tmp_path, GOOD.replace('name = "b"', 'name = "b"\nfixed = true'))
    problem = load_task(path)
    sets = extra_starts(problem, 3, seed=7)
    assert len(sets) == 3
    for starts in sets:
        assert np.linalg.norm(starts[0]) == pytest.approx(0.05, abs=1e-12)  # free: projected
        np.testing.assert_array_equal(starts[1], problem.sites[1].start)  # fixed: kept
    again, other = extra_starts(problem, 3, seed=7), extra_starts(problem, 3, seed=8)
    np.testing.assert_array_equal(np.array(sets), np.array(again))
    assert not np.allclose(np.array(sets)[:, 0], np.array(other)[:, 0])


def test_bad_input_subprocess_has_no_traceback(tmp_path):
    path = write_task(tmp_path, GOOD.replace("friction = 0.5", "friction = 0"))
    status, out, err = run_cli("solve", path)
    assert status == 2
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "contact.friction" in err


def test_json_task_file_and_relative_mesh(tmp_path):
    import trimesh

    sub = tmp_path / "meshes"
    sub.mkdir()
    trimesh.creation.icosphere(subdivisions=3, radius=0.05).export(sub / "ball.stl")
    data = {
        "object": {"type": "mesh", "file": "meshes/ball.stl"},
        "task": {"robustness": 0.3},
        "sites": [{"name": "a", "start": [0.05, 0, 0]}, {"name": "b", "start": [-0.05, 0, 0]}],
    }
    path = write_task(tmp_path, json.dumps(data), "task.json")
    problem = load_task(path)
    assert problem.surface.kind == "mesh"
    assert problem.rho == pytest.approx(0.05, rel=1e-6)


def test_bad_json(tmp_path):
    path = write_task(tmp_path, "{not json", "task.json")
    with pytest.raises(InputError) as exc:
        read_table(path)
    assert "valid JSON" in str(exc.value)


def test_unknown_cli_solver_lists_available(capsys):
    status = main(["solve", str(FIG32), "--solver", "nosuch"])
    err = capsys.readouterr().err
    assert status == 2 and "clarabel" in err


def test_missing_task_file(capsys):
    assert main(["solve", "no/such/file.toml"]) == 2
    assert "no/such/file.toml" in capsys.readouterr().err


def test_plot_writes_png(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "p.png"
    status = main(["solve", str(FIG32), "--plot", str(out), "--quiet"])
    assert status == 0
    assert out.stat().st_size > 1000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_console_script_installed():
    exe = Path(sys.executable).parent / "dexqp"
    if not exe.exists():
        pytest.skip("console script not on this interpreter's bin directory")
    proc = subprocess.run(
        [str(exe), "--version"], capture_output=True, text=True, env=dict(os.environ), timeout=60
    )
    assert proc.returncode == 0 and "dexqp" in proc.stdout


def test_readme_python_example_runs_as_written():
    """The README's first Python block, executed as it stands."""
    text = (ROOT / "README.md").read_text()
    block = text.split("```python\n", 1)[1].split("```", 1)[0]
    namespace: dict = {}
    exec(compile(block, "README.md", "exec"), namespace)  # noqa: S102
    result = namespace["result"]
    assert result.converged and result.metrics.force_closure


def test_solve_summary_states_the_epsilon_target_and_a_computed_centre_of_mass(tmp_path, capsys):
    """Four sites on the example egg mesh, no centre of mass given: the summary says which
    epsilon the task asked ("auto": 0.1), the value reached, and that c was computed."""
    task = tmp_path / "egg.toml"
    sites = "".join(
        f'[[sites]]\nname = "s{i}"\nstart = {list(p)}\n'
        for i, p in enumerate([(0.05, 0, 0), (-0.05, 0, 0), (0, 0.05, 0), (0, -0.05, 0.02)])
    )
    egg = (ROOT / "examples" / "meshes" / "egg.stl").as_posix()
    task.write_text(
        f'[object]\ntype = "mesh"\nfile = "{egg}"\n[planner]\nmax_start_distance = 3.0\n' + sites
    )
    status = main(["solve", str(task), "--json", str(tmp_path / "r.json")])
    out = capsys.readouterr().out
    data = json.loads((tmp_path / "r.json").read_text())
    eps = data["epsilon"]
    assert eps["target"] == 0.1 and data["task"]["min_epsilon"] == 0.1
    line = next(ln for ln in out.splitlines() if "epsilon L1 target" in ln)
    assert f"e = {eps['value']:.4g}" in line
    assert ("met" in line) == (status == 0)
    assert "centre of mass: computed from the closed mesh" in out
