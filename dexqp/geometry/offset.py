"""The contact a fingertip of radius r makes with a faceted solid: the mesh's offset surface.

A fingertip is a ball of radius ``r`` [m]. Touching the solid bounded by a triangle mesh
M, its centre ``c`` lies on the offset surface

    O_r = { c : d(c, M) = r }                  (the boundary of the solid's Minkowski sum
                                               with the ball of radius r)

which is a parallel copy of each face, a cylinder of radius r along each convex edge, a
sphere of radius r at each convex vertex, and sharp where two offsets meet over a concave
crease. The contact point is the mesh point closest to the centre and the contact normal
points from it to the centre:

    q(c) = closest point of M to c,    n(c) = (c - q) / |c - q|,   |c - q| = r.

This is exactly the normal a sphere touching the faceted solid gets in a simulator: the
face normal on a face, rotating around an edge between its two faces' normals, radial at a
vertex. It is continuous on the convex parts and jumps at concave creases (where the
fingertip really does jump from one face to the other).

:class:`OffsetMeshSurface` is the :class:`dexqp.geometry.surface.Surface` the planner sees
for a mesh with ``object.fingertip_radius = r > 0``. A site's ``position`` is the contact
point q (torques are taken about it), its ``normal`` n; the tangent coordinates
``s = (du, dv)`` [m] are those of the centre's displacement ``dc = du t1 + dv t2`` along
O_r. The closest feature of M to c (the face, edge or vertex carrying q) gives, with
``P = I - n n^T`` and ``P_perp`` the projector onto the tangent directions orthogonal to
the feature (face: 0; edge of unit direction e: ``w w^T``, ``w = n x e``; vertex: P),

    dn = K dc,    K = P_perp / r                                            [1/m]
    dq = (I - r K) dc                      (face: dc; edge: (e . dc) e; vertex: 0)

(the curvature tensor of O_r: 0 on a face, 1/r around an edge, 1/r in every direction at
a vertex). The tangent frame is the reference-axis field of
:func:`dexqp.geometry.surface.build_point` everywhere (continuous wherever n is), and the
reported curvatures are those of O_r.

Locating a point x: with q0 the closest mesh point, the centre is started at ``q0 + r u``
(u the unit direction from q0 to x when x lies outside, else the normal of q0's face) and
projected onto O_r by Newton's method on the distance, ``c <- q(c) + r (c - q(c)) / |c -
q(c)|`` (the distance's gradient is ``(c - q) / |c - q|``: one step on the convex parts,
a few at concave creases). The retraction :meth:`OffsetMeshSurface.move` walks the centre:
substeps of at most ``r / 2`` along the tangent direction, each projected back onto O_r,
the direction carried into the new tangent plane (keeping its length).

Sample (:meth:`OffsetMeshSurface.sample`): area-uniform over the faces' parallel copies and
the convex edges' cylinders (area ``r theta_e L_e`` for an edge of length L_e whose faces'
normals differ by theta_e); the vertices' spheres (area of order ``r^2`` each) are left
out. Each point is projected onto O_r (so a face point whose ball would cut into a
concave crease becomes the crease's contact).
"""

from __future__ import annotations

import hashlib

import numpy as np

from dexqp.errors import InputError, NumericalError
from dexqp.geometry.closest import closest_bary
from dexqp.geometry.sampling import SurfaceSample, check_count, kronecker_sequence, triangle_points
from dexqp.geometry.surface import Surface, SurfacePoint, build_point

__all__ = ["OffsetMeshSurface", "MAX_FINGERTIP_RADIUS"]

#: a barycentric coordinate at or below this is zero: the closest point is on an edge or vertex
BARY_TOL = 1e-12
#: relative tolerance of the projection onto O_r: |d(c, M) - r| <= PROJECTION_TOL * r
PROJECTION_TOL = 1e-9
#: plain (vectorised) Newton steps before a point is handed to the crease solver
PLAIN_STEPS = 8
#: Newton steps of the crease solver before a projection is declared failed
MAX_PROJECTION_STEPS = 60
#: longest substep of a walk on O_r, in units of r
WALK_SUBSTEP = 0.5
#: the largest fingertip radius accepted [m] (a 5 cm fingertip is a palm)
MAX_FINGERTIP_RADIUS = 0.05


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(v @ v)


