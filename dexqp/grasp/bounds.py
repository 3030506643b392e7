"""A true upper bound of what one contact anywhere on a surface can transmit along each task axis.

Contribution of a contact. With the task directions ``D_j = (d_f, d_m)`` (unit 6-vectors:
the twelve axes of :data:`dexqp.grasp.wrench_set.DIRECTIONS` unless a larger set is asked
for) and a primitive wrench ``w = [f ; r x f / rho]``
(``r = p - c``), ``D_j . w = f . g_j(p)`` with

    g_j(p) = d_f + (d_m x r) / rho                                             (3,)

(scalar triple product). The pyramid's edges ``f_e = -n + mu u_e`` (``u_e`` unit tangents,
:mod:`dexqp.grasp.contact`) lie on the circle ``S(n) = {-n + mu u : u . n = 0, |u| = 1}``,
so whatever the frame (the rotation of the pyramid about the normal) and whatever ``k``,

    c_j(p) = max(0, max_e f_e . g_j) <= c*_j(p) = max(0, -n . g_j + mu |P_n g_j|)   [N]

with ``P_n = I - n n^T``; ``c*`` is the contribution maximised over the pyramid's rotation
about the normal (equal to it when an edge points along ``P_n g_j``). For a soft finger
(torsional friction ``gamma`` [m], :mod:`dexqp.grasp.soft_contact`) the generators add
``s gamma n / rho`` (s = +-1) to the moment, so ``c*`` gains ``gamma |d_m . n| / rho``.

Resolution. A bound over the whole surface from finitely many points needs how much
``c*`` can change between them. Cover the surface by cells ``Z`` (each with a reference
point ``q`` and normal ``n_q``) such that every point ``p`` of the cell has

    angle(n(p), n_q) <= theta_Z,      |p - q| <= d_Z.

Then, writing ``s = sqrt(1 + mu^2) = |v|`` for ``v in S(n)``: ``S(n(p)) = R S(n_q)`` for the
minimal rotation R taking ``n_q`` to ``n(p)`` (angle theta), and ``|R v - v| <= 2 sin(theta/2)
s``; the support of ``S(n)`` is s-Lipschitz in g; ``|g_j(p) - g_j(q)| <= |p - q| / rho`` and
``|g_j(p)| <= G_Zj = (|d_m x r_q| + d_Z) / rho`` (``G = 1`` for a force axis). So

    c*_j(p) <= c*_j(q) + e_Zj,
    e_Zj = s (2 sin(theta_Z / 2) G_Zj + d_Z / rho [moment axes]) + gamma 2 sin(theta_Z / 2) / rho
                                                                   [soft fingers, moment axes]

For a general unit direction (both halves nonzero) the same argument gives
``|g_j(p) - g_j(q)| <= |d_m| |p - q| / rho``, ``G_Zj = |d_f| + (|d_m x r_q| + |d_m| d_Z) /
rho`` and ``e_Zj = s (2 sin(theta_Z / 2) G_Zj + |d_m| d_Z / rho) + gamma |d_m| 2 sin(theta_Z /
2) / rho``, which is the formula above on the axes (``|d_f|, |d_m|`` in {0, 1}).

and ``best_j = max_Z (c*_j(q_Z) + e_Zj)`` is an upper bound of ``c_j`` over the surface
(the "resolution term" is ``e``). The cells, per surface (:func:`surface_cells`):

- sphere: the Voronoi cells of an area-uniform sample (N = ``count``) on the sphere,
  exactly: the sample's convex hull is the spherical Delaunay triangulation, each facet's
  outward plane normal is its circumcentre, and the farthest point of a Voronoi cell from
  its site is one of its vertices, so ``theta_i`` = the largest angular circumradius of the
  facets around point i and ``d_i = 2 R sin(theta_i / 2)``;
- ellipsoid ``x = c + A u`` (A = rotation diag(radii), u on the unit sphere): the same cells
  of the sample's preimages u; the image of an arc of angle h is a curve of length
  ``<= r_max h`` along which the normal turns at most ``kappa_max = r_max / r_min^2`` per
  metre, so ``theta_i = min(pi, kappa_max r_max h_i)`` and ``d_i = 2 r_max sin(h_i / 2)``;
- capped cylinder: a grid in (azimuth, height) on the side (the normal turns by the
  azimuth span), polar cells on the flat caps (constant normal); each cell's
  ``d`` is its largest distance to a corner, plus the outer arc's sagitta on the caps;
- mesh (planar faces with interpolated vertex normals, the planner's sites): every face
  split into ``m^2`` sub-triangles (``m`` such that about ``count`` sub-triangles cover the
  mesh, at least 1); the interpolated normal is linear before normalisation, so on a
  sub-triangle it stays in the spherical hull of its corners' normals, within the
  largest angle ``theta`` from the centroid's normal (when ``theta <= pi / 2``, else
  ``theta = pi``); ``d`` is the largest distance from the centroid to a corner;
- infinite cylinder: no finite cover; no bound (``+inf``).

Everything assumes exact arithmetic on the stored geometry; the tests compare with the
closed forms on a sphere.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from dexqp.cache import load_arrays, save_arrays
from dexqp.errors import InputError
from dexqp.grasp.wrench_set import DIRECTIONS

__all__ = [
    "DEFAULT_CELLS",
    "Cells",
    "SingleContactBound",
    "cell_excess",
    "WeightedBound",
    "weighted_bound",
    "rotation_max_contributions",
    "single_contact_bound",
    "surface_cells",
]

#: Default number of cells of the analytic surfaces (sample points on a sphere or an
#: ellipsoid, grid cells on a capped cylinder; meshes refine their faces instead, MESH_*).
#: Measured on a sphere of radius 5 cm, mu 0.5, rho = R: the bound exceeds the closed form
#: by 2% (forces) and 14% (moments) at 20000 points, built in 0.14 s.
DEFAULT_CELLS = 20000
#: the kind and format version of the bound's cache files (dexqp.cache)
CACHE_KIND = "contact-bound"
BOUND_VERSION = 1
_MEMORY: OrderedDict[str, object] = OrderedDict()
_MEMORY_SIZE = 64


@dataclass(frozen=True, eq=False)
class Cells:
    """A cover of a surface by cells (module docstring).

    Attributes:
        position: (M, 3) reference points q [m].
        normal: (M, 3) outward unit normals at q.
        angle: (M,) theta: every normal of the cell is within this angle of ``normal`` [rad].
        radius: (M,) d: every point of the cell is within this distance of q [m].
        method: how the cells were built ("voronoi", "ellipsoid-voronoi", "grid",
            "mesh-subdivision").
    """

    position: np.ndarray
    normal: np.ndarray
    angle: np.ndarray
    radius: np.ndarray
    method: str

    def __len__(self) -> int:
        return self.position.shape[0]


def rotation_max_contributions(
    position, normal, mu: float, center, rho: float, gamma=0.0, directions=None
):
    """``c*_j(p)`` (M, D) [N] (module docstring): each point's contribution to the
    ``directions`` (D, 6) (default the twelve of DIRECTIONS), maximised over the pyramid's
    rotation about the normal (any k)."""
    p = np.asarray(position, dtype=float).reshape(-1, 3)
    n = np.asarray(normal, dtype=float).reshape(-1, 3)
    r = p - np.asarray(center, dtype=float)
    D = DIRECTIONS if directions is None else np.asarray(directions, dtype=float)
    df, dm = D[:, :3], D[:, 3:]
    g = df[None, :, :] + np.cross(dm[None, :, :], r[:, None, :]) / rho  # (M, D, 3)
    ng = np.einsum("mi,mji->mj", n, g)
    gt = np.linalg.norm(g - ng[..., None] * n[:, None, :], axis=2)
    phi = -ng + mu * gt
    if gamma:
        phi = phi + float(gamma) * np.abs(n @ dm.T) / rho
    return np.maximum(phi, 0.0)


def cell_excess(cells: Cells, mu: float, center, rho: float, gamma=0.0, directions=None):
    """The resolution term ``e_Zj`` (M, D) [N] of every cell (module docstring) for the
    ``directions`` (D, 6) (default the twelve of DIRECTIONS)."""
    s = np.sqrt(1.0 + mu * mu)
    chord = 2.0 * np.sin(0.5 * np.minimum(cells.angle, np.pi))[:, None]  # (M, 1)
    d = cells.radius[:, None]
    r = cells.position - np.asarray(center, dtype=float)
    if directions is None:  # the axes: |d_f|, |d_m| in {0, 1}
        dm = DIRECTIONS[:, 3:]
        lever = np.linalg.norm(np.cross(dm[None, :, :], r[:, None, :]), axis=2)  # |d_m x r|
        moment = np.any(dm != 0, axis=1)[None, :]
        G = np.where(moment, (lever + d) / rho, 1.0)
        e = s * (chord * G + np.where(moment, d / rho, 0.0))
        if gamma:
            e = e + np.where(moment, float(gamma) * chord / rho, 0.0)
        return e
    D = np.asarray(directions, dtype=float)
    nf, nm = np.linalg.norm(D[:, :3], axis=1)[None, :], np.linalg.norm(D[:, 3:], axis=1)[None, :]
    lever = np.linalg.norm(np.cross(D[None, :, 3:], r[:, None, :]), axis=2)  # |d_m x r|
    G = nf + (lever + nm * d) / rho
    e = s * (chord * G + nm * d / rho)
    if gamma:
        e = e + float(gamma) * nm * chord / rho
    return e


# -- the cells of each surface -------------------------------------------------------------
def _voronoi_radii(unit: np.ndarray) -> np.ndarray:
    """Per point of the unit sphere, the largest angular distance [rad] from it to a vertex
    of its spherical Voronoi cell (the circumcentres of its Delaunay facets)."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(unit)
    m, offset = hull.equations[:, :3], hull.equations[:, 3]
    m = m / np.linalg.norm(m, axis=1, keepdims=True)
    cos = np.einsum("fi,fi->f", m, unit[hull.simplices[:, 0]])
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    ang = np.where(offset < 0.0, ang, np.pi)  # a facet not facing away from 0: no claim
    radii = np.zeros(len(unit))
    for k in range(3):
        np.maximum.at(radii, hull.simplices[:, k], ang)
    used = np.zeros(len(unit), bool)
    used[hull.simplices.ravel()] = True
    if not used.all():  # a point inside the hull (duplicate): its own cell is empty
        radii[~used] = 0.0
    return radii


