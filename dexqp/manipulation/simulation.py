"""The states just before and after each finger gait, checked as a physical hand: the link
clearance of :mod:`dexqp.hand.clearance` at the state, and the state's grip squeezed and
pushed in MuJoCo (:func:`dexqp.validation.validate`, through
:func:`dexqp.manipulation.snapshot.state_result`).

The states of a gait (:func:`gait_states`): for every ``lift`` event, the state before it
(``before``: all the contacts, the last state rule 2 or a previous gait left) and the lifted
state (``lifted``: the contacts without the finger); for every ``place`` event, the state it
led to (``after``); and the first and last states (``start``, ``end``) when they are no
gait's.

Clearance of a state (:func:`state_clearance`), in its object frame (the palm at
``(R^T (x_palm - p), R^T R_palm)``), with the constraints the planner enforces (the task's
``hand`` clearance settings, or the defaults when the task turns them off) for the fingers
in contact at their sites' normals::

    links = min_k g_k    over the object and self rows (g_k = d(c_k) - r_k - m_k) [m]
    pads  = min_f g_pad,f = L (-n_f . a_f - cos theta_max)                     [m]

both >= 0 when the state is valid (a lifted finger's links keep the margin, its pad is not
checked), and ``violation = max(0, -links, -pads)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dexqp.errors import DexqpError, InputError
from dexqp.manipulation.result import ManipulationResult, ManipulationState
from dexqp.manipulation.snapshot import state_configuration, state_result

#: the roles of the checked states (module docstring, :func:`gait_states`)
ROLES = ("start", "before", "lifted", "after", "end")


def gait_states(result: ManipulationResult) -> list[tuple[str, int, int]]:
    """``(role, gait, state index)`` of every gait's states (module docstring), gait
    counted from 1, in event order, between the ``start`` (state 0, gait 0) and the
    ``end`` (the last state, the last gait's number) when they are not a gait's."""
    out, gait = [], 0
    for e in result.events:
        if e.kind == "lift":
            gait += 1
            out += [("before", gait, e.state - 1), ("lifted", gait, e.state)]
        elif e.kind == "place":
            out.append(("after", gait, e.state))
    if not result.states:
        return out
    seen = {i for _, _, i in out}
    if 0 not in seen:
        out.insert(0, ("start", 0, 0))
    last = len(result.states) - 1
    if last not in seen and last != 0:
        out.append(("end", gait, last))
    return out


@dataclass(frozen=True)
class StateClearance:
    """The clearance of one state's hand (module docstring).

    Attributes:
        links: [m] the smallest link (and digit-digit) constraint value; >= 0: valid.
        pads: [m] the smallest pad-orientation value of the fingers in contact
            (inf without any).
        violation: [m] ``max(0, -links, -pads)``.
    """

    links: float
    pads: float
    violation: float


def state_clearance(problem, state: ManipulationState) -> StateClearance:
    """The clearance of ``state``'s hand under ``problem`` (module docstring)."""
    from dexqp.hand.clearance import ClearanceSettings, HandClearance

    setup = problem.hand
    q = state_configuration(problem, state)
    fingers = [c.site for c in state.contacts]
    normals = np.array([c.normal for c in state.contacts]).reshape(-1, 3)
    settings = setup.clearance or ClearanceSettings()
    cons = HandClearance(setup.hand, problem.surface, fingers, normals, settings)
    links, pads = np.inf, np.inf
    for kind, g in cons.values(q):
        if g.size == 0:
            continue
        if kind == "pad":
            pads = min(pads, float(np.min(g)))
        else:
            links = min(links, float(np.min(g)))
    return StateClearance(links, pads, float(max(0.0, -links, -pads)))


@dataclass(frozen=True)
class StateCheck:
    """One gait state checked (:func:`check_gait_states`).

    Attributes:
        state: its index in ``result.states``.
        role: one of :data:`ROLES`.
        gait: the gait's number (from 1).
        sites: the fingers in contact.
        clearance: :class:`StateClearance`.
        held: ``{mode: whether it held in all six directions}``.
        directions: ``{mode: directions held (of 6)}``.
        reasons: ``{mode: the validation's reason}`` (one line).
        rest_offset: ``{mode: [m]}`` the largest distance of a site from the centre of
            its simulated contacts at rest (the validation's ``rest`` block,
            :mod:`dexqp.validation.realised`; None when not measured): above 1 mm the
            simulation does not squeeze the planned grip.
    """

    state: int
    role: str
    gait: int
    sites: tuple[str, ...]
    clearance: StateClearance
    held: dict
    directions: dict
    reasons: dict
    rest_offset: dict = field(default_factory=dict)


def check_gait_states(
    problem,
    result: ManipulationResult,
    modes: Sequence[str] = ("fingertips", "hand"),
    grip: float | None = None,
) -> list[StateCheck]:
    """Every gait state of ``result`` (:func:`gait_states`) with its clearance and, for each
    of ``modes`` ("fingertips", "hand"; none: the clearance only), its MuJoCo validation.
    A state whose validation cannot be carried out (a :class:`dexqp.errors.DexqpError`,
    e.g. a site off the simulated shape) is reported as not held with that reason. ``grip``:
    the largest squeeze force [N] (:func:`dexqp.validation.validate`'s, default its own)."""
    from dexqp.validation import DEFAULT_GRIP, MODES, validate

    grip = DEFAULT_GRIP if grip is None else grip

    for mode in modes:
        if mode not in MODES:
            raise InputError("--validate", " or ".join(MODES), mode)
    if problem.hand is None:
        raise InputError("hand", "a [hand] section: the gait states are the hand's")
    out = []
    for role, gait, i in gait_states(result):
        st = result.states[i]
        held, count, why, offset = {}, {}, {}, {}
        for mode in modes:
            try:
                v = validate(state_result(problem, st, hand=mode == "hand"), mode=mode, grip=grip)
                held[mode], count[mode], why[mode] = bool(v.held), v.held_count, v.reason
                offset[mode] = None if v.rest is None else v.rest.max_offset_m
            except DexqpError as exc:  # a shape or site it cannot simulate, a failed solve
                held[mode], count[mode], why[mode], offset[mode] = False, 0, str(exc), None
        out.append(
            StateCheck(
                i,
                role,
                gait,
                tuple(c.site for c in st.contacts),
                state_clearance(problem, st),
                held,
                count,
                why,
                offset,
            )
        )
    return out


__all__ = [
    "ROLES",
    "StateCheck",
    "StateClearance",
    "check_gait_states",
    "gait_states",
    "state_clearance",
]
