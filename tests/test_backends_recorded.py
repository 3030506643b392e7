"""The same answer wherever dexqp is installed: a fixed IK backend default, the backends
that ran recorded in the result JSON, a missing ik_solver reported by ``dexqp check``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SPHERE_TASK, TASKS, run_cli, run_python, write_task

from dexqp import load_task, plan
from dexqp.hand.ik import DEFAULT_IK_SOLVER
from dexqp.solvers import available_solvers

#: a fresh interpreter in which daqp cannot be imported (qpsolvers then lists no daqp)
NO_DAQP = (
    "import sys\n"
    "class Block:\n"
    "    def find_spec(self, name, *a):\n"
    "        if name.split('.')[0] == 'daqp':\n"
    "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
    "sys.meta_path.insert(0, Block())\n"
)


def test_ik_default_is_a_core_backend_whatever_is_installed(monkeypatch):
    assert DEFAULT_IK_SOLVER == "clarabel"  # a core dependency (pyproject.toml)
    default = load_task(TASKS / "utah_mit_sphere.toml").hand.ik_solver
    import dexqp.solvers as solvers

    monkeypatch.setattr(solvers, "available_solvers", lambda: ["clarabel", "osqp"])
    without = load_task(TASKS / "utah_mit_sphere.toml").hand.ik_solver
    assert default == without == DEFAULT_IK_SOLVER


def test_the_same_sites_with_and_without_daqp_installed(tmp_path):
    task = TASKS / "utah_mit_sphere.toml"
    here = plan(load_task(task), analyse=False)
    code = NO_DAQP + (
        "import json\n"
        "from dexqp import load_task, plan\n"
        "from dexqp.solvers import available_solvers\n"
        "assert 'daqp' not in available_solvers()\n"
        f"r = plan(load_task({str(task)!r}), analyse=False)\n"
        "print(json.dumps([r.status, r.positions().tolist(), r.q.tolist()]))\n"
    )
    proc = run_python("-c", code, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    status, sites, q = json.loads(proc.stdout.strip().splitlines()[-1])
    assert status == here.status
    np.testing.assert_allclose(sites, here.positions(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(q, here.q, rtol=0, atol=1e-12)


def test_result_json_records_every_backend_that_ran(tmp_path):
    problem = load_task(TASKS / "utah_mit_sphere.toml")
    data = plan(problem).to_json()
    assert data["backends"]["step"] == [problem.solver]
    assert data["backends"]["ik"] == [DEFAULT_IK_SOLVER]
    forces = data["forces"]
    assert data["backends"]["forces"] == (None if forces is None else forces["method"])
    json.dumps(data, allow_nan=False)
    plain = plan(load_task(write_task(tmp_path, SPHERE_TASK))).to_json()
    assert plain["backends"] == {"step": ["clarabel"], "ik": [], "forces": None}


@pytest.mark.skipif("daqp" not in available_solvers(), reason="daqp is not installed")
def test_a_named_ik_backend_is_the_one_recorded():
    from dataclasses import replace

    problem = load_task(TASKS / "utah_mit_sphere.toml")
    problem = replace(problem, hand=replace(problem.hand, ik_solver="daqp"))
    assert plan(problem, analyse=False).backends["ik"] == ["daqp"]


def test_check_names_hand_ik_solver_for_a_backend_not_installed(tmp_path):
    text = (TASKS / "utah_mit_sphere.toml").read_text()
    task = tmp_path / "t.toml"
    task.write_text(text.replace("[hand]\n", '[hand]\nik_solver = "daqp"\n', 1))
    code = NO_DAQP + (
        f"import sys\nfrom dexqp.io.cli import main\nsys.exit(main(['check', {str(task)!r}]))\n"
    )
    proc = run_python("-c", code, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1
    assert proc.stderr.startswith(f"dexqp: error: {task}: hand.ik_solver: expected")
    assert "'daqp'" in proc.stderr
    status, out, err = run_cli("check", task)  # where daqp is installed: valid
    assert status == (0 if "daqp" in available_solvers() else 2), err