def _sample(surface, count: int, seed: int):
    from dexqp.grasp.object_model import ObjectModel

    return ObjectModel.build(surface, count, seed).sample


def _sphere_cells(surface, count: int, seed: int) -> Cells:
    sample = _sample(surface, count, seed)
    unit = (sample.position - surface.center) / surface.radius
    h = _voronoi_radii(unit / np.linalg.norm(unit, axis=1, keepdims=True))
    d = 2.0 * surface.radius * np.sin(0.5 * h)
    return Cells(sample.position, sample.normal, h, d, "voronoi")


def _ellipsoid_cells(surface, count: int, seed: int) -> Cells:
    sample = _sample(surface, count, seed)
    u = ((sample.position - surface.center) @ surface.R) / surface.radii
    h = _voronoi_radii(u / np.linalg.norm(u, axis=1, keepdims=True))
    rmax, rmin = float(surface.radii.max()), float(surface.radii.min())
    theta = np.minimum(np.pi, (rmax / rmin**2) * rmax * h)
    d = 2.0 * rmax * np.sin(0.5 * h)
    return Cells(sample.position, sample.normal, theta, d, "ellipsoid-voronoi")


def _cylinder_cells(surface, count: int) -> Cells:
    R, h = surface.radius, surface.height
    step = np.sqrt(surface.area() / count)
    n_phi = max(8, int(np.ceil(2.0 * np.pi * R / step)))
    n_z = max(1, int(np.ceil(h / step)))
    n_r = max(1, int(np.ceil(R / step)))
    dphi = 2.0 * np.pi / n_phi
    phi = (np.arange(n_phi) + 0.5) * dphi
    # side: cells [phi +- dphi/2] x [z +- dz/2]; the normal turns by dphi / 2 at most
    dz = h / n_z
    z = -0.5 * h + (np.arange(n_z) + 0.5) * dz
    P, Z = np.meshgrid(phi, z, indexing="ij")
    side = np.stack([R * np.cos(P), R * np.sin(P), Z], axis=-1).reshape(-1, 3)
    side_n = np.stack([np.cos(P), np.sin(P), 0 * P], axis=-1).reshape(-1, 3)
    side_d = np.full(len(side), np.hypot(2.0 * R * np.sin(0.25 * dphi), 0.5 * dz))
    side_a = np.full(len(side), 0.5 * dphi)
    # caps: annular sectors [r0, r1] x [phi +- dphi/2], constant normal
    r0 = np.arange(n_r) * (R / n_r)
    r1 = r0 + R / n_r
    rm = 0.5 * (r0 + r1)
    PH, RM = np.meshgrid(phi, rm, indexing="ij")
    _, R0 = np.meshgrid(phi, r0, indexing="ij")
    _, R1 = np.meshgrid(phi, r1, indexing="ij")
    corners = [(R0, -0.5 * dphi), (R0, 0.5 * dphi), (R1, -0.5 * dphi), (R1, 0.5 * dphi)]
    dist = [np.sqrt(RM**2 + rc**2 - 2.0 * RM * rc * np.cos(a)) for rc, a in corners]
    cap_d = (np.maximum.reduce(dist) + R1 * (1.0 - np.cos(0.5 * dphi))).reshape(-1)
    disc = np.stack([RM * np.cos(PH), RM * np.sin(PH)], axis=-1).reshape(-1, 2)
    pos, nrm, ang, rad = [side], [side_n], [side_a], [side_d]
    for sign in (1.0, -1.0):
        pos.append(np.column_stack([disc, np.full(len(disc), sign * 0.5 * h)]))
        nrm.append(np.tile([0.0, 0.0, sign], (len(disc), 1)))
        ang.append(np.zeros(len(disc)))
        rad.append(cap_d)
    local, local_n = np.concatenate(pos), np.concatenate(nrm)
    world = surface._world(local)
    normal = local_n @ surface.R.T
    return Cells(world, normal, np.concatenate(ang), np.concatenate(rad), "grid")


