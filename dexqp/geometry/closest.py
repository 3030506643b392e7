"""Exact closest points of a triangle mesh, and a cheap bound on how far outside it a point is.

Closest point (:meth:`TriangleIndex.closest`). For a point x, ``u`` = the distance to the
nearest vertex (a KD-tree over the vertices) is at least the distance to the mesh. A face
f with centroid ``c_f`` and bounding radius ``r_f = max_k |V_k - c_f|`` lies in the ball
of radius ``r_f`` about ``c_f``, so its distance is at least ``|x - c_f| - r_f``; only the
faces with ``|x - c_f| - r_f <= u`` can hold the closest point, and a KD-tree over the
centroids lists those within ``u + max_f r_f``. Of these, the face lies in its plane (unit
normal ``n_f``) within ``r_f`` of ``c_f``: with ``h = n_f . (x - c_f)`` the height of x over
the plane and ``rho = sqrt(|x - c_f|^2 - h^2)`` the distance of its foot from ``c_f``,

    dist(x, face f)^2 >= h^2 + max(rho - r_f, 0)^2,

and only the faces where this bound is at most ``u`` are tested (about a third of those of
the sphere bound: a face seen from above is bounded by its height, not by
``|x - c_f| - r_f``). Each candidate's closest point is computed in closed form
(:func:`closest_bary`), and the nearest wins (ties: the lowest face index). The answer is
exact: every face that can be nearest is tested.

The triangle test and the selection are written per coordinate on flat arrays (the
closest point's coordinates ``q_x = b_0 a_x + b_1 b_x + b_2 c_x``, summed in that order),
the same arithmetic as the (m, 3) form, so the answers do not depend on how the
candidates are batched.

Outside bound (:meth:`TriangleIndex.outside_bound`). The mesh lies in every half-space
``a_i . y <= h_i``, ``h_i = max_k a_i . V_k``, of a fixed set of unit directions a_i
(:data:`BOUND_DIRECTIONS` of them, a Fibonacci sphere). A point with
``beta(x) = max_i (a_i . x - h_i) > 0`` is outside their intersection, a convex set that
holds the mesh, so its distance to the mesh is at least ``beta`` [m] and, for a closed
(watertight) mesh, it is outside the solid: its signed distance is at least ``beta``.
"""

from __future__ import annotations

import math
from itertools import chain

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["BOUND_DIRECTIONS", "TriangleIndex", "bound_directions", "closest_bary"]

#: number of directions of the outside bound's half-spaces: their spacing is about
#: ``sqrt(4 pi / N)`` = 13 degrees at 256, so the bound of a point at distance D from a
#: smooth convex object of radius R falls short of D by about ``(R + D) (1 - cos 6.5 deg)``,
#: 0.4 mm at R + D = 6 cm.
BOUND_DIRECTIONS = 256


