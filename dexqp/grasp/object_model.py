"""The augmented object model (paper section 2.2): per-vertex wrenches of a mesh.

For every vertex ``v`` of a :class:`dexqp.geometry.mesh.MeshSurface`, at its smooth
vertex frame (:meth:`~dexqp.geometry.mesh.MeshSurface.vertex_frames`: position ``V_v``
[m], normal ``N_v``, tangents and their derivatives from the vertex curvature tensors),
the table holds the primitive wrenches and their derivatives of
:mod:`dexqp.grasp.contact`,

    W[v, j]  = [ f_vj ; (V_v - c) x f_vj / rho ]                  (V, k, 6)   [N, N]
    dW[v, j] = d W[v, j] / d (du, dv)                              (V, k, 6, 2) [N/m]

for friction ``mu``, ``k`` pyramid edges, centre of mass ``c`` [m] and torque scale
``rho`` [m]. The table is computed once per mesh instance and model parameters and kept
in the mesh's generic memo (``mesh.memo``), read-only.
"""

from __future__ import annotations

import numpy as np

from dexqp.grasp.contact import Contacts

MEMO_KEY = "dexqp.grasp.object_model.vertex_wrenches"


def vertex_contacts(mesh) -> Contacts:
    """:class:`dexqp.grasp.contact.Contacts` of the mesh's vertex frames, with derivatives."""
    return Contacts.from_arrays(mesh.vertex_frames())


def vertex_wrenches(mesh, mu: float, k: int, center, rho: float):
    """Per-vertex primitive wrenches and their derivatives (the augmented object model).

    Args:
        mesh: a :class:`dexqp.geometry.mesh.MeshSurface`.
        mu: friction coefficient (> 0); k: pyramid edges (>= 3).
        center: (3,) centre of mass c [m]; rho: torque scale [m] (> 0).

    Returns:
        (W, dW): W (V, k, 6) and dW (V, k, 6, 2) (:meth:`Contacts.wrenches`,
        :meth:`Contacts.wrench_derivatives` at the vertex frames), read-only, memoised
        per mesh and (mu, k, center, rho).
    """
    c = np.asarray(center, dtype=float).reshape(3)
    key = (MEMO_KEY, float(mu), int(k), tuple(c.tolist()), float(rho))
    hit = mesh.memo.get(key)
    if hit is not None:
        return hit
    contacts = vertex_contacts(mesh)
    W = contacts.wrenches(mu, k, c, rho)
    dW = contacts.wrench_derivatives(mu, k, c, rho)
    W.setflags(write=False)
    dW.setflags(write=False)
    mesh.memo[key] = (W, dW)
    return W, dW
