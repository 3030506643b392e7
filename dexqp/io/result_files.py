"""Grasp metrics of the sites stored in a file: a result JSON or a task file.

A ``dexqp.result/1`` object (docs/definitions.md, written by ``dexqp solve --json``)
carries everything the metrics need: the ``model`` block (friction ``mu``, cone edges
``k``, torque scale ``rho`` [m], centre of mass ``c`` [m] and, for soft fingers, the
torsional friction ``gamma`` [m]), the ``task`` thresholds and the final ``sites``
(position [m], outward normal, tangents ``(t1, t2)``). A task file gives its start sites,
projected onto the surface.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexqp import limits as L
from dexqp.documents import read_document
from dexqp.errors import InputError, NumericalError
from dexqp.geometry.analytic import ANALYTIC_KINDS, from_description
from dexqp.grasp.contact import Contacts
from dexqp.planning.analysis import contact_metrics, site_metrics
from dexqp.planning.result import SCHEMA

#: keys of a result object that no task file has: a JSON with one of them is a result
RESULT_ONLY_KEYS = frozenset({"status", "converged", "model", "deficiency", "history"})


def _frame_vector(key: str, value, file) -> np.ndarray:
    """A unit 3-vector (a normal or a tangent) of a result's site."""
    v = np.array(L.DIRECTION.vector(key, value, 3))
    norm = float(np.linalg.norm(v))
    if abs(norm - 1.0) > L.FRAME_TOLERANCE:
        raise InputError(key, f"a unit vector (|v| = 1 within {L.fmt(L.FRAME_TOLERANCE)})", v, file)
    return v


def result_contacts(sites, file: str | None = None) -> Contacts:
    """:class:`dexqp.grasp.contact.Contacts` of the ``sites`` list of a result object
    (each with ``position`` [m], a unit outward ``normal`` and ``tangents`` ``[t1, t2]``,
    the three orthonormal within :data:`dexqp.limits.FRAME_TOLERANCE`)."""
    try:
        if not isinstance(sites, list) or not 1 <= len(sites) <= L.SITES_MAX:
            raise InputError("sites", f"a list of 1 to {L.SITES_MAX} sites", sites)
        P, N, T1, T2 = [], [], [], []
        for i, s in enumerate(sites):
            where = f"sites[{i}]"
            if not isinstance(s, dict):
                raise InputError(where, "a site {position, normal, tangents}", s)
            for key in ("position", "normal", "tangents"):
                if key not in s:
                    raise InputError(f"{where}.{key}", "a value", None)
            t = s["tangents"]
            if not isinstance(t, list) or len(t) != 2:
                raise InputError(f"{where}.tangents", "a list [t1, t2] of two 3-vectors", t)
            P.append(L.COORDINATE.vector(f"{where}.position", s["position"], 3))
            frame = [
                _frame_vector(f"{where}.normal", s["normal"], file),
                _frame_vector(f"{where}.tangents[0]", t[0], file),
                _frame_vector(f"{where}.tangents[1]", t[1], file),
            ]
            F = np.stack(frame)
            if np.abs(F @ F.T - np.eye(3)).max() > L.FRAME_TOLERANCE:
                raise InputError(
                    where, "an orthonormal frame (normal, t1, t2)", F.round(6).tolist(), file
                )
            N.append(frame[0])
            T1.append(frame[1])
            T2.append(frame[2])
        return Contacts(np.array(P), np.array(N), np.array(T1), np.array(T2))
    except InputError as exc:
        if file:
            exc.with_file(file)
        raise


@dataclass(frozen=True)
class ResultSites:
    """What the metrics of a ``dexqp.result/1`` object need, checked.

    Attributes:
        contacts: the final sites.
        mu, k, rho [m], center (3,) [m], gamma [m] or None: the ``model`` block.
        task: (t+ (6,), t- (6,)) [N], the ``task`` block.
        surface_notes: with an analytic ``object`` block, the warnings of
            :func:`check_on_surface` (the sites were checked against the object); None
            for a mesh (its file is not read again).
    """

    contacts: Contacts
    mu: float
    k: int
    rho: float
    center: np.ndarray
    gamma: float | None
    task: tuple
    surface_notes: tuple[str, ...] | None = None

    def warnings(self) -> list[str]:
        """Doubts about the sites that the checks could not settle: with an analytic
        object the notes of :func:`check_on_surface`; otherwise (no surface to check
        against) a site farther than :data:`dexqp.limits.SITE_DISTANCE_WARN` rho from
        the centre of mass (with the default torque scale no surface point is farther
        than 1 rho), every site within :data:`dexqp.limits.SITE_CENTRE_WARN` rho of it,
        a normal that points towards it (inward on a convex object)."""
        if self.surface_notes is not None:  # checked against the object itself
            return list(self.surface_notes)
        c, rho = self.center, self.rho
        out = []
        d = np.linalg.norm(self.contacts.positions - c, axis=1)
        for i in np.flatnonzero(d > L.SITE_DISTANCE_WARN * rho):
            out.append(
                f"site {i} is {L.fmt(d[i] / rho)} rho from the centre of mass (more than "
                f"{L.fmt(L.SITE_DISTANCE_WARN)}): is it on the object?"
            )
        if np.all(d < L.SITE_CENTRE_WARN * rho):
            out.append(
                f"every site is within {L.fmt(L.SITE_CENTRE_WARN)} rho of the centre of mass:"
                " are they on the object?"
            )
        inward = np.einsum("ij,ij->i", self.contacts.normals, self.contacts.positions - c)
        for i in np.flatnonzero(inward < 0):
            out.append(f"site {i}'s normal points towards the centre of mass (inward?)")
        return out


