"""dexqp: grasp synthesis for multi-fingered hands by migrating interaction sites.

Implements the planner of "High-Level Planning for Dextrous Manipulation"
(written for the Utah/MIT hand): interaction sites migrate over the object's
surface, one QP per step, until the task's twelve wrench thresholds are met or
nothing improves. Quick use::

    from dexqp import load_task, plan
    result = plan(load_task("examples/tasks/fig3_2_two_sites.toml"))
    print(result.status, result.deficiency)

The package is layered (docs/architecture.md): :mod:`dexqp.solvers` (the QP
gateway), :mod:`dexqp.geometry` (surfaces), :mod:`dexqp.grasp` (contacts, wrench
set, metrics, forces), :mod:`dexqp.hand` (the manipulator), :mod:`dexqp.planning`
(problem, state, step, planner), :mod:`dexqp.validation` (does a grasp hold? MuJoCo,
optional) and :mod:`dexqp.io` (task files, CLI). The names
below are loaded on first use, so ``import dexqp`` costs little more than numpy.
"""

from __future__ import annotations

import importlib

from dexqp.errors import (  # noqa: F401 (re-exported)
    DexqpError,
    InputError,
    NumericalError,
    SingularJacobian,
    SolverFailure,
    SolverNotFound,
    UnreachableSite,
)
from dexqp.version import __version__  # noqa: F401 (re-exported)

#: public name -> the module that defines it (imported on first access)
_LAZY = {
    "CappedCylinder": "dexqp.geometry.analytic",
    "Ellipsoid": "dexqp.geometry.analytic",
    "InfiniteCylinder": "dexqp.geometry.analytic",
    "Sphere": "dexqp.geometry.analytic",
    "MeshSurface": "dexqp.geometry.mesh",
    "ContactModel": "dexqp.planning.problem",
    "GraspProblem": "dexqp.planning.problem",
    "PlannerSettings": "dexqp.planning.problem",
    "SiteSpec": "dexqp.planning.problem",
    "Task": "dexqp.planning.problem",
    "Planner": "dexqp.planning.planner",
    "plan": "dexqp.planning.planner",
    "PlanResult": "dexqp.planning.result",
    "load_task": "dexqp.io.taskfile",
    "problem_from_table": "dexqp.io.taskfile",
    "load_manipulation": "dexqp.io.motion_file",
    "deficiency": "dexqp.grasp.wrench_set",
    "paper_residual": "dexqp.grasp.residual",
    "support": "dexqp.grasp.wrench_set",
    "internal_forces": "dexqp.grasp.internal_forces",
    "validate": "dexqp.validation",
    "manipulate": "dexqp.manipulation.sequence",
    "Motion": "dexqp.manipulation.motion",
    "MSpaceWeights": "dexqp.manipulation.motion",
    "ManipulationResult": "dexqp.manipulation.result",
}

__all__ = sorted(
    [
        *_LAZY,
        "DexqpError",
        "InputError",
        "NumericalError",
        "SingularJacobian",
        "SolverFailure",
        "SolverNotFound",
        "UnreachableSite",
        "__version__",
    ]
)


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'dexqp' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return __all__
