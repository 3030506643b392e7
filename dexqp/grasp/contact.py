"""Point contact with friction: the pyramid's edges and the primitive wrenches.

Definitions (docs/definitions.md). Site i has position ``p_i`` [m], outward unit normal
``n_i`` and tangents ``t1_i, t2_i`` with ``t1 x t2 = n``. With friction
coefficient ``mu`` and a pyramid of ``k`` edges, edge j (j = 0..k-1) is

    f_ij = -n_i + mu * (cos(2 pi j / k) t1_i + sin(2 pi j / k) t2_i)       [N per N of normal force]
    w_ij = [ f_ij ; (p_i - c) x f_ij / rho ]                                  (6,)

``c`` is the centre of mass [m] and ``rho`` the torque scale [m], so that both
halves of ``w`` are in newtons.

Derivative wrench systems (paper 2.2). For a tangent displacement
``ds = (du, dv)`` of site i along ``(t1, t2)`` the surface gives the
derivatives ``dp, dn, dt1, dt2`` (each (3, 2), one column per coordinate), and

    d f_ij = -dn + mu (cos(phi_j) dt1 + sin(phi_j) dt2)
    d w_ij = [ d f_ij ; (dp x f_ij + (p_i - c) x d f_ij) / rho ]            (6, 2)

Everything here is vectorised over sites: arrays carry a leading site axis.
"""

from __future__ import annotations

import numpy as np

from dexqp.errors import InputError


def edge_angles(k: int) -> np.ndarray:
    """Angles ``phi_j = 2 pi j / k`` [rad] of the pyramid's edges, shape (k,)."""
    if int(k) != k or k < 3:
        raise InputError("cone_edges", "an integer >= 3", k)
    return 2.0 * np.pi * np.arange(int(k)) / int(k)


def pyramid_edges(normals, t1, t2, mu: float, k: int) -> np.ndarray:
    """Edges ``f_ij = -n_i + mu (cos phi_j t1_i + sin phi_j t2_i)``.

    Args:
        normals, t1, t2: (n, 3) outward unit normals and tangents.
        mu: friction coefficient (> 0).
        k: number of edges (>= 3).

    Returns:
        (n, k, 3) edges; each has unit normal component and tangential norm ``mu``.
    """
    if not np.isfinite(mu) or mu <= 0:
        raise InputError("friction", "a finite number > 0", mu)
    phi = edge_angles(k)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    a = np.asarray(t1, dtype=float).reshape(-1, 3)
    b = np.asarray(t2, dtype=float).reshape(-1, 3)
    tang = np.cos(phi)[None, :, None] * a[:, None, :] + np.sin(phi)[None, :, None] * b[:, None, :]
    return -n[:, None, :] + mu * tang


def primitive_wrenches(positions, normals, t1, t2, mu: float, k: int, center, rho: float):
    """Primitive wrenches ``w_ij = [f_ij ; (p_i - c) x f_ij / rho]``.

    Args:
        positions: (n, 3) site positions p_i [m].
        normals, t1, t2: (n, 3) frames of the sites.
        mu, k: friction coefficient and number of pyramid edges.
        center: (3,) centre of mass c [m].
        rho: torque scale [m] (> 0).

    Returns:
        (n, k, 6) wrenches [N, N] (torques divided by rho).
    """
    if not np.isfinite(rho) or rho <= 0:
        raise InputError("torque_scale", "a finite number > 0", rho)
    f = pyramid_edges(normals, t1, t2, mu, k)  # (n, k, 3)
    r = np.asarray(positions, dtype=float).reshape(-1, 3) - np.asarray(center, dtype=float)
    m = np.cross(r[:, None, :], f) / rho
    return np.concatenate([f, m], axis=-1)