def _triangle_cells(P: np.ndarray, Nt: np.ndarray):
    """Cells of flat triangles with corners P (M, 3, 3) [m] and linearly interpolated
    (unnormalised) corner normals Nt (M, 3, 3): (reference points, unit normals, theta, d)."""
    ref = P.mean(axis=1)
    nref = Nt.mean(axis=1)
    nref = nref / np.linalg.norm(nref, axis=1, keepdims=True)
    nc = Nt / np.linalg.norm(Nt, axis=2, keepdims=True)
    theta = np.arccos(np.clip(np.einsum("mcx,mx->mc", nc, nref), -1.0, 1.0)).max(axis=1)
    theta = np.where(theta <= 0.5 * np.pi, theta, np.pi)
    d = np.linalg.norm(P - ref[:, None, :], axis=2).max(axis=1)
    return ref, nref, theta, d


def _split(A: np.ndarray) -> np.ndarray:
    """Each triangle (M, 3, 3) split into four at its edge midpoints (4M, 3, 3)."""
    a, b, c = A[:, 0], A[:, 1], A[:, 2]
    ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
    parts = [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
    return np.concatenate([np.stack(t, axis=1) for t in parts])


#: mesh refinement: stop when every kept cell's bound is within this of the best
#: reference point [N], or after this many halvings, or beyond this many cells
MESH_TOL, MESH_LEVELS, MESH_MAX_CELLS = 5e-3, 10, 150_000


def _mesh_bound(surface, mu, center, rho, gamma, directions=None):
    """(best, sampled, cells) on a mesh by branch and bound over its faces (module
    docstring): a triangle whose bound ``c* + e`` exceeds the best reference value of
    some direction is split in four; the others are settled."""
    V = np.asarray(surface.vertices, dtype=float)
    F = np.asarray(surface.faces)
    P, Nt = V[F], np.asarray(surface.vertex_normals, dtype=float)[F]
    m = 12 if directions is None else len(directions)
    settled = np.zeros(m)
    lb = np.zeros(m)
    used = 0
    for level in range(MESH_LEVELS + 1):
        ref, nref, theta, d = _triangle_cells(P, Nt)
        cells = Cells(ref, nref, theta, d, "mesh-refinement")
        c = rotation_max_contributions(ref, nref, mu, center, rho, gamma, directions)
        ub = c + cell_excess(cells, mu, center, rho, gamma, directions)
        used += len(ref)
        lb = np.maximum(lb, c.max(axis=0))
        open_ = np.any(ub > lb + MESH_TOL, axis=1)
        settled = np.maximum(settled, ub[~open_].max(axis=0, initial=0.0))
        if not open_.any() or level == MESH_LEVELS or used + 4 * open_.sum() > MESH_MAX_CELLS:
            return np.maximum(settled, ub[open_].max(axis=0, initial=0.0)), lb, used
        P, Nt = _split(P[open_]), _split(Nt[open_])
    raise AssertionError("unreachable")


def surface_cells(surface, count: int = DEFAULT_CELLS, seed: int = 0) -> Cells | None:
    """The cells of ``surface`` (module docstring), about ``count`` of them; None for a
    surface without a finite cover (the infinite cylinder) or of an unknown kind."""
    if int(count) != count or count < 4:
        raise InputError("count", "an integer >= 4", count)
    count = int(count)
    kind = getattr(surface, "kind", None)
    if kind == "sphere":
        return _sphere_cells(surface, count, seed)
    if kind == "ellipsoid":
        return _ellipsoid_cells(surface, count, seed)
    if kind == "cylinder":
        return _cylinder_cells(surface, count)
    return None


@dataclass(frozen=True)
class SingleContactBound:
    """The best single contact of a surface, per task direction (module docstring).

    Attributes:
        best: (D,) upper bound of ``c_j`` over the whole surface [N], per direction (the
            twelve axes unless other directions were asked for)
            (``max_Z c*_j(q_Z) + e_Zj``; ``+inf`` without cells).
        sampled: (D,) ``max_Z c*_j(q_Z)`` [N], the best reference point (a lower bound of
            the rotation-maximised contribution, no resolution term).
        resolution: (D,) ``best - sampled`` [N], what the resolution term adds.
        cells: number of cells; method: how they were built ("none" without cells).
        time_s: time to build the cells and the bound [s].
    """

    best: np.ndarray
    sampled: np.ndarray
    resolution: np.ndarray
    cells: int
    method: str
    time_s: float


def single_contact_bound(
    surface,
    mu: float,
    center,
    rho: float,
    gamma: float = 0.0,
    count: int = DEFAULT_CELLS,
    seed: int = 0,
    directions=None,
) -> SingleContactBound:
    """The upper bound of one contact's contribution anywhere on ``surface`` (module
    docstring), for friction ``mu``, centre ``c`` [m], torque scale ``rho`` [m] and
    torsional friction ``gamma`` [m] (0: hard contacts), along ``directions`` (D, 6) unit
    vectors (default: the twelve of DIRECTIONS); valid for every pyramid size k and
    tangent frame.

    A property of the object and the contact model, like the augmented object model: it
    is computed once per (surface content, mu, c, rho, gamma, count, seed, directions) and kept in
    memory, and for a mesh also on disk (:mod:`dexqp.cache`, ``contact-bound-<key>.npz``);
    ``time_s`` is the time of the computation it came from."""
    if directions is not None:
        directions = np.asarray(directions, dtype=float).reshape(-1, 6)
    key = _bound_key(surface, mu, center, rho, gamma, count, seed, directions)
    hit = _MEMORY.get(key)
    if hit is not None:
        _MEMORY.move_to_end(key)
        return hit
    mesh = getattr(surface, "kind", None) == "mesh"
    data = load_arrays(CACHE_KIND, key, BOUND_VERSION) if mesh else None
    expected = 12 if directions is None else directions.shape[0]
    if data is not None and not _bound_is_sound(data, expected):
        data = None  # wrong shapes or values: rebuilt
    if data is not None:
        found = SingleContactBound(
            data["best"],
            data["sampled"],
            data["resolution"],
            int(data["cells"]),
            str(data["method"]),
            float(data["time_s"]),
        )
    else:
        found = _single_contact_bound(surface, mu, center, rho, gamma, count, seed, directions)
        if mesh:
            save_arrays(
                CACHE_KIND,
                key,
                BOUND_VERSION,
                {
                    "best": found.best,
                    "sampled": found.sampled,
                    "resolution": found.resolution,
                    "cells": np.int64(found.cells),
                    "method": np.str_(found.method),
                    "time_s": np.float64(found.time_s),
                },
            )
    _MEMORY[key] = found
    while len(_MEMORY) > _MEMORY_SIZE:
        _MEMORY.popitem(last=False)
    return found


def _bound_is_sound(data: dict, count: int) -> bool:
    """Whether a bound read from disk has (count,) arrays (one entry per direction: twelve
    for the axes) without NaN, and a valid count of cells."""
    try:
        for name in ("best", "sampled", "resolution"):
            a = data[name]
            if a.shape != (count,) or a.dtype.kind != "f" or np.any(np.isnan(a)):
                return False
        return int(data["cells"]) >= 0 and np.isfinite(float(data["time_s"]))
    except (KeyError, TypeError, ValueError):
        return False


def _bound_key(surface, mu, center, rho, gamma, count, seed, directions=None) -> str:
    """SHA-256 of the surface's content (a mesh's content key, else its parameters), the
    contact parameters, the directions (when not the default twelve) and
    :data:`BOUND_VERSION`."""
    ident = surface.cache_key if getattr(surface, "kind", None) == "mesh" else surface.describe()
    c = [float(x) for x in np.asarray(center, dtype=float).reshape(3)]
    parts = [BOUND_VERSION, ident, float(mu), c, float(rho), float(gamma), int(count), int(seed)]
    if directions is not None:
        parts.append(np.asarray(directions, dtype=float).tolist())
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _single_contact_bound(
    surface, mu, center, rho, gamma, count, seed, directions=None
) -> SingleContactBound:
    t0 = time.perf_counter()
    if getattr(surface, "kind", None) == "mesh":
        best, sampled, used = _mesh_bound(surface, mu, center, rho, gamma, directions)
        return SingleContactBound(
            best, sampled, best - sampled, used, "mesh-refinement", time.perf_counter() - t0
        )
    cells = surface_cells(surface, count, seed)
    if cells is None:
        inf = np.full(12 if directions is None else len(directions), np.inf)
        return SingleContactBound(inf, inf, inf, 0, "none", time.perf_counter() - t0)
    c = rotation_max_contributions(cells.position, cells.normal, mu, center, rho, gamma, directions)
    e = cell_excess(cells, mu, center, rho, gamma, directions)
    best = (c + e).max(axis=0)
    sampled = c.max(axis=0)
    return SingleContactBound(
        best, sampled, best - sampled, len(cells), cells.method, time.perf_counter() - t0
    )


#: refinement of :func:`weighted_bound` on a mesh: at most this many halvings of a face,
#: and this many cells in all
WEIGHTED_LEVELS, WEIGHTED_MAX_CELLS = 12, 400_000


@dataclass(frozen=True)
class WeightedBound:
    """A bound of ``max_p sum_j w_j c*_j(p)`` over a surface (:func:`weighted_bound`).

    Attributes:
        upper: no contact of the surface has ``sum_j w_j c_j(p)`` above it (+inf without
            a cover).
        lower: the best reference point's ``sum_j w_j c*_j(q)`` (a value reached, for
            the rotation-maximised contribution).
        cells: cells evaluated.
    """

    upper: float
    lower: float
    cells: int


def weighted_bound(
    surface,
    weights,
    mu: float,
    center,
    rho: float,
    gamma: float = 0.0,
    target=None,
    count: int = DEFAULT_CELLS,
    seed: int = 0,
) -> WeightedBound:
    """An upper bound of one contact's weighted contribution ``sum_j w_j c_j(p)`` over
    the twelve axes (``weights`` (12,) >= 0), anywhere on ``surface``: ``max_Z
    sum_j w_j (c*_j(q_Z) + e_Zj)`` over a cover (module docstring; every point of cell Z
    has ``c_j <= c*_j(q_Z) + e_Zj`` along all twelve at once). On a mesh the faces are
    refined by branch and bound against ``target``: a cell whose bound is above it is
    split in four, until every cell is below it (then ``upper < target``), a reference
    point reaches it (``lower >= target``: the target is reached, up to the rotation
    relaxation), or :data:`WEIGHTED_LEVELS` / :data:`WEIGHTED_MAX_CELLS` is reached;
    without a target, the faces' own cells. The analytic surfaces use their fixed
    cells (:func:`surface_cells`)."""
    w = np.asarray(weights, dtype=float).reshape(12)
    if getattr(surface, "kind", None) != "mesh":
        cells = surface_cells(surface, count, seed)
        if cells is None:
            return WeightedBound(np.inf, 0.0, 0)
        c = rotation_max_contributions(cells.position, cells.normal, mu, center, rho, gamma)
        ub = (c + cell_excess(cells, mu, center, rho, gamma)) @ w
        return WeightedBound(float(ub.max()), float((c @ w).max()), len(cells))
    V = np.asarray(surface.vertices, dtype=float)
    F = np.asarray(surface.faces)
    P, Nt = V[F], np.asarray(surface.vertex_normals, dtype=float)[F]
    settled, lower, used = 0.0, 0.0, 0
    goal = np.inf if target is None else float(target)
    for level in range(WEIGHTED_LEVELS + 1):
        ref, nref, theta, d = _triangle_cells(P, Nt)
        cells = Cells(ref, nref, theta, d, "mesh-refinement")
        c = rotation_max_contributions(ref, nref, mu, center, rho, gamma)
        ub = (c + cell_excess(cells, mu, center, rho, gamma)) @ w
        used += len(ref)
        lower = max(lower, float((c @ w).max()))
        open_ = ub >= goal
        settled = max(settled, float(ub[~open_].max(initial=0.0)))
        stop = (
            not open_.any()
            or lower >= goal
            or level == WEIGHTED_LEVELS
            or used + 4 * int(open_.sum()) > WEIGHTED_MAX_CELLS
        )
        if stop:
            return WeightedBound(max(settled, float(ub[open_].max(initial=0.0))), lower, used)
        P, Nt = _split(P[open_]), _split(Nt[open_])
    raise AssertionError("unreachable")