class OffsetMeshSurface(Surface):
    """A :class:`dexqp.geometry.mesh.MeshSurface` seen by a fingertip ball of radius r.

    Args:
        mesh: the MeshSurface (the faceted solid).
        radius: the fingertip radius r [m], in (0, :data:`MAX_FINGERTIP_RADIUS`].

    Sites' positions are contact points on the mesh, their normals the ball's contact
    normals (module docstring). ``site.patch`` is ``(face, bary, centre)``.
    """

    kind = "mesh"

    def __init__(self, mesh, radius: float):
        r = float(radius)
        if not np.isfinite(r) or r <= 0 or r > MAX_FINGERTIP_RADIUS:
            raise InputError(
                "object.fingertip_radius",
                f"a radius in (0, {MAX_FINGERTIP_RADIUS:g}] m (0 plans on the smooth mesh)",
                radius,
            )
        self.base = mesh
        self.radius = r
        # the attributes other layers read from a mesh surface
        self.file, self.scale, self.face_budget = mesh.file, mesh.scale, mesh.face_budget
        self.vertices, self.faces = mesh.vertices, mesh.faces
        self.face_normals = mesh.face_normals
        #: the mesh's smooth vertex normals: read by the single-contact bound
        #: (dexqp.grasp.bounds), which is the smooth mesh's (an approximation here)
        self.vertex_normals = mesh.vertex_normals
        self.warnings = mesh.warnings
        self.cache_source = mesh.cache_source
        self.memo: dict = {}
        h = hashlib.sha256(f"{mesh.cache_key}/offset {r!r}".encode())
        self._key = h.hexdigest()

    # -- properties -----------------------------------------------------------------------

    @property
    def cache_key(self) -> str:
        """SHA-256 (hex) of the mesh's content key and r (the sample cache's key)."""
        return self._key

    @property
    def mesh(self):
        """The faceted mesh as a ``trimesh.Trimesh``."""
        return self.base.mesh

    @property
    def watertight(self) -> bool:
        return self.base.watertight

    @property
    def length_scale(self) -> float:
        return self.base.length_scale

    def default_center_of_mass(self):
        return self.base.default_center_of_mass()

    def default_torque_scale(self, center) -> float:
        return self.base.default_torque_scale(center)

    def describe(self) -> dict:
        """The mesh's description with ``fingertip_radius`` r [m]."""
        return {**self.base.describe(), "fingertip_radius": self.radius}

    # -- the offset surface ---------------------------------------------------------------

    def project_centres(self, centres, strict: bool = True) -> tuple:
        """Points (m, 3) [m] moved onto O_r by Newton's method on the distance (module
        docstring): (centres c (m, 3), contact points q (m, 3), faces (m,), bary (m, 3)),
        and with ``strict=False`` a mask (m,) of the points that converged (a centre
        caught between faces facing each other closer than 2 r may not).

        Raises:
            NumericalError: a point at the mesh itself (no direction) or, when strict, no
                convergence.
        """
        c = np.array(np.atleast_2d(np.asarray(centres, dtype=float)).reshape(-1, 3))
        r = self.radius
        todo = np.arange(len(c))
        off = np.ones(len(c), dtype=bool)
        q = np.empty_like(c)
        face = np.empty(len(c), dtype=np.int64)
        bary = np.empty((len(c), 3))
        for _ in range(PLAIN_STEPS):
            qq, ff, bb = self.base.closest(c[todo])
            q[todo], face[todo], bary[todo] = qq, ff, bb
            v = c[todo] - qq
            d = np.linalg.norm(v, axis=1)
            if np.any(d <= 1e-12 * r):
                raise NumericalError("a fingertip centre on the mesh itself: no contact normal")
            inside = self._inside(v, ff, bb)
            v[inside] *= -1.0  # the outward direction from q
            d[inside] *= -1.0
            off = np.abs(d - r) > PROJECTION_TOL * r
            if not off.any():
                break
            sel = todo[off]
            c[sel] = qq[off] + (r / np.abs(d[off]))[:, None] * v[off]
            todo = sel
        if not off.any():
            todo = todo[:0]
        failed = []
        for i in todo:  # slow (a concave crease): the active-set Newton of _crease_point
            try:
                c[i], q[i], face[i], bary[i] = self._crease_point(c[i])
            except NumericalError:
                if strict:
                    raise
                failed.append(i)
        if strict:
            return c, q, face, bary
        ok = np.ones(len(c), dtype=bool)
        ok[failed] = False
        return c, q, face, bary, ok

    def _inside(self, v, faces, bary) -> np.ndarray:
        """(m,) whether points ``q + v`` lie inside the solid: v against the smooth normal
        ``sum_k b_k N_k`` at their closest points q (the face normal inside a face)."""
        corners = self.base.vertex_normals[self.faces[faces]]
        n = np.einsum("mk,mkx->mx", np.atleast_2d(bary), corners)
        nf = self.face_normals[faces]
        interior = np.all(np.atleast_2d(bary) > BARY_TOL, axis=1)
        n = np.where(interior[:, None], nf, n)
        return np.sum(np.atleast_2d(v) * n, axis=1) < 0

    def _face_distance(self, f: int, c: np.ndarray):
        """(signed distance [m], unit gradient) of c to the triangle f (negative below it)."""
        b = closest_bary(self.vertices[self.faces[f]][None], c[None])[0]
        v = c - b @ self.vertices[self.faces[f]]
        d = float(np.sqrt(v @ v))
        if self._inside(v[None], np.array([f]), b[None])[0]:
            return -d, -v / d
        return d, v / d

    def _crease_point(self, c: np.ndarray):
        """Projection of one point onto O_r where several faces are within r: Newton's
        method on the active faces' distances ``d_i(c + delta) = r`` (least-norm delta
        over the faces met so far within r; exact in one step where the closest points
        are inside the faces)."""
        r = self.radius
        active: list[int] = []
        for _ in range(MAX_PROJECTION_STEPS):
            qq, ff, bb = self.base.closest(c[None])
            v = c - qq[0]
            d = float(np.sqrt(v @ v))
            if d <= 1e-12 * r:
                raise NumericalError("a fingertip centre on the mesh itself: no contact normal")
            if self._inside(v[None], ff, bb)[0]:
                d = -d
            f0 = int(ff[0])
            if abs(d - r) <= PROJECTION_TOL * r:
                return c, qq[0], f0, bb[0]
            if f0 not in active:
                active = (active + [f0])[-3:]
            rows, rhs = [], []
            for f in active:
                df, g = self._face_distance(f, c)
                if df < r * (1.0 + 1e-6) or f == f0:
                    rows.append(g)
                    rhs.append(r - df)
            G, e = np.array(rows), np.array(rhs)
            delta = np.linalg.lstsq(G, e, rcond=1e-10)[0]
            if np.max(np.abs(G @ delta - e)) > PROJECTION_TOL * r:
                # faces facing each other (a groove narrower than the ball): climb the
                # distance along the mean of their gradients until every one reaches r
                a = G.mean(axis=0)
                na = float(np.sqrt(a @ a))
                if na < 0.1:
                    break
                u = a / na
                rate = G @ u
                delta = u * float(np.max(np.where(rate > 0.05, e / np.maximum(rate, 0.05), 0)))
            c = c + delta
        raise NumericalError(
            f"fingertip centre not projected onto the offset surface (r = {r:g} m) "
            f"in {MAX_PROJECTION_STEPS} steps"
        )

    def _start_centres(self, points) -> np.ndarray:
        """Centres ``q0 + r u`` to project, for points (m, 3) (module docstring)."""
        x = np.atleast_2d(np.asarray(points, dtype=float)).reshape(-1, 3)
        q0, f0, _ = self.base.closest(x)
        v = x - q0
        d = np.linalg.norm(v, axis=1)
        nf = self.face_normals[f0]
        outside = (d > 1e-9 * self.length_scale) & (np.sum(v * nf, axis=1) > 0)
        u = np.where(outside[:, None], v / np.where(d > 0, d, 1.0)[:, None], nf)
        return q0 + self.radius * u

    def curvature_tensors(self, normals, faces, bary) -> np.ndarray:
        """``K = P_perp / r`` (m, 3, 3) [1/m] of contacts with normals (m, 3) at (faces,
        bary) (module docstring): 0 in a face, ``w w^T / r`` on an edge, ``P / r`` at a
        vertex."""
        n = np.atleast_2d(normals)
        b = np.atleast_2d(bary)
        F = self.faces[np.atleast_1d(faces)]
        nz = b > BARY_TOL
        count = nz.sum(axis=1)
        K = np.zeros((len(n), 3, 3))
        vertex = count == 1
        P = np.eye(3) - n[:, :, None] * n[:, None, :]
        K[vertex] = P[vertex] / self.radius
        for i in np.flatnonzero(count == 2):
            a, bb = F[i][nz[i]]
            w = np.cross(n[i], self.vertices[bb] - self.vertices[a])
            w /= np.linalg.norm(w)
            K[i] = np.outer(w, w) / self.radius
        return K

    def _point(self, c, q, face, b) -> SurfacePoint:
        v = c - q
        n = v / np.sqrt(v @ v)
        K = self.curvature_tensors(n[None], np.array([face]), b[None])[0]
        Dp = np.eye(3) - self.radius * K  # dq = (I - r K) dc
        return build_point(
            q, n, K, Dp, K, None, self.length_scale, patch=(int(face), b.copy(), c.copy())
        )

    def point_at_centre(self, centre) -> SurfacePoint:
        """The contact of the fingertip centred at ``centre`` (3,) after projecting it onto O_r."""
        c, q, f, b = self.project_centres(np.asarray(centre, dtype=float).reshape(1, 3))
        return self._point(c[0], q[0], f[0], b[0])

    def locate_sample(self, position, normal) -> SurfacePoint:
        """The contact of a sample point (:meth:`sample`): the ball centred at
        ``position + r normal`` (so an edge's sample keeps its normal, which
        :meth:`locate` of the position alone would replace by a face's)."""
        c = np.asarray(position, dtype=float) + self.radius * np.asarray(normal, dtype=float)
        return self.point_at_centre(c)

    def centre_of(self, site: SurfacePoint) -> np.ndarray:
        """The fingertip centre of a site: its patch's, else ``position + r normal``."""
        patch = site.patch
        if isinstance(patch, tuple) and len(patch) == 3:
            return np.asarray(patch[2], dtype=float)
        return np.asarray(site.position, float) + self.radius * np.asarray(site.normal, float)

    # -- Surface --------------------------------------------------------------------------

    def project(self, points) -> np.ndarray:
        """Contact points (m, 3) of the fingertips located at points (m, 3) (:meth:`locate`)."""
        return self.project_centres(self._start_centres(points))[1]

    def locate(self, point) -> SurfacePoint:
        """The contact of the fingertip placed over the mesh point nearest ``point``."""
        x = np.asarray(point, dtype=float).reshape(1, 3)
        c, q, f, b, ok = self.project_centres(self._start_centres(x), strict=False)
        if not ok[0]:
            # started in a groove narrower than the ball: from the smooth normal, then from
            # the nearest vertices along their normals; the converged centre nearest x
            q0, f0, b0 = self.base.closest(x)
            n0 = self.base.normal_at(int(f0[0]), b0[0])
            k = min(16, len(self.vertices))
            _, near = self.base._index().vertex_tree.query(x[0], k=k)
            near = np.atleast_1d(near)
            starts = np.vstack(
                [
                    q0 + self.radius * n0,
                    self.vertices[near] + self.radius * self.base.vertex_normals[near],
                ]
            )
            c, q, f, b, ok = self.project_centres(starts, strict=False)
            if not ok.any():
                raise NumericalError(
                    f"no fingertip contact (r = {self.radius:g} m) found near {x[0].tolist()}"
                )
            i = int(np.flatnonzero(ok)[np.argmin(np.linalg.norm(q[ok] - x, axis=1))])
            c, q, f, b = c[i : i + 1], q[i : i + 1], f[i : i + 1], b[i : i + 1]
        return self._point(c[0], q[0], f[0], b[0])

    def move(self, site: SurfacePoint, ds) -> SurfacePoint:
        """Walk the centre ``|ds|`` [m] along O_r in the direction ``du t1 + dv t2``
        (substeps of at most ``r / 2``, each projected onto O_r); ``d q / d ds = site.dp``
        at ds = 0."""
        ds = np.asarray(ds, dtype=float).reshape(2)
        total = float(np.hypot(ds[0], ds[1]))
        if total == 0.0:
            return site
        c = self.centre_of(site)
        n = np.asarray(site.normal, dtype=float)
        d = ds[0] * site.t1 + ds[1] * site.t2
        steps = max(1, int(np.ceil(total / (WALK_SUBSTEP * self.radius))))
        h = total / steps
        q = f = b = None
        for _ in range(steps):
            d = d - (d @ n) * n
            nd = np.sqrt(d @ d)
            if nd <= 1e-300:
                break
            cc, qq, ff, bb, ok = self.project_centres((c + h * d / nd)[None], strict=False)
            if not ok[0]:
                break  # a groove narrower than the ball: the walk stops before it
            c, q, f, b = cc[0], qq[0], ff[0], bb[0]
            n = _unit(c - q)
        if q is None:
            return site
        return self._point(c, q, f, b)

    def sample(self, count: int, seed: int = 0) -> SurfaceSample:
        """Area-uniform contacts over the faces' parallel copies and the convex edges'
        cylinders (module docstring), projected onto O_r, framed as :meth:`locate` frames.

        A 3-D Kronecker sequence (u0, u1, u2): u0 picks the piece by the cumulative areas;
        in a face (u1, u2) give the point (:func:`dexqp.geometry.sampling.triangle_points`),
        on an edge's cylinder u1 the point along the edge and u2 the normal's angle
        between the two faces' normals.
        """
        count = check_count(count)
        m = self.base
        r = self.radius
        u = kronecker_sequence(count, 3, seed)
        a_f = np.asarray(m._model["face_areas"], dtype=float)
        ea, eb, nf, ng, theta, length = self._convex_edges()
        a_e = r * theta * length
        cum = np.cumsum(np.concatenate([a_f, a_e]))
        total = float(cum[-1])
        piece = np.minimum(np.searchsorted(cum, u[:, 0] * total, side="right"), len(cum) - 1)
        on_face = piece < len(a_f)
        c = np.empty((count, 3))
        fi = piece[on_face]
        b = triangle_points(u[on_face, 1], u[on_face, 2])
        p = np.einsum("nk,nkx->nx", b, self.vertices[self.faces[fi]])
        c[on_face] = p + r * self.face_normals[fi]
        e = piece[~on_face] - len(a_f)
        t = u[~on_face, 1][:, None]
        x = (1.0 - t) * self.vertices[ea[e]] + t * self.vertices[eb[e]]
        phi = (u[~on_face, 2] * theta[e])[:, None]
        # the normal rotated from n_f towards n_g by phi (slerp)
        sin_t = np.sin(theta[e])[:, None]
        n_e = (np.sin(theta[e][:, None] - phi) * nf[e] + np.sin(phi) * ng[e]) / sin_t
        c[~on_face] = x + r * n_e
        c, q, face, bary, ok = self.project_centres(c, strict=False)
        if not ok.all():  # the few centres caught in a groove: the sample's next points
            keep = np.flatnonzero(ok)
            fill = keep[np.arange(count - len(keep)) % max(len(keep), 1)]
            idx = np.concatenate([keep, fill])
            c, q, face, bary = c[idx], q[idx], face[idx], bary[idx]
        n = (c - q) / np.linalg.norm(c - q, axis=1, keepdims=True)
        K = self.curvature_tensors(n, face, bary)
        return SurfaceSample.from_geometry(q, n, K, self.length_scale, total, seed, False)

    def _convex_edges(self):
        """The mesh's convex manifold edges: (a, b) vertex indices, the two faces' normals
        n_f, n_g, the angle theta between them [rad] (in (1e-6, pi - 1e-6)) and the edge
        length [m]; memoised."""
        hit = self.memo.get("convex_edges")
        if hit is not None:
            return hit
        F, V, nbr, N = self.faces, self.vertices, self.base.neighbours, self.face_normals
        f, k = np.nonzero(nbr >= 0)
        g = nbr[f, k]
        keep = f < g  # each edge once
        f, k, g = f[keep], k[keep], g[keep]
        a, b = F[f, (k + 1) % 3], F[f, (k + 2) % 3]
        # the vertex of g not on the edge lies below f's plane at a convex edge
        opp = np.where((F[g] != a[:, None]) & (F[g] != b[:, None]), F[g], -1).max(axis=1)
        below = np.sum((V[opp] - V[a]) * N[f], axis=1) < 0
        cos = np.clip(np.sum(N[f] * N[g], axis=1), -1.0, 1.0)
        theta = np.arccos(cos)
        ok = below & (theta > 1e-6) & (theta < np.pi - 1e-6)
        length = np.linalg.norm(V[b] - V[a], axis=1)
        out = (a[ok], b[ok], N[f[ok]], N[g[ok]], theta[ok], length[ok])
        self.memo["convex_edges"] = out
        return out
