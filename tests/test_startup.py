"""Start-up: which heavy modules a fresh interpreter holds after each way into dexqp.

``import dexqp`` loads only :mod:`dexqp.errors`; loading and planning a task without a
hand, a mesh or a plot loads neither Pinocchio, cvxpy nor matplotlib. Each case runs in
a fresh interpreter and reports ``sys.modules``: deterministic, no timing (the times are
in benchmarks/bench_import.py and benchmarks/RESULTS.md). The last cases are the
controls: the same probe sees each heavy module once it is used.
"""

from __future__ import annotations

import json

import pytest
from conftest import ROOT, SPHERE_TASK, TASKS, run_python, write_task

HEAVY = ("pinocchio", "cvxpy", "matplotlib", "trimesh", "scipy", "qpsolvers", "numpy")

PROBE = """
import json, sys
{code}
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in {heavy} or
                        m.startswith("dexqp"))))
"""


def modules_after(code: str) -> set[str]:
    """The dexqp modules and the top-level heavy packages loaded after running ``code``
    in a fresh interpreter started in the repository (so it imports this checkout)."""
    proc = run_python("-c", PROBE.format(code=code, heavy=set(HEAVY)), cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    loaded = set(json.loads(proc.stdout.strip().splitlines()[-1]))
    return {m for m in loaded if m.startswith("dexqp")} | {m.split(".")[0] for m in loaded}


@pytest.fixture
def sphere_task(tmp_path):
    return write_task(tmp_path, SPHERE_TASK)


def test_import_dexqp_loads_only_the_errors_and_the_version():
    loaded = modules_after("import dexqp")
    assert loaded == {"dexqp", "dexqp.errors", "dexqp.version"}


def test_the_quick_use_names_load_no_pinocchio_cvxpy_or_matplotlib(sphere_task):
    loaded = modules_after(
        f"from dexqp import load_task, plan\nproblem = load_task({str(sphere_task)!r})",
    )
    assert {"dexqp.io.taskfile", "dexqp.planning.planner"} <= loaded
    assert not loaded & {"pinocchio", "cvxpy", "matplotlib", "trimesh"}


def test_planning_a_sphere_task_loads_no_pinocchio_cvxpy_or_matplotlib(sphere_task):
    loaded = modules_after(
        "from dexqp import load_task, plan\n"
        f"result = plan(load_task({str(sphere_task)!r}))\n"
        "assert result.iterations >= 1, result.message",
    )
    assert {"dexqp.planning.step", "dexqp.grasp.metrics", "qpsolvers"} <= loaded
    assert not loaded & {"pinocchio", "cvxpy", "matplotlib", "trimesh"}


def test_dexqp_check_of_a_sphere_task_loads_no_pinocchio_cvxpy_or_matplotlib(
    sphere_task,
):
    loaded = modules_after(
        f"from dexqp.io.cli import main\nassert main(['check', {str(sphere_task)!r}]) == 0",
    )
    assert "dexqp.planning.starts" in loaded
    assert not loaded & {"pinocchio", "cvxpy", "matplotlib", "trimesh"}


def test_importing_the_hand_and_planning_layers_loads_no_pinocchio():
    loaded = modules_after("import dexqp.hand.model, dexqp.hand.setup, dexqp.planning.planner")
    assert "dexqp.hand.setup" in loaded and "pinocchio" not in loaded


# ------------------------------------------------------------------ controls


def test_a_hand_task_loads_pinocchio():
    task = TASKS / "utah_mit_sphere.toml"
    loaded = modules_after(f"from dexqp import load_task\nload_task({str(task)!r})")
    assert "pinocchio" in loaded and "cvxpy" not in loaded


def test_a_cvxpy_route_loads_cvxpy():
    pytest.importorskip("cvxpy")
    loaded = modules_after("from dexqp.solvers import check_solver\ncheck_solver('cvxpy-clarabel')")
    assert "cvxpy" in loaded and "pinocchio" not in loaded


def test_a_plot_loads_matplotlib():
    pytest.importorskip("matplotlib")
    loaded = modules_after("from dexqp.io.plotting import require_matplotlib\nrequire_matplotlib()")
    assert "matplotlib" in loaded and "pinocchio" not in loaded
