"""One manipulation state as a grasp result (``dexqp.result/1``), so that ``dexqp validate``
(:func:`dexqp.validation.validate`) can squeeze and push the grip of that state.

Everything is given in the state's *object frame* (the frame of a grasp result): the
contacts as they are stored, and, with ``hand``, the hand's configuration with the palm at
``(R^T (x_palm - p), R^T R_palm)`` (:func:`dexqp.manipulation.rules.palm_in_object`). A
lifted finger is not a site; its fingertip stays in the hand block under its own name.
"""

from __future__ import annotations

import numpy as np

from dexqp.manipulation.result import ManipulationState
from dexqp.manipulation.rules import palm_in_object

#: the schema validate reads
RESULT_SCHEMA = "dexqp.result/1"


def state_configuration(problem, state: ManipulationState) -> np.ndarray:
    """(7 + m,) the hand's configuration of ``state`` in its object frame: the palm at
    ``(R^T (x_palm - p), R^T R_palm)``, the state's joints."""
    from scipy.spatial.transform import Rotation

    h = problem.hand.hand
    R, p = state.object.matrix(), state.object.position
    Rp = Rotation.from_quat(state.palm_quaternion_xyzw).as_matrix()
    x, Ro = palm_in_object(R, p, state.palm_position, Rp)
    theta = np.array([state.q[n] for n in h.joint_names])
    return h.configuration(x, joints=theta, palm_rotation=Ro)


def state_result(problem, state: ManipulationState, hand: bool = True) -> dict:
    """The ``dexqp.result/1`` dict of ``state``'s grip under ``problem`` (sites, model,
    object, load and, with ``hand`` and a hand in the problem, the hand block)."""
    sites = [
        {
            "name": c.site,
            "position": [float(x) for x in c.position],
            "normal": [float(x) for x in c.normal],
            "tangents": [[float(x) for x in t] for t in c.tangents],
            "fixed": False,
        }
        for c in state.contacts
    ]
    out = {
        "schema": RESULT_SCHEMA,
        "status": "converged",
        "sites": sites,
        "model": {
            "friction": float(problem.contact.friction),
            "torsional_friction": float(problem.contact.torsional_friction),
            "cone_edges": int(problem.contact.cone_edges),
            "torque_scale": float(problem.rho),
            "center_of_mass": [float(x) for x in problem.center],
            "center_of_mass_given": problem.contact.center_of_mass is not None,
        },
        "object": problem.surface.describe(),
        "hand": None,
        "load": None,
        "task_file": problem.source,
        "manipulation_state": int(state.index),
    }
    if problem.load is not None:
        R = state.object.matrix()
        g = R.T @ np.asarray(problem.load.gravity_direction, dtype=float)
        g = g / np.linalg.norm(g)
        out["load"] = {"mass": float(problem.load.mass), "gravity_direction": g.tolist()}
    if hand and problem.hand is not None:
        h = problem.hand.hand
        q = state_configuration(problem, state)
        names = {c.site: c.site for c in state.contacts}
        block = h.state_dict(q, names)
        if problem.hand.urdf is not None:
            block["urdf"] = problem.hand.urdf
        block["fingertips"] = {k: v for k, v in block["fingertips"].items() if k in names}
        out["hand"] = block
    return out