def check_on_surface(contacts: Contacts, surface) -> list[str]:
    """Check every site against ``surface`` (an analytic object, rebuilt from the
    result's ``object`` block): its position within
    :data:`dexqp.limits.SITE_SURFACE_TOLERANCE` of the surface's length scale and its
    normal outward (``n . n_surface > 0``), else an :class:`InputError`. Returns a
    warning per normal that is outward but differs from the surface's by more than
    :data:`dexqp.limits.NORMAL_TOLERANCE` (a site on a capped cylinder's rim, where the
    normal jumps, may be written with either piece's normal)."""
    tol = L.SITE_SURFACE_TOLERANCE * surface.length_scale
    notes = []
    for i, (p, n) in enumerate(zip(contacts.positions, contacts.normals)):
        sp = surface.locate(p)
        d = float(np.linalg.norm(sp.position - p))
        if d > tol:
            raise InputError(
                f"sites[{i}].position",
                f"a point on the result's {surface.kind} (within {L.fmt(tol)} m; {L.DOC})",
                f"{L.fmt(d)} m away",
            )
        cos = float(n @ sp.normal)
        if cos <= 0:
            raise InputError(
                f"sites[{i}].normal",
                f"the {surface.kind}'s outward normal {L.fmt_vector(sp.normal)} at the site",
                L.fmt_vector(n),
            )
        if cos < 1.0 - L.NORMAL_TOLERANCE:
            notes.append(
                f"site {i}'s normal {L.fmt_vector(n)} is not the {surface.kind}'s "
                f"{L.fmt_vector(sp.normal)} (an edge of the object?)"
            )
    return notes


def read_result(data: dict, file: str | None = None) -> ResultSites:
    """The checked model, task and sites of a ``dexqp.result/1`` object (one
    :class:`InputError` naming the file and the key otherwise)."""
    try:
        return _read_result(data, file)
    except InputError as exc:
        if file:
            exc.with_file(file)
        raise


def _block(data: dict, key: str) -> dict:
    if key not in data:
        raise InputError(key, f"the result's {key} block", None)
    if not isinstance(data[key], dict):
        raise InputError(key, "a table (JSON object)", type(data[key]).__name__)
    return data[key]


def _read_result(data, file):
    if not isinstance(data, dict) or "schema" not in data:
        raise InputError("schema", f'"{SCHEMA}" (not a dexqp result: no `schema` key)', None, file)
    if data["schema"] != SCHEMA:
        raise InputError(
            "schema", f'"{SCHEMA}" (a file written by dexqp solve --json)', data["schema"], file
        )
    model, task = _block(data, "model"), _block(data, "task")
    surface = None
    obj = data.get("object")
    if isinstance(obj, dict) and not isinstance(obj.get("kind", ""), str):
        raise InputError("object.kind", "a string (the surface's kind)", obj["kind"], file)
    if isinstance(obj, dict) and obj.get("kind") in ANALYTIC_KINDS:
        surface = from_description(obj)
    gamma = model.get("torsional_friction")
    gamma = None if gamma is None else L.TORSIONAL_FRICTION.check("model.torsional_friction", gamma)
    if "sites" not in data:
        raise InputError("sites", "the result's final sites", None)
    contacts = result_contacts(data["sites"], file)
    notes = None if surface is None else check_on_surface(contacts, surface)
    return ResultSites(
        contacts=contacts,
        mu=L.FRICTION.check("model.friction", model.get("friction")),
        k=L.CONE_EDGES.check("model.cone_edges", model.get("cone_edges")),
        rho=L.LENGTH.check("model.torque_scale", model.get("torque_scale")),
        center=np.array(
            L.COORDINATE.vector("model.center_of_mass", model.get("center_of_mass"), 3)
        ),
        gamma=gamma or None,
        surface_notes=None if notes is None else tuple(notes),
        task=(
            L.THRESHOLD_SUM.vector("task.positive", task.get("positive"), 6),
            L.THRESHOLD_SUM.vector("task.negative", task.get("negative"), 6),
        ),
    )


def metrics_of_result_json(data: dict, file: str | None = None):
    """:class:`dexqp.grasp.metrics.GraspMetrics` of the final sites of a ``dexqp.result/1``
    object (its ``model`` block gives mu, k, rho, c and, if present, the torsional
    friction)."""
    r = read_result(data, file)
    return contact_metrics(r.contacts, r.mu, r.k, r.center, r.rho, r.gamma, r.task)


def metrics_of_file(path):
    """Metrics of a result JSON (its final sites) or of a task file (its start sites,
    projected onto the surface), which of the two it was, and the warnings about the
    sites (:meth:`ResultSites.warnings`; none for a task file, whose sites are projected).

    A JSON file with a ``schema`` or any of :data:`RESULT_ONLY_KEYS` is read as a result
    (and must have ``"schema": "dexqp.result/1"``); any other JSON is a task file."""
    from dexqp.io.taskfile import problem_from_table
    from dexqp.planning.starts import project_starts

    path = Path(path)
    data = read_document(path, "result or task file")
    if path.suffix.lower() == ".json" and ("schema" in data or RESULT_ONLY_KEYS & set(data)):
        r = read_result(data, str(path))
        try:
            m = contact_metrics(r.contacts, r.mu, r.k, r.center, r.rho, r.gamma, r.task)
        except NumericalError as exc:  # the same error, naming the file
            raise type(exc)(f"{path}: {exc}") from None
        return m, "final sites of the result", r.warnings()
    problem = problem_from_table(data, path.resolve().parent, str(path))
    return site_metrics(problem, project_starts(problem)), "start sites of the task", []
