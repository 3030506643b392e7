"""Reading a manipulation JSON (``dexqp.manipulation/1``, docs/definitions.md) back:
every key checked, then the :class:`~dexqp.manipulation.result.ManipulationResult`
rebuilt (:func:`result_from_dict`), so that ``result_from_dict(r.to_dict()).to_dict()
== r.to_dict()``.

The checks (one-line :class:`InputError` naming the file and the key): the schema; the
status one of ``reached``, ``relax_task``, ``max_events`` (``relax`` a line with
``relax_task``); every event's ``index`` its position, ``rule`` 2 exactly for a
``move``, a ``finger`` for ``lift``, ``relocate`` and ``place``, ``state`` an index of
``states``; every state's ``index`` its position, ``progress`` in [0, 1], a unit
quaternion (w >= 0), unit contact normals with unit tangents orthogonal to them (to
1e-6), joint angles by name, and ``m_space`` coordinates in [0, 1].
"""

from __future__ import annotations

import os
from dataclasses import fields

import numpy as np

from dexqp import limits as L
from dexqp.errors import InputError
from dexqp.manipulation.motion import Motion, MSpaceWeights
from dexqp.manipulation.result import (
    GOAL_FIELDS,
    KINDS,
    SCHEMA,
    STATUSES,
    ContactState,
    ManipulationEvent,
    ManipulationResult,
    ManipulationState,
    MSpacePoint,
    ObjectPose,
)

#: how far from 1 a unit vector's norm may be, and from 0 a normal . tangent
UNIT_TOLERANCE = 1e-6
#: the events that name a finger
FINGER_KINDS = ("lift", "relocate", "place")
#: the Motion's fields under ``settings`` (steps, envelope, tolerances)
SETTINGS = tuple(f.name for f in fields(Motion) if f.name not in GOAL_FIELDS)
#: settings a file written before them may lack (their Motion default then)
OPTIONAL_SETTINGS = (
    "clearance",
    "lift_hold",
    "grasp_candidates",
    "grasp_lookahead",
    "grasp_velocities",
)


def _table(data, key: str) -> dict:
    if not isinstance(data, dict):
        raise InputError(key, "a JSON object", type(data).__name__)
    return data


def _get(data: dict, name: str, where: str):
    key = f"{where}.{name}" if where else name
    if name not in data:
        raise InputError(key, "a value (missing)", None)
    return data[name], key


def _number(data, name, where, limit=L.NUMBER) -> float:
    value, key = _get(data, name, where)
    return limit.check(key, value)


def _vector(data, name, where, n, limit=L.NUMBER) -> np.ndarray:
    value, key = _get(data, name, where)
    return np.array(limit.vector(key, value, n))


def _unit(v: np.ndarray, key: str) -> np.ndarray:
    if abs(float(np.linalg.norm(v)) - 1.0) > UNIT_TOLERANCE:
        raise InputError(key, f"a unit vector (norm within {UNIT_TOLERANCE:g} of 1)", v)
    return v


def _string(data, name, where, optional=False):
    value, key = _get(data, name, where)
    if value is None and optional:
        return None
    if not isinstance(value, str):
        raise InputError(key, "a string" + (" or null" if optional else ""), value)
    return value


def _mapping(data, name, where) -> dict:
    value, key = _get(data, name, where)
    if not isinstance(value, dict):
        raise InputError(key, "a JSON object of name: value", value)
    return value


def _pose(data, where: str) -> tuple[np.ndarray, np.ndarray]:
    _table(data, where)
    p = _vector(data, "position", where, 3, L.COORDINATE)
    q = _unit(_vector(data, "quaternion_xyzw", where, 4), f"{where}.quaternion_xyzw")
    return p, q


def _contact(data, where: str) -> ContactState:
    _table(data, where)
    n = _unit(_vector(data, "normal", where, 3), f"{where}.normal")
    raw, key = _get(data, "tangents", where)
    if not isinstance(raw, list) or len(raw) != 2:
        raise InputError(key, "two tangents [[3 numbers], [3 numbers]]", raw)
    t = np.array([L.NUMBER.vector(f"{key}[{i}]", v, 3) for i, v in enumerate(raw)])
    for i in range(2):
        _unit(t[i], f"{key}[{i}]")
        if abs(float(t[i] @ n)) > UNIT_TOLERANCE:
            raise InputError(f"{key}[{i}]", "a tangent orthogonal to the normal", t[i])
    return ContactState(
        site=_string(data, "site", where),
        position=_vector(data, "position", where, 3, L.COORDINATE),
        normal=n,
        tangents=t,
    )


def _state(data, i: int) -> ManipulationState:
    where = f"states[{i}]"
    _table(data, where)
    index = _number(data, "index", where)
    if index != i:
        raise InputError(f"{where}.index", f"its position in states ({i})", index)
    obj = ObjectPose(*_pose(_get(data, "object", where)[0], f"{where}.object"))
    raw, key = _get(data, "contacts", where)
    if not isinstance(raw, list):
        raise InputError(key, "a list of contacts", raw)
    contacts = tuple(_contact(c, f"{key}[{j}]") for j, c in enumerate(raw))
    hand = _table(_get(data, "hand", where)[0], f"{where}.hand")
    q = {
        k: L.NUMBER.check(f"{where}.hand.q.{k}", v)
        for k, v in _mapping(hand, "q", f"{where}.hand").items()
    }
    palm_p, palm_q = _pose(_get(hand, "palm", f"{where}.hand")[0], f"{where}.hand.palm")
    tips = {
        k: np.array(L.COORDINATE.vector(f"{where}.hand.fingertips.{k}", v, 3))
        for k, v in (hand.get("fingertips") or {}).items()
    }
    m = _table(_get(data, "m_space", where)[0], f"{where}.m_space")
    point = MSpacePoint(
        *(_number(m, name, f"{where}.m_space", L.FRACTION) for name in ("xi", "pi", "zeta")),
        T=_number(m, "T", f"{where}.m_space"),
    )
    return ManipulationState(
        index=i,
        progress=_number(data, "progress", where, L.FRACTION),
        object=obj,
        contacts=contacts,
        q=q,
        palm_position=palm_p,
        palm_quaternion_xyzw=palm_q,
        m_space=point,
        fingertips=tips,
    )


