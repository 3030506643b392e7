"""Shared set-up of the tests: paths, the installed QP backends, the analytic surfaces,
the test hands, and helpers that load an example task or run the command line.

Helpers are imported with ``from conftest import ...``; fixtures are found by pytest.
Nothing here imports Pinocchio at collection time: the hand fixtures build on first use.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dexqp.geometry.analytic import CappedCylinder, Ellipsoid, InfiniteCylinder, Sphere
from dexqp.solvers import available_solvers

ROOT = Path(__file__).resolve().parents[1]  # the repository
EXAMPLES = ROOT / "examples"
TASKS = EXAMPLES / "tasks"  # the example task files
DATA = Path(__file__).resolve().parent / "data"  # the tests' own input files
THREE_FINGER = DATA / "three_finger.toml"  # a second hand's description
THREE_FINGER_URDF = DATA / "three_finger.urdf"
FIG31 = TASKS / "fig3_1_single_site.toml"
FIG32 = TASKS / "fig3_2_two_sites.toml"

# backends that solve the step QPs (ECOS and SCS are conic solvers reached through
# qpsolvers' conversion: kept, with their own tolerances in test_backends)
BACKENDS = available_solvers()

#: a valid sphere task: two sites on a sphere of radius 0.05 m
SPHERE_TASK = """
name = "t"
[object]
type = "sphere"
radius = 0.05
[contact]
friction = 0.5
cone_edges = 4
[task]
robustness = 0.5
[[sites]]
name = "a"
start = [0.05, 0.0, 0.0]
[[sites]]
name = "b"
start = [-0.05, 0.0, 0.0]
"""


def example_task(name: str = "fig3_2_two_sites.toml"):
    """The :class:`dexqp.planning.problem.GraspProblem` of an example task file."""
    from dexqp.io.taskfile import load_task

    return load_task(TASKS / name)


def write_task(tmp_path: Path, text: str, name: str = "task.toml") -> Path:
    """``text`` written to ``tmp_path / name``; returns the path."""
    path = tmp_path / name
    path.write_text(text)
    return path


def run_python(*args, cwd: Path = ROOT, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python ARGS...`` in a fresh interpreter (this one's executable), output captured.

    The checkout under test (ROOT) comes first on PYTHONPATH, so that the subprocess imports
    the same dexqp as the tests, whether or not (and wherever) it is installed."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return subprocess.run(
        [sys.executable, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        env=env,
    )


def run_cli(*args, cwd: Path = ROOT, timeout: float = 300) -> tuple[int, str, str]:
    """``python -m dexqp.io.cli ARGS...`` in a subprocess: (status, stdout, stderr)."""
    proc = run_python("-m", "dexqp.io.cli", *args, cwd=cwd, timeout=timeout)
    return proc.returncode, proc.stdout, proc.stderr


def random_configuration(hand, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
    """A random configuration of ``hand``: palm position ~ N(0, 0.2 m), a random rotation,
    joints uniform in [lower + margin, upper - margin]."""
    return hand.configuration(
        palm_position=rng.normal(scale=0.2, size=3),
        palm_quaternion_xyzw=rng.normal(size=4),
        joints=rng.uniform(hand.lower + margin, hand.upper - margin),
    )


@pytest.fixture(scope="module")
def hand():
    """The Utah/MIT hand shipped with dexqp (one per test module)."""
    from dexqp.hand.model import utah_mit_hand

    return utah_mit_hand()


@pytest.fixture(scope="module")
def three():
    """The three-finger test hand of tests/data (one per test module)."""
    from dexqp.hand.model import load_hand

    return load_hand(THREE_FINGER)


def analytic_surfaces():
    rot = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1
    return {
        "sphere": Sphere(0.05, center=(0.01, -0.02, 0.005)),
        "ellipsoid": Ellipsoid([0.05, 0.035, 0.02], center=(0.0, 0.01, 0.0), rotation=rot),
        "infinite_cylinder": InfiniteCylinder(0.04, center=(0.0, 0.0, 0.01), axis=(1, 1, 0)),
        "cylinder": CappedCylinder(0.03, 0.1, center=(0.0, 0.0, 0.0), axis=(0, 0, 1)),
    }


@pytest.fixture(params=sorted(analytic_surfaces()))
def surface(request):
    return analytic_surfaces()[request.param]


def random_points(surface, m, seed=0):
    """m surface points from projections of random points around the surface."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(m, 3)) * surface.length_scale
    c = getattr(surface, "center", np.zeros(3))
    return [surface.locate(c + xi) for xi in x]


def cli(*args) -> tuple[int, str, str]:
    """``dexqp ARGS...`` in this process (:func:`dexqp.io.cli.main`, faster than
    :func:`run_cli`): (status, stdout, stderr); argparse's SystemExit gives the status."""
    import contextlib
    import io

    from dexqp.io.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main([str(a) for a in args])
        except SystemExit as exc:
            status = exc.code
    return status, out.getvalue(), err.getvalue()


def strict_json(text: str):
    """``json.loads`` that refuses NaN and infinities (which Python's json accepts)."""
    import json

    def refuse(constant):
        raise ValueError(f"not valid JSON: {constant}")

    return json.loads(text, parse_constant=refuse)