def primitive_wrench_derivatives(
    positions, normals, t1, t2, dp, dn, dt1, dt2, mu: float, k: int, center, rho: float
):
    """Derivatives of ``w_ij`` with respect to the site's tangent coordinates (du, dv).

    Args:
        positions, normals, t1, t2: (n, 3) site geometry.
        dp, dn, dt1, dt2: (n, 3, 2) derivatives of p, n, t1, t2 with respect to (du, dv).
        mu, k, center, rho: as in :func:`primitive_wrenches`.

    Returns:
        (n, k, 6, 2): ``dW[i, j, :, a] = d w_ij / d s_a`` with s = (du, dv) [m].
    """
    phi = edge_angles(k)
    c, s = np.cos(phi), np.sin(phi)
    f = pyramid_edges(normals, t1, t2, mu, k)  # (n, k, 3)
    dn = np.asarray(dn, float).reshape(-1, 3, 2)
    dt1 = np.asarray(dt1, float).reshape(-1, 3, 2)
    dt2 = np.asarray(dt2, float).reshape(-1, 3, 2)
    dp = np.asarray(dp, float).reshape(-1, 3, 2)
    # df[i, j, :, a] = -dn[i, :, a] + mu (c_j dt1[i, :, a] + s_j dt2[i, :, a])
    df = -dn[:, None] + mu * (
        c[None, :, None, None] * dt1[:, None] + s[None, :, None, None] * dt2[:, None]
    )  # (n, k, 3, 2)
    r = np.asarray(positions, float).reshape(-1, 3) - np.asarray(center, float)
    # cross products along axis 2 of (n, k, 3, 2) arrays
    dpx = np.cross(np.moveaxis(dp, 1, 2)[:, None], f[:, :, None, :])  # (n, k, 2, 3)
    rdf = np.cross(r[:, None, None, :], np.moveaxis(df, 2, 3))  # (n, k, 2, 3)
    dm = np.moveaxis(dpx + rdf, 2, 3) / rho  # (n, k, 3, 2)
    return np.concatenate([df, dm], axis=2)


def site_arrays(points) -> dict[str, np.ndarray]:
    """Stack the local geometry of SurfacePoints into arrays: p, n, t1, t2 (n, 3) and
    dp, dn, dt1, dt2 (n, 3, 2)."""
    names = ("position", "normal", "t1", "t2", "dp", "dn", "dt1", "dt2")
    return {name: np.stack([getattr(s, name) for s in points]) for name in names}


def wrenches_at(
    points, mu: float, k: int, center, rho: float, derivatives: bool = True, gamma: float = 0.0
):
    """Primitive wrenches and, if asked, their derivatives at sites.

    With ``gamma > 0`` (soft-finger contact, torsional friction coefficient [m]) the
    2k soft-finger wrenches of :func:`dexqp.grasp.soft_contact.soft_primitive_wrenches`
    ``[f_ij ; ((p_i - c) x f_ij + s gamma n_i) / rho]`` (s = +-1, index 2j + (0|1)),
    whose derivatives add ``s gamma dn / rho`` to the moment rows.

    Args:
        points: sequence of :class:`dexqp.geometry.surface.SurfacePoint`.

    Returns:
        W (n, k or 2k, 6) and dW (n, k or 2k, 6, 2) or None.
    """
    a = site_arrays(points)
    W = primitive_wrenches(a["position"], a["normal"], a["t1"], a["t2"], mu, k, center, rho)
    dW = None
    if derivatives:
        dW = primitive_wrench_derivatives(
            a["position"],
            a["normal"],
            a["t1"],
            a["t2"],
            a["dp"],
            a["dn"],
            a["dt1"],
            a["dt2"],
            mu,
            k,
            center,
            rho,
        )
    if gamma:
        s = np.tile(np.array([1.0, -1.0]), int(k))  # (2k,)
        W = np.repeat(W, 2, axis=1)
        W[:, :, 3:] += (gamma / rho) * s[None, :, None] * a["normal"][:, None, :]
        if derivatives:
            dW = np.repeat(dW, 2, axis=1)
            dW[:, :, 3:, :] += (gamma / rho) * s[None, :, None, None] * a["dn"][:, None]
    return W, dW