def _event(data, i: int, n_states: int) -> ManipulationEvent:
    where = f"events[{i}]"
    _table(data, where)
    index = _number(data, "index", where)
    if index != i:
        raise InputError(f"{where}.index", f"its position in events ({i})", index)
    kind = L.choice(f"{where}.kind", _get(data, "kind", where)[0], KINDS)
    rule = L.IntLimit("a rule", 1, 2).check(f"{where}.rule", _get(data, "rule", where)[0])
    if (rule == 2) != (kind == "move"):
        raise InputError(f"{where}.rule", f"2 for a move, 1 otherwise (kind {kind!r})", rule)
    finger = _string(data, "finger", where, optional=True)
    if kind in FINGER_KINDS and finger is None:
        raise InputError(f"{where}.finger", f"the finger of the {kind}", None)
    state = L.IntLimit("a state index", 0, max(n_states - 1, 0)).check(
        f"{where}.state", _get(data, "state", where)[0]
    )
    note = data.get("note", "")
    if not isinstance(note, str):
        raise InputError(f"{where}.note", "a string", note)
    return ManipulationEvent(i, rule, kind, finger, state, note)


def result_from_dict(data, source: str | None = None) -> ManipulationResult:
    """A ``dexqp.manipulation/1`` document (checked, module docstring) -> the
    :class:`ManipulationResult` it was written from."""
    try:
        return _result(data)
    except InputError as exc:
        if source is not None:
            exc.with_file(source)
        raise


def _result(data) -> ManipulationResult:
    _table(data, "")
    schema = data.get("schema")
    if schema != SCHEMA:
        raise InputError("schema", f'"{SCHEMA}" (a dexqp manipulate --json file)', schema)
    status = L.choice("status", _get(data, "status", "")[0], STATUSES)
    goal = _table(_get(data, "goal", "")[0], "goal")
    settings = _table(_get(data, "settings", "")[0], "settings")
    wrench = goal.get("wrench")
    motion = Motion(
        rotation_axis=tuple(_vector(goal, "rotation_axis", "goal", 3, L.DIRECTION)),
        rotation_angle_deg=_number(goal, "rotation_angle_deg", "goal", L.ANGLE_DEG),
        translation=tuple(_vector(goal, "translation", "goal", 3, L.COORDINATE)),
        wrench=None if wrench is None else tuple(L.FORCE.vector("goal.wrench", wrench, 6)),
        **{
            k: _get(settings, k, "settings")[0]
            for k in SETTINGS
            if k in settings or k not in OPTIONAL_SETTINGS
        },
    )
    w = _table(_get(data, "weights", "")[0], "weights")
    weights = MSpaceWeights(*(_number(w, k, "weights", L.WEIGHT) for k in ("A", "B", "C")))
    model_t = _table(_get(data, "model", "")[0], "model")
    model = {
        "friction": _number(model_t, "friction", "model", L.Limit("a friction", 0, 1e6, "", True)),
        "cone_edges": L.IntLimit("cone edges", 3, L.COUNT_MAX).check(
            "model.cone_edges", _get(model_t, "cone_edges", "model")[0]
        ),
        "torque_scale": _number(model_t, "torque_scale", "model", L.LENGTH),
        "center_of_mass": _vector(model_t, "center_of_mass", "model", 3, L.COORDINATE),
    }
    task_t = _table(_get(data, "task", "")[0], "task")
    task = {k: _vector(task_t, k, "task", 6, L.FORCE) for k in ("positive", "negative")}
    raw_states, key = _get(data, "states", "")
    if not isinstance(raw_states, list) or not raw_states:
        raise InputError(key, "a non-empty list of states (states[0] the initial grasp)", None)
    states = tuple(_state(s, i) for i, s in enumerate(raw_states))
    raw_events, key = _get(data, "events", "")
    if not isinstance(raw_events, list):
        raise InputError(key, "a list of events", raw_events)
    events = tuple(_event(e, i, len(states)) for i, e in enumerate(raw_events))
    relax = _string(data, "relax", "", optional=True) if "relax" in data else None
    if status == "relax_task" and not relax:
        raise InputError("relax", 'the requirement to relax (status "relax_task")', relax)
    message = _string(data, "message", "") if "message" in data else ""
    timing = {
        k: L.Limit("a time", 0.0, 1e9, "s").check(f"timing.{k}", v)
        if v is not None
        else float("nan")
        for k, v in (data.get("timing") or {}).items()
    }
    return ManipulationResult(
        status=status,
        motion=motion,
        weights=weights,
        model=model,
        task=task,
        events=events,
        states=states,
        relax=relax,
        message=message,
        timing=timing,
    )


def read_manipulation(path: str | os.PathLike) -> ManipulationResult:
    """Read and check a ``dexqp manipulate --json`` file (:func:`result_from_dict`)."""
    from dexqp.documents import read_document

    return result_from_dict(read_document(path, "manipulation JSON"), str(path))
