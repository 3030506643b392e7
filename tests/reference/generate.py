"""Write the reference results of the examples (tests/reference/*.json).

Every grasp task file in examples/tasks (not the manipulation tasks, with a
``[motion]``) is planned with both step formulations and two
backends; tests/test_reference.py re-plans each and checks that the status, the number
of steps and the final sites (1e-9 m) are unchanged. Regenerate only when a change of
the planner's answers is intended, and say so in the commit:

    python tests/reference/generate.py
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from dexqp import load_task, plan

ROOT = Path(__file__).resolve().parents[2]


def _grasp_task(path: Path) -> bool:
    """A grasp task file; a manipulation task (one with a ``[motion]``, for ``dexqp
    manipulate``) is not among the references: its grasp is a grasp task's with a motion
    added (utah_mit_rotate_sphere_point_contact.toml is utah_mit_sphere.toml's with another
    planner.seed and a passive hold)."""
    from dexqp.documents import read_document

    return "motion" not in read_document(path)


TASKS = [t for t in sorted((ROOT / "examples" / "tasks").glob("*.toml")) if _grasp_task(t)]
FORMULATIONS = ("support", "forces")
SOLVERS = ("clarabel", "daqp")
OUT = Path(__file__).resolve().parent


def case_name(task: Path, formulation: str, solver: str) -> str:
    return f"{task.stem}__{formulation}__{solver}"


def reference_record(task: Path, formulation: str, solver: str) -> dict:
    """Plan one case and keep what the reference test compares."""
    problem = load_task(task)
    # guidance off: the references guard the local migration alone
    settings = replace(problem.settings, formulation=formulation, guidance="off")
    problem = replace(problem, solver=solver, settings=settings)
    result = plan(problem, analyse=False)
    return {
        "task": task.name,
        "formulation": formulation,
        "solver": solver,
        "status": result.status,
        "iterations": result.iterations,
        "objective": result.objective,
        "sites": np.asarray(result.positions()).tolist(),
        "q": None if result.q is None else np.asarray(result.q).tolist(),
    }


def main() -> None:
    for task in TASKS:
        for formulation in FORMULATIONS:
            for solver in SOLVERS:
                rec = reference_record(task, formulation, solver)
                name = case_name(task, formulation, solver)
                (OUT / f"{name}.json").write_text(json.dumps(rec, indent=1) + "\n")
                print(name, rec["status"], rec["iterations"])


if __name__ == "__main__":
    main()
