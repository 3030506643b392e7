"""Soft-finger contact: point contact with friction plus torsional friction about the normal.

Model (Murray, Li & Sastry 1994, "A Mathematical Introduction to Robotic Manipulation",
section 5.2, the soft-finger contact). Site i transmits a force ``f_i`` [N] and a moment
``m_i n_i`` [N m] about its outward unit normal ``n_i``; ``m_i`` is a signed scalar. With
the normal force ``f_n = -n_i . f_i`` [N] (compressive >= 0), the torsional friction
coefficient ``gamma`` [m] bounds the moment by

    |m_i| <= gamma * f_n                                                    (decoupled model)

on top of the Coulomb cone ``||f_t|| <= mu f_n``. ``gamma`` has units of length: it is the
moment per newton of normal force (of the order of the contact patch radius).

Linearisation. Every pyramid edge ``f_ij`` of dexqp.grasp.contact (unit normal component) is
combined with both signs of the largest moment it allows, giving ``2k`` generators per site

    g_ij^s = ( f_ij , s * gamma ),   s = +1, -1                              (4-vector)
    w_ij^s = [ f_ij ; ((p_i - c) x f_ij + s * gamma * n_i) / rho ]            (6-vector)

ordered ``j``-major: index ``2 j`` is ``s = +1``, index ``2 j + 1`` is ``s = -1``. The sign
of ``s`` is that of the moment about the *outward* normal; as both signs are present the
set does not depend on that choice. Non-negative combinations of the ``g_ij^s`` are exactly
the pairs ``(f, m)`` with ``f`` in the pyramid and ``|m| <= gamma f_n``: with weights
``a_j, b_j >= 0`` on ``s = +1, -1``, ``f_n = sum_j (a_j + b_j)`` and
``m = gamma sum_j (a_j - b_j)`` takes every value in ``[-gamma f_n, gamma f_n]``.
So the linearised soft-finger cone is the product of the pyramid and the torsion interval,
the same set that the second-order-cone "decoupled" model of dexqp.grasp.forces approximates as
``k`` grows.
"""

from __future__ import annotations

import numpy as np

from dexqp.grasp.contact import Contacts, check_gamma, pyramid_edges, torsion_signs

__all__ = ["check_gamma", "soft_generators", "soft_primitive_wrenches"]


def soft_generators(normals, t1, t2, mu: float, k: int, gamma: float) -> np.ndarray:
    """Generators ``g_ij^s = (f_ij, s gamma)`` of the linearised soft-finger cone.

    Args:
        normals, t1, t2: (n, 3) outward unit normals and tangents.
        mu: Coulomb friction coefficient (> 0).
        k: pyramid edges (>= 3).
        gamma: torsional friction coefficient [m] (> 0).

    Returns:
        (n, 2k, 4): columns 0..2 the force ``f_ij`` [N per N of normal force], column 3 the
        moment about the outward normal [N m per N of normal force]; index ``2 j + (0|1)``
        for ``s = +1|-1``.
    """
    gamma = check_gamma(gamma)
    f = pyramid_edges(normals, t1, t2, mu, k)  # (n, k, 3)
    n_sites = f.shape[0]
    f2 = np.repeat(f, 2, axis=1)  # (n, 2k, 3)
    s = torsion_signs(k)  # (2k,)
    m = np.broadcast_to(gamma * s, (n_sites, 2 * int(k)))[..., None]  # (n, 2k, 1) [m]
    return np.concatenate([f2, m], axis=-1)


def soft_primitive_wrenches(
    positions, normals, t1, t2, mu: float, k: int, center, rho: float, gamma: float
) -> np.ndarray:
    """Soft-finger primitive wrenches ``w_ij^s = [f_ij ; ((p_i-c) x f_ij + s gamma n_i)/rho]``.

    Args:
        positions: (n, 3) site positions p_i [m].
        normals, t1, t2: (n, 3) site frames (outward normal, tangents).
        mu, k: friction coefficient and pyramid edges.
        center: (3,) centre of mass c [m].
        rho: torque scale [m] (> 0).
        gamma: torsional friction coefficient [m] (> 0).

    Returns:
        (n, 2k, 6) wrenches [N, N] (torques divided by rho), ordered as :func:`soft_generators`
        (:meth:`dexqp.grasp.contact.Contacts.wrenches` with ``gamma``).
    """
    return Contacts(positions, normals, t1, t2).wrenches(mu, k, center, rho, gamma)