def bound_directions(count: int = BOUND_DIRECTIONS) -> np.ndarray:
    """(count, 3) unit vectors spread over the sphere (the Fibonacci lattice: heights
    ``z_i = 1 - (2 i + 1) / count``, azimuths ``i * pi (3 - sqrt 5)``)."""
    i = np.arange(count, dtype=float)
    z = 1.0 - (2.0 * i + 1.0) / count
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    rho = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def _dot(a, b):
    """Per-column dot products of (3, m) arrays: ``a_x b_x + a_y b_y + a_z b_z``."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _dot3(a, b):
    """Per-column dot products of (e, 3, m) arrays over their coordinate axis, (e, m)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _closest_bary_columns(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (3, m) of the closest points of triangles T (3 corners, 3
    coordinates, m) to points X (3, m) (:func:`closest_bary`'s arithmetic, per column)."""
    a, b_, c = T[0], T[1], T[2]
    e1, e2 = b_ - a, c - a
    w = X - a
    d11, d12, d22 = _dot(e1, e1), _dot(e1, e2), _dot(e2, e2)
    r1, r2 = _dot(w, e1), _dot(w, e2)
    det = d11 * d22 - d12 * d12
    s = (d22 * r1 - d12 * r2) / det
    t = (d11 * r2 - d12 * r1) / det
    bary = np.stack([1.0 - s - t, s, t])
    outside = np.flatnonzero(~((bary[0] >= 0.0) & (bary[1] >= 0.0) & (bary[2] >= 0.0)))
    if outside.size:
        Xo, To = np.take(X, outside, axis=1), np.take(T, outside, axis=2)
        # the three edges (0, 1), (1, 2), (2, 0) at once: (edge, coordinate, point)
        P0 = To
        E = To[[1, 2, 0]] - P0
        W = Xo[None] - P0
        u = np.clip(_dot3(W, E) / _dot3(E, E), 0.0, 1.0)  # (3, k)
        R = Xo[None] - (P0 + u[:, None] * E)
        dist = _dot3(R, R)
        # the first of the nearest edges (a NaN of a degenerate edge never wins)
        k = np.argmin(np.where(np.isnan(dist), np.inf, dist), axis=0)
        U = u[k, np.arange(outside.size)]
        V = 1.0 - U
        bary[:, outside] = np.stack(
            [
                np.where(k == 0, V, np.where(k == 2, U, 0.0)),
                np.where(k == 0, U, np.where(k == 1, V, 0.0)),
                np.where(k == 1, U, np.where(k == 2, V, 0.0)),
            ]
        )
    return bary / ((bary[0] + bary[1]) + bary[2])


def closest_bary(tri: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(m, 3) barycentric coordinates of the points of triangles tri (m, 3, 3) closest to x (m, 3).

    Solves the 2 x 2 normal equations in the triangle's plane
    (``e1 = b - a``, ``e2 = c - a``, ``w = x - a``;
    ``[e1.e1 e1.e2; e1.e2 e2.e2] (s, t) = (w.e1, w.e2)``, ``b = (1 - s - t, s, t)``);
    when the plane's foot lies outside the triangle, the best of the three clamped edge
    projections (``u = clip((x - p0).e / e.e, 0, 1)``, the first of equal ones).
    """
    tri = np.asarray(tri, dtype=float).reshape(-1, 3, 3)
    x = np.asarray(x, dtype=float).reshape(-1, 3)
    return _closest_bary_columns(tri.transpose(1, 2, 0), x.T).T


class TriangleIndex:
    """The search structures of one mesh (module docstring): vertices (V, 3) [m], faces
    (F, 3), a length scale [m] for the round-off slack (``1e-12`` of it)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, length_scale: float):
        self.vertices = np.asarray(vertices, dtype=float)
        self.faces = np.asarray(faces, dtype=np.int64)
        tri = self.vertices[self.faces]  # (F, 3, 3)
        cen = tri.mean(axis=1)
        self.centroids = np.ascontiguousarray(cen)
        self.radii = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)  # (F,) [m]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        self.normals = np.ascontiguousarray((n / np.where(length > 0, length, 1.0)).T)  # (3, F)
        self.max_radius = float(self.radii.max())
        self.columns = np.ascontiguousarray(tri.transpose(1, 2, 0))  # (3, 3, F)
        self.vertex_tree = cKDTree(self.vertices)
        self.centroid_tree = cKDTree(cen)
        self.slack = 1e-12 * float(length_scale)
        self._planes = None

    def closest(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest mesh points of points (m, 3) [m]: (q (m, 3) [m], face (m,), bary (m, 3))."""
        x = np.atleast_2d(np.asarray(points, dtype=float)).reshape(-1, 3)
        owner, cand, b, q, d2 = self.near_faces(x)
        order = np.lexsort((d2, owner))  # by point, then distance (then face: cand sorted)
        first = order[np.searchsorted(owner[order], np.arange(len(x)))]
        return q[:, first].T, cand[first], b[:, first].T

    def near_faces(self, x: np.ndarray):
        """The faces that can hold the closest point of each of the points x (m, 3) (the
        bounds of the module docstring): (owner (c,) the point's row, face (c,), bary
        (3, c), closest point on the face (3, c) [m], squared distance (c,) [m^2])."""
        m = len(x)
        ub, _ = self.vertex_tree.query(x)  # (m,) [m]
        lists = self.centroid_tree.query_ball_point(
            x, ub + self.max_radius + self.slack, return_sorted=True
        )
        counts = np.fromiter(map(len, lists), dtype=np.int64, count=m)
        cand = np.fromiter(chain.from_iterable(lists), dtype=np.int64, count=int(counts.sum()))
        owner = np.repeat(np.arange(m), counts)
        X = np.take(x.T, owner, axis=1)  # (3, c), contiguous (a fancy index is not)
        dc = X - np.take(self.centroids.T, cand, axis=1)
        h = _dot(dc, np.take(self.normals, cand, axis=1))
        h2 = h * h
        rho = np.sqrt(np.maximum(_dot(dc, dc) - h2, 0.0))
        lateral = np.maximum(rho - self.radii[cand], 0.0)
        keep = np.sqrt(h2 + lateral * lateral) <= ub[owner] + self.slack
        cand, owner = cand[keep], owner[keep]
        X = np.take(X, np.flatnonzero(keep), axis=1)
        T = np.take(self.columns, cand, axis=2)  # (3, 3, c)
        b = _closest_bary_columns(T, X)
        q = (b[0] * T[0] + b[1] * T[1]) + b[2] * T[2]  # (3, c)
        r = X - q
        return owner, cand, b, q, _dot(r, r)

    def outside_bound(self, points) -> np.ndarray:
        """(m,) ``beta(x) = max_i (a_i . x - h_i)`` [m] (module docstring): where positive,
        the point is outside the bounding half-spaces by at least that much."""
        if self._planes is None:
            a = bound_directions()
            self._planes = (a, (self.vertices @ a.T).max(axis=0))
        a, h = self._planes
        x = np.atleast_2d(np.asarray(points, dtype=float)).reshape(-1, 3)
        return (x @ a.T - h).max(axis=1)
