"""The L1 epsilon as a function of the sites: its facets, a signed value and its derivative.

With the primitive wrenches ``w_ij`` (n, k, 6) of :mod:`dexqp.grasp.contact` and
``P = conv{w_ij}`` (the L1 grasp wrench set: normal forces summing to at most 1), write
each facet f of P as ``a_f . x <= b_f`` with ``|a_f| = 1``. The signed epsilon

    e = min_f b_f                                                          [N]

is the Ferrari-Canny epsilon_l1 (:func:`dexqp.grasp.metrics.epsilon_l1`: the radius of
the largest ball about the origin inside P) when the origin is inside P, and negative
when it is not (the origin lies ``-b_f`` beyond the plane of facet f), so that it is
continuous across force closure and can be raised towards it. When the wrenches do not
span R^6 (fewer than 7 affinely independent ones) P has no facets and e is 0.

Derivative. Facet f is a simplex (qhull's triangulated output) with vertices ``v_1..v_6``,
each a primitive wrench ``w_ij``. The foot of the origin on its plane is ``x* = b_f a_f
= sum_m lam_m v_m`` with barycentric weights ``lam`` (``sum lam = 1``); differentiating
``b_f = a_f . v_m`` for every m, weighting by ``lam_m`` and using ``a_f . da_f = 0``:

    d b_f = sum_m lam_m a_f . d v_m                                        [N]

so with each vertex's wrench derivative ``dw_ij / ds_i`` (2 tangent coordinates per site,
:meth:`dexqp.grasp.contact.Contacts.wrench_derivatives`) the facet's offset is linear in
the site displacements to first order; ``e`` is the minimum of these pieces (the active
facets), as the support is the sum of its active edges.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

#: facets whose barycentric system is this ill-conditioned are skipped (degenerate
#: simplices of qhull's triangulation, zero volume)
_RCOND = 1e-12


@dataclass(frozen=True, eq=False)
class EpsilonModel:
    """The facets of ``conv{w_ij}`` below a level, with their first-order model.

    Attributes:
        value: the signed epsilon e = min_f b_f [N] (0 without facets).
        offsets: (F,) b_f [N] of the kept facets.
        normals: (F, 6) their unit outward normals a_f.
        slopes: (F, n, 2) d b_f / d s_i [N / m] along each site's tangent coordinates, or
            None when no derivatives were given.
    """

    value: float
    offsets: np.ndarray
    normals: np.ndarray
    slopes: np.ndarray | None


#: how many hulls :func:`_hull` keeps by their input (a plan asks for the same hull again:
#: a candidate's sites when its run starts, a swap back to the current point)
HULL_MEMO_SIZE = 32
_HULLS: OrderedDict[bytes, object] = OrderedDict()  # by (columns, the points' bytes)


def _hull(V: np.ndarray):
    """qhull's hull of the points V (m, 6), or None when they do not span R^6 (fewer than
    7 points, or flat to 1e-9 relative). The last :data:`HULL_MEMO_SIZE` answers are kept
    by the points' bytes (the same input gives qhull's same output; callers only read
    it)."""
    V = np.ascontiguousarray(V, dtype=float)
    key = V.shape[1].to_bytes(2, "little") + V.tobytes()
    if key in _HULLS:
        _HULLS.move_to_end(key)
        return _HULLS[key]
    hull = _HULLS[key] = _build_hull(V)
    while len(_HULLS) > HULL_MEMO_SIZE:
        _HULLS.popitem(last=False)
    return hull


def _build_hull(V: np.ndarray):
    from scipy.spatial import ConvexHull, QhullError

    if V.shape[0] < 7:
        return None
    centred = V - V.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0 or s[-1] <= 1e-9 * s[0]:
        return None
    try:
        return ConvexHull(V)
    except QhullError:
        return None


def signed_epsilon(W) -> float:
    """The signed epsilon e = min_f b_f [N] of the primitive wrenches W (n, k, 6)
    (module docstring)."""
    V = np.asarray(W, dtype=float).reshape(-1, 6)
    hull = _hull(V)
    return 0.0 if hull is None else float((-hull.equations[:, -1]).min())


def epsilon_model(W, dW=None, level: float = np.inf) -> EpsilonModel:
    """The facets of ``conv{w_ij}`` with offsets ``b_f <= level`` [N] (all with the
    default) and, with ``dW`` (n, k, 6, 2) [N / m], their slopes (module docstring).

    Args:
        W: (n, k, 6) primitive wrenches.
        dW: (n, k, 6, 2) their derivatives along each site's tangent coordinates, or None.
        level: keep the facets with ``b_f <= level`` (the minimum one always).
    """
    W = np.asarray(W, dtype=float)
    n, k = W.shape[:2]
    V = W.reshape(-1, 6)
    hull = _hull(V)
    if hull is None:
        empty = np.zeros((0, n, 2)) if dW is not None else None
        return EpsilonModel(0.0, np.zeros(0), np.zeros((0, 6)), empty)
    a, b = hull.equations[:, :6], -hull.equations[:, -1]
    value = float(b.min())
    keep = np.flatnonzero(b <= max(level, value))
    a, b, simplices = a[keep], b[keep], hull.simplices[keep]
    if dW is None:
        return EpsilonModel(value, b, a, None)
    dV = np.asarray(dW, dtype=float).reshape(n * k, 6, 2)
    F = keep.size
    # barycentric weights of the foot b_f a_f: [V_f^T ; 1^T] lam = [b_f a_f ; 1], (F, 7, 6)
    M = np.concatenate([np.swapaxes(V[simplices], 1, 2), np.ones((F, 1, 6))], axis=1)
    rhs = np.concatenate([b[:, None] * a, np.ones((F, 1))], axis=1)  # (F, 7)
    sv = np.linalg.svd(M, compute_uv=False)  # (F, 6)
    good = sv[:, -1] > _RCOND * sv[:, 0]  # degenerate simplices: their neighbours carry it
    lam = np.zeros((F, 6))
    if good.any():
        lam[good] = np.einsum("fij,fj->fi", np.linalg.pinv(M[good]), rhs[good])
    g = lam[..., None] * np.einsum("fd,fmda->fma", a, dV[simplices])  # (F, 6, 2)
    slopes = np.zeros((F, n, 2))
    np.add.at(slopes, (np.arange(F)[:, None], simplices // k), g)
    return EpsilonModel(value, b, a, slopes)


def epsilon_bound(W, normals, rest_support=None) -> float:
    """An upper bound [N] on the signed epsilon of the wrenches W (.., 6) from unit
    directions ``normals`` (F, 6) (any unit vectors; the facet normals of hulls of
    similar sets make it tight):

        e(W) <= max(0, min_a h(a)),   h(a) = max_w a . w

    (when the origin is inside the hull, e is its inscribed radius, at most the support
    along any unit direction; else e < 0). ``rest_support``: (F,) supports along the
    normals of wrenches taken together with W (the max is over both). inf without
    normals."""
    a = np.asarray(normals, dtype=float).reshape(-1, 6)
    if a.shape[0] == 0:
        return np.inf
    h = (np.asarray(W, dtype=float).reshape(-1, 6) @ a.T).max(axis=0)
    if rest_support is not None:
        h = np.maximum(h, rest_support)
    return max(float(h.min()), 0.0)


class FacetStore:
    """Unit facet normals (F, 6) of the hulls built so far, the most recent ``limit``
    kept, for :func:`epsilon_bound` (a planner's pool of directions: the low facets of
    one set of contacts often bound another's epsilon exactly)."""

    def __init__(self, limit: int = 1024):
        self.limit = max(int(limit), 1)
        self.normals = np.zeros((0, 6))

    def add(self, normals) -> None:
        a = np.asarray(normals, dtype=float).reshape(-1, 6)
        if a.shape[0]:
            self.normals = np.concatenate([self.normals, a])[-self.limit :]

    def bound(self, W) -> float:
        """:func:`epsilon_bound` of W with the stored normals."""
        return epsilon_bound(W, self.normals)
