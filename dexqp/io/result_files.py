"""Grasp metrics of the sites stored in a file: a result JSON or a task file.

A ``dexqp.result/1`` object (docs/definitions.md, written by ``dexqp solve --json``)
carries everything the metrics need: the ``model`` block (friction ``mu``, cone edges
``k``, torque scale ``rho`` [m], centre of mass ``c`` [m] and, for soft fingers, the
torsional friction ``gamma`` [m]), the ``task`` thresholds and the final ``sites``
(position [m], outward normal, tangents ``(t1, t2)``). A task file gives its start sites,
projected onto the surface.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dexqp.errors import InputError
from dexqp.grasp.contact import Contacts
from dexqp.planning.analysis import contact_metrics, site_metrics
from dexqp.planning.result import SCHEMA


def result_contacts(sites, file: str | None = None) -> Contacts:
    """:class:`dexqp.grasp.contact.Contacts` of the ``sites`` list of a result object
    (each with ``position``, ``normal`` and ``tangents`` ``[t1, t2]``)."""
    try:
        P = np.array([s["position"] for s in sites], dtype=float)
        N = np.array([s["normal"] for s in sites], dtype=float)
        T1 = np.array([s["tangents"][0] for s in sites], dtype=float)
        T2 = np.array([s["tangents"][1] for s in sites], dtype=float)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(
            "sites", f"sites with position, normal and tangents ({exc})", file=file
        ) from None
    try:
        return Contacts(P, N, T1, T2)
    except InputError as exc:
        if file:
            exc.with_file(file)
        raise


def metrics_of_result_json(data: dict, file: str | None = None):
    """:class:`dexqp.grasp.metrics.GraspMetrics` of the final sites of a ``dexqp.result/1``
    object (its ``model`` block gives mu, k, rho, c and, if present, the torsional
    friction)."""
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise InputError(
            "schema",
            f'"{SCHEMA}" (a file written by dexqp solve --json)',
            None if not isinstance(data, dict) else data.get("schema"),
            file,
        )
    try:
        model = data["model"]
        mu, k = float(model["friction"]), int(model["cone_edges"])
        rho, c = float(model["torque_scale"]), np.asarray(model["center_of_mass"], float)
        gamma = model.get("torsional_friction") or None
        task = (data["task"]["positive"], data["task"]["negative"])
        sites = data["sites"]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(
            "sites", f"the result's model, task and sites blocks ({exc})", file=file
        ) from None
    return contact_metrics(result_contacts(sites, file), mu, k, c, rho, gamma, task)


def metrics_of_file(path):
    """Metrics of a result JSON (its final sites) or of a task file (its start sites,
    projected onto the surface), and which of the two it was."""
    from dexqp.io.taskfile import load_task
    from dexqp.planning.starts import project_starts

    path = Path(path)
    if path.suffix.lower() == ".json" and path.is_file():
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(
                "", f"valid JSON ({exc.msg} at line {exc.lineno})", file=str(path)
            ) from None
        if isinstance(data, dict) and "schema" in data:
            return metrics_of_result_json(data, str(path)), "final sites of the result"
    problem = load_task(path)
    return site_metrics(problem, project_starts(problem)), "start sites of the task"
