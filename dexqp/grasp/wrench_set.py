"""The grasp wrench set, its support function and the deficiency.

With primitive wrenches ``w_ij`` (see :mod:`dexqp.grasp.contact`), each contact
pressing with a normal force of at most 1 (docs/definitions.md):

    W    = sum_i conv{0, w_i0, ..., w_i(k-1)}                (Minkowski sum over sites)
    h(d) = sum_i max(0, max_j d . w_ij)                       (support function) [N]

Deficiency of the twelve task terms, for DOF j with unit vector e_j:

    delta+_j = max(0, t+_j - h(+e_j)),     delta-_j = max(0, t-_j - h(-e_j))

The paper's residual E(T) (section 2.2), built on this support function, is in
:mod:`dexqp.grasp.residual`.
"""

from __future__ import annotations

import numpy as np

DOF_NAMES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")

#: the twelve task directions: +e_0..+e_5 then -e_0..-e_5, (12, 6)
DIRECTIONS = np.concatenate([np.eye(6), -np.eye(6)])


def sphere_directions() -> np.ndarray:
    """The task's ``"sphere"`` direction set (72, 6): the twelve axes of :data:`DIRECTIONS`,
    then the 60 unit directions ``(s_a e_a + s_b e_b) / sqrt(2)`` for each pair ``a < b``
    of DOF (in the order (0, 1), (0, 2), .., (4, 5)) and signs ``(s_a, s_b)`` in the order
    (+, +), (+, -), (-, +), (-, -).

    Deterministic and symmetric: d in the set implies -d in it. Every unit vector u of the
    normalised wrench space is within arccos(1 / sqrt(3)) = 54.7 degrees of one of them
    (``max_d u . d >= (|u|_(1) + |u|_(2)) / sqrt(2)``, the two largest components, least
    at ``|u_i| = 1 / sqrt(6)``); the twelve axes alone leave arccos(1 / sqrt(6)) = 65.9
    degrees.
    """
    rows = []
    c = 1.0 / np.sqrt(2.0)
    for a in range(6):
        for b in range(a + 1, 6):
            for sa, sb in ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)):
                d = np.zeros(6)
                d[a], d[b] = sa * c, sb * c
                rows.append(d)
    return np.concatenate([DIRECTIONS, np.array(rows)])


def direction_label(d) -> str:
    """The name of a direction from its nonzero components in the order of
    :data:`DOF_NAMES`, each with its sign: ``Fx+`` (an axis), ``Fx+My-`` (the direction
    ``(e_Fx - e_My) / sqrt(2)``)."""
    d = np.asarray(d, dtype=float)
    return "".join(f"{n}{'+' if v > 0 else '-'}" for n, v in zip(DOF_NAMES, d) if v != 0)


def direction_names(directions=None) -> list[str]:
    """Names of the directions (default: the twelve of :data:`DIRECTIONS`, ``Fx+ .. Mz+,
    Fx- .. Mz-``); other directions are named by :func:`direction_label`."""
    if directions is None:
        return [f"{d}+" for d in DOF_NAMES] + [f"{d}-" for d in DOF_NAMES]
    return [direction_label(d) for d in np.asarray(directions, dtype=float)]


