"""A manipulation task file: a grasp task file (:mod:`dexqp.io.taskfile`) with a
``[motion]`` section, the commanded object motion of paper section 4::

    [motion]
    rotation_axis = [0, 0, 1]      # the object frame at state 0 (= the base frame),
                                   # through the centre of mass
    rotation_angle_deg = 90.0      # theta [deg], right-hand rule about the axis
    translation = [0, 0, 0]        # t [m] of the centre of mass
    wrench = [0, 0, 0, 0, 0, 0]    # optional: a commanded object wrench [N, N m]
    step_deg = 5.0                 # the most rotation one rule-2 event takes [deg]
    step_m = 0.005                 # the most translation one rule-2 event takes [m]
    min_manipulability = 0.1       # the envelope: rule 1 fires when pi falls below it
    min_joint_margin = 0.02        # ... or a joint comes closer than this to a limit [rad]
    min_hold_epsilon = 0.0         # the contacts left by a lift: this L1 epsilon at least
    lift_hold = 0.0                # ... and this passive-hold load [N per N] (0: not asked)
    max_events = 200               # the most events before giving up
    tolerance_deg = 0.5            # the goal is reached within these [deg]
    tolerance_m = 0.0005           # ... and [m]

    [motion.weights]               # T = A xi + B pi + C zeta (each >= 0, not all 0)
    A = 1.0
    B = 1.0
    C = 1.0

Every key is checked by :class:`dexqp.manipulation.motion.Motion` and
:class:`~dexqp.manipulation.motion.MSpaceWeights` against the limits of
:mod:`dexqp.limits` (docs/limits.md); an error is one line naming the file and the key.
A ``[motion]`` needs a ``[hand]``: the fingers carry the object. ``dexqp solve`` and
``dexqp check`` read the same file, check its ``[motion]`` and plan (check) the grasp
only; ``dexqp manipulate`` carries the motion out.
"""

from __future__ import annotations

import os
from dataclasses import fields
from pathlib import Path

from dexqp.errors import InputError
from dexqp.manipulation.motion import Motion, MSpaceWeights

#: the keys of ``[motion]`` (besides the ``weights`` table): Motion's fields
MOTION_KEYS = tuple(f.name for f in fields(Motion))
#: the keys of ``[motion.weights]``
WEIGHT_KEYS = ("A", "B", "C")
#: the vectors of ``[motion]`` and their lengths
_VECTORS = {"rotation_axis": 3, "translation": 3, "wrench": 6}


def _check_keys(table, allowed, where: str) -> None:
    if not isinstance(table, dict):
        raise InputError(where, "a table", type(table).__name__)
    for key in table:
        if key not in allowed:
            raise InputError(f"{where}.{key}", f"one of the keys {sorted(allowed)}", key)


def motion_from_table(data: dict) -> tuple[Motion, MSpaceWeights]:
    """The ``[motion]`` table of a task table -> ``(Motion, MSpaceWeights)``.

    Raises :class:`InputError` naming the key (``motion.step_deg``,
    ``motion.weights.A``, ...) when the section is missing, has an unknown key or a
    value outside its limit, and when the task has no ``[hand]``.
    """
    if "motion" not in data:
        raise InputError("motion", "a [motion] table (the commanded object motion)", None)
    table = data["motion"]
    _check_keys(table, {*MOTION_KEYS, "weights"}, "motion")
    if "hand" not in data:
        raise InputError("motion", "a [hand] section too (the fingers carry the object)", None)
    kw = {}
    for key in MOTION_KEYS:
        if key not in table:
            continue
        value = table[key]
        if key in _VECTORS and not (isinstance(value, list) and len(value) == _VECTORS[key]):
            raise InputError(f"motion.{key}", f"a list of {_VECTORS[key]} numbers", value)
        kw[key] = tuple(value) if key in _VECTORS else value
    weights = table.get("weights", {})
    _check_keys(weights, set(WEIGHT_KEYS), "motion.weights")
    return Motion(**kw), MSpaceWeights(**weights)


def task_and_motion(path: str | os.PathLike):
    """A task file -> ``(GraspProblem, Motion or None, MSpaceWeights or None)``: the
    grasp problem as :func:`dexqp.io.taskfile.load_task` builds it and, when the file
    has a ``[motion]``, its motion and weights (checked; errors name the file)."""
    from dexqp.io.taskfile import problem_from_table, read_table

    path = Path(path)
    data = read_table(path)
    motion = weights = None
    if isinstance(data, dict) and "motion" in data:  # checked first: it is cheap
        try:
            motion, weights = motion_from_table(data)
        except InputError as exc:
            raise exc.with_file(str(path)) from None
    problem = problem_from_table(data, base_dir=path.resolve().parent, source=str(path))
    return problem, motion, weights


def load_manipulation(path: str | os.PathLike) -> tuple:
    """Read a manipulation task file -> ``(GraspProblem, Motion, MSpaceWeights)``.

    The file is a task file (docs/taskfile.md) with a ``[hand]`` and a ``[motion]``;
    a file without ``[motion]`` is an :class:`InputError` naming it."""
    problem, motion, weights = task_and_motion(path)
    if motion is None:
        raise InputError(
            "motion", "a [motion] table (the commanded object motion)", None, str(path)
        )
    return problem, motion, weights


def describe_motion(motion: Motion, weights: MSpaceWeights) -> str:
    """One line: the commanded motion, its steps and envelope, and the weights."""
    parts = []
    if motion.rotation_angle_deg:
        axis = ", ".join(f"{v:.3g}" for v in motion.rotation_axis)
        parts.append(f"rotate {motion.rotation_angle_deg:g} deg about [{axis}]")
    if any(motion.translation):
        t = ", ".join(f"{v:.4g}" for v in motion.translation)
        parts.append(f"translate [{t}] m")
    if motion.wrench is not None:
        parts.append("under a commanded wrench")
    lift = f"; lift hold {motion.lift_hold:g} N per N" if motion.lift_hold else ""
    return (
        f"{' and '.join(parts)} in at least {motion.steps()} steps; envelope pi >= "
        f"{motion.min_manipulability:g}, joint margin >= {motion.min_joint_margin:g} rad"
        f"{lift}; T = {weights.A:g} xi + {weights.B:g} pi + {weights.C:g} zeta"
    )