def site_supports(W: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Per-site supports ``h_i(d) = max(0, max_j d . w_ij)``.

    Args:
        W: (n, k, 6) primitive wrenches.
        D: (m, 6) directions.

    Returns:
        (m, n) supports [N].
    """
    proj = np.einsum("md,nkd->mnk", D, W)  # (m, n, k)
    return np.maximum(proj.max(axis=2), 0.0)


def support(W: np.ndarray, d) -> np.ndarray | float:
    """Support function of the grasp wrench set, ``h(d) = sum_i max(0, max_j d . w_ij)`` [N].

    Args:
        W: (n, k, 6) primitive wrenches.
        d: (6,) direction, or (m, 6) directions.
    """
    D = np.atleast_2d(np.asarray(d, dtype=float))
    h = site_supports(np.asarray(W, dtype=float), D).sum(axis=1)
    return float(h[0]) if np.ndim(d) == 1 else h


def deficiency(W: np.ndarray, t_plus, t_minus) -> tuple[np.ndarray, np.ndarray]:
    """``(delta+, delta-)``, each (6,) [N]: how far h(+-e_j) falls short of t+-_j."""
    h = support(W, DIRECTIONS)  # (12,)
    dp = np.maximum(0.0, np.asarray(t_plus, dtype=float) - h[:6])
    dm = np.maximum(0.0, np.asarray(t_minus, dtype=float) - h[6:])
    return dp, dm


# -- surrogates of a zero support (the step QP's plateaus, docs/planner.md) ----------------
def best_edges(W: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each site's best edge along each direction: ``(p, a)``, each (m, n), with
    ``p_mi = max_j d_m . w_ij`` [N] (negative where site i cannot push along d_m) and
    ``a_mi`` that edge (the first one on a tie), so that ``h_i(d_m) = max(0, p_mi)``.

    Args:
        W: (n, k, 6) primitive wrenches; D: (m, 6) directions.
    """
    proj = np.einsum("md,nkd->mnk", np.asarray(D, dtype=float), np.asarray(W, dtype=float))
    a = proj.argmax(axis=2)
    return np.take_along_axis(proj, a[..., None], axis=2)[..., 0], a


def nearest_edge_weights(p: np.ndarray, temperature) -> np.ndarray:
    """Weights ``lambda_mi = exp(p_mi / tau_m) / sum_i' exp(p_mi' / tau_m)`` over the sites:
    the softmax of the best-edge projections p (m, n) [N] with temperature tau (m,) or
    scalar [N] (> 0); the site nearest to pushing along d_m weighs most.

    With weights in [0, 1], ``sum_i lambda_mi p_mi <= sum_i max(0, p_mi) = h(d_m)``: the
    weighted best-edge projection, and its linearisation with the weights held, is a lower
    bound of the support (the nearest-direction surrogate of a zero support).
    """
    p = np.asarray(p, dtype=float)
    tau = np.broadcast_to(np.asarray(temperature, dtype=float), p.shape[:1])[:, None]
    e = np.exp((p - p.max(axis=1, keepdims=True)) / tau)
    return e / e.sum(axis=1, keepdims=True)


def smoothed_site_supports(W: np.ndarray, D: np.ndarray, temperature, dW=None):
    """Per-site smoothed supports ``g_i(d_m) = tau_m log(1 + sum_j exp(d_m . w_ij / tau_m))``
    [N] (log-sum-exp of the edges and the zero vertex), and with ``dW`` their derivatives.

    ``h_i(d_m) <= g_i(d_m) <= h_i(d_m) + tau_m log(k + 1)``, and g is smooth: where the
    support is 0 (every edge projection negative) its gradient still points to the edges
    nearest to pushing, weighted by ``pi_ij = exp(p_ij / tau) / (1 + sum_j' exp(p_ij' /
    tau))``, a weight that vanishes like ``exp(p_ij / tau)`` deep on a plateau.

    Args:
        W: (n, k, 6) primitive wrenches; D: (m, 6) directions.
        temperature: tau, (m,) or scalar [N] (> 0).
        dW: (n, k, 6, 2) derivatives of W along each site's two tangent coordinates [N / m].

    Returns:
        g (m, n) [N], and with dW also ``dg`` (m, n, 2) [N / m], the derivative of g_i(d_m)
        along site i's tangent coordinates.
    """
    D = np.asarray(D, dtype=float)
    proj = np.einsum("md,nkd->mnk", D, np.asarray(W, dtype=float))  # (m, n, k)
    tau = np.broadcast_to(np.asarray(temperature, dtype=float), D.shape[:1])[:, None, None]
    top = np.maximum(proj.max(axis=2, keepdims=True), 0.0)  # the largest of edges and 0
    e = np.exp((proj - top) / tau)
    total = np.exp(-top / tau) + e.sum(axis=2, keepdims=True)
    # on a plateau (top = 0) log1p keeps the tiny value exp(p / tau) that log(1 + .) drops
    inner = np.where(top > 0.0, np.log(total), np.log1p(e.sum(axis=2, keepdims=True)))
    g = (top + tau * inner)[..., 0]
    if dW is None:
        return g
    pi = e / total  # (m, n, k)
    dproj = np.einsum("md,nkda->mnka", D, np.asarray(dW, dtype=float))
    return g, np.einsum("mnk,mnka->mna", pi, dproj)
