"""Triangle-mesh surfaces: smooth normals, estimated curvature, and walks along the mesh.

A :class:`MeshSurface` is a triangle mesh (object frame, metres) with the
"augmented object model" of the paper computed once per mesh content and cached
(see docs/mesh.md). With vertices ``V_k`` and, inside face f, barycentric
coordinates ``b`` (``b_k >= 0``, ``sum b_k = 1``, point ``p = sum_k b_k V_k``):

Normals. Per-vertex unit normals ``N_k`` are averages of the (outward oriented)
face normals with Max's weights (N. Max, "Weights for Computing Vertex Normals
from Facet Normals", 1999: exact for vertices on a sphere); inside a face they
are interpolated,

    n(b) = n~ / |n~|,   n~ = sum_k b_k N_k.

Curvature. Per-vertex tangent tensors ``K_k`` (3 x 3, ``dn = K dp``, a sphere
of radius R gives ``K = P / R``) are estimated by Rusinkiewicz's method
(S. Rusinkiewicz, "Estimating Curvatures and Their Derivatives on Triangle
Meshes", 3DPVT 2004): per face, the symmetric 2 x 2 second fundamental form II
is the least-squares solution of ``II (e_i . u, e_i . v) = (dN_i . u, dN_i . v)``
over the three edges ``e_i`` and the differences ``dN_i`` of the vertex normals
along them (face basis u, v); each face's tensor is rotated into each corner's
vertex tangent plane and averaged with mixed Voronoi corner areas (Meyer et al.,
2003). The same fit applied to the differences of the vertex tensors along the
edges gives the curvature derivative tensor ``C_k`` (the paper's section 4),
used by the per-vertex wrench table (:mod:`dexqp.grasp.object_model`). Inside a face

    K(b) = P (sum_k b_k K_k) P,   P = I - n n^T.

Local geometry at (f, b), for a tangent displacement ``v`` [m] of the site:

    Dp v = R v                       R: the rotation taking n to the face normal n_f
    db   = Gb R v                    Gb (3, 3): rows are the barycentric gradients [1/m]
    Dn v = P N^T Gb R v / |n~|       N (3, 3): rows N_k                           [1/m]
    DK v = dP Kb P + P Kb dP + P (sum_k db_k K_k) P,  dP = -(dn n^T + n dn^T)    [1/m^2]

``R`` (rather than the orthogonal projector onto the face plane) carries the
tangent plane of the interpolated normal isometrically onto the face plane, so
``|dp| = |ds|``: walks have the requested length and ``site.dp`` is orthonormal.

Retraction (:meth:`MeshSurface.move`): a straightest walk (Polthier & Schmies,
"Straightest Geodesics on Polyhedral Surfaces", 1998) of length ``|ds|``:
straight inside a face, unfolded about the shared edge into the next face
(keeping the angle to the edge), and through a vertex of total angle Theta
leaving at Theta / 2 from the incoming direction on either side. At a boundary
edge or boundary vertex of an open mesh the walk stops there.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from dexqp.cache import cache_directory, load_arrays, save_arrays
from dexqp.errors import InputError
from dexqp.geometry.closest import TriangleIndex
from dexqp.geometry.mesh_file import as_trimesh, read_mesh_file
from dexqp.geometry.sampling import SurfaceSample, check_count, kronecker_sequence, triangle_points
from dexqp.geometry.surface import POLE_TOL, REFERENCE_AXES, Surface, SurfacePoint, build_point

__all__ = [
    "CACHE_FORMAT_VERSION",
    "CACHE_STATS",
    "DEFAULT_FACE_BUDGET",
    "MAX_OBJECT_EXTENT",
    "MIN_OBJECT_EXTENT",
    "MeshSurface",
    "MeshTolerances",
    "MeshWarning",
    "TOL",
    "WalkResult",
    "cache_directory",
    "clear_memory_cache",
]

#: bump when the content or meaning of the cached arrays changes
CACHE_FORMAT_VERSION = 2
#: Default face budget of the planning model: a mesh with more faces is decimated to it
#: (quadric decimation, fast_simplification). Measured (icosphere, one core): the model
#: build costs about 50 us and 3.2 kB of peak memory per face (20480 faces: 1.2 s,
#: +68 MB; 327680: 22 s, +1.05 GB); at 100000 faces it is about 5 s and 0.4 GB, and the
#: mean edge of a 12 cm object is about 1 mm, a tenth of a fingertip. The task-file key
#: ``object.max_faces`` (or ``MeshSurface(..., face_budget=N)``) sets another.
DEFAULT_FACE_BUDGET = 100_000
#: Largest extent of an object any hand could hold [m]; beyond it a warning suggests
#: ``object.scale`` (a 4.5 cm object written in millimetres measures 45 m).
MAX_OBJECT_EXTENT = 1.0
#: Smallest extent of an object a fingertip can grasp [m] (fingertip pads are 1-2 cm wide);
#: below it a warning suggests ``object.scale``.
MIN_OBJECT_EXTENT = 0.005
#: a model build that has run longer than this reports each stage on stderr [s]
PROGRESS_AFTER_S = 2.0
#: counters of model builds and cache hits (tests and benchmarks read them)
CACHE_STATS = {"builds": 0, "memory_hits": 0, "disk_hits": 0, "disk_writes": 0}
_MEMORY_CACHE: OrderedDict[str, dict] = OrderedDict()
_MEMORY_CACHE_SIZE = 32
#: arrays of the model that are stored in the .npz cache file
_MODEL_ARRAYS = (
    "vertices",
    "faces",
    "face_normals",
    "face_areas",
    "vertex_normals",
    "curvature",
    "curvature_derivative",
    "bary_gradients",
    "neighbours",
    "corner_angles",
    "watertight",
    "center_mass",
    "min_altitude",
    "cleaning",
)
SUPPORTED_FORMATS = ("stl", "obj", "ply", "glb")


class MeshWarning(UserWarning):
    """A mesh that can be used, with a limitation the user must know (not watertight, ...)."""


@dataclass(frozen=True)
class MeshTolerances:
    """Tolerances of the mesh code, in one place.

    Attributes:
        vertex: a walk point with a barycentric coordinate >= 1 - vertex is at that vertex.
        wedge_nudge: fraction of a corner angle by which a direction leaving a vertex is kept
            off the corner's two edges (so the walk never runs along an edge into a loop).
        max_fan: faces visited around one vertex before the fan is declared non-manifold.
        crossing_factor: a walk may cross at most crossing_factor * (expected crossings + 10)
            faces, the expected count being ``|ds| / median smallest face altitude``.
    """

    vertex: float = 1e-9
    wedge_nudge: float = 1e-7
    max_fan: int = 512
    crossing_factor: int = 10


TOL = MeshTolerances()


@dataclass(frozen=True)
class WalkResult:
    """End of a walk on a mesh.

    Attributes:
        face: face index of the end point.
        bary: (3,) its barycentric coordinates in that face.
        length: length walked [m] (the sum of the straight in-face segments).
        path: (m, 3) the walk's corner points [m], start and end included.
        status: "complete", "boundary" (stopped at the edge of an open mesh) or
            "truncated" (crossing limit reached).
    """

    face: int
    bary: np.ndarray
    length: float
    path: np.ndarray
    status: str


# ----------------------------------------------------------------------------- cache


def clear_memory_cache() -> None:
    """Forget every model held in memory (the disk cache is left alone)."""
    _MEMORY_CACHE.clear()


def _content_key(vertices: np.ndarray, faces: np.ndarray, budget: int) -> str:
    """SHA-256 of the cache format version, the vertex (float64) and face (int64) arrays,
    and the face budget when the mesh has more faces than it (it is decimated then)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    h = hashlib.sha256()
    over = f"/budget {budget}" if len(f) > budget else ""
    h.update(f"dexqp-mesh-model/{CACHE_FORMAT_VERSION}/{v.shape}/{f.shape}{over}".encode())
    h.update(v.tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


def _model_is_sound(m: dict) -> bool:
    """Whether a model read from disk has the shapes, dtypes and finite values of
    :func:`_build_model`'s, and face and vertex normals that are its faces' (recomputed
    to 1e-9: so not, e.g., negated)."""
    try:
        V, F = m["vertices"], m["faces"]
        nV, nF = len(V), len(F)
        shapes = {
            "vertices": ((nV, 3), "f"),
            "faces": ((nF, 3), "i"),
            "face_normals": ((nF, 3), "f"),
            "face_areas": ((nF,), "f"),
            "vertex_normals": ((nV, 3), "f"),
            "curvature": ((nV, 3, 3), "f"),
            "curvature_derivative": ((nV, 3, 3, 3), "f"),
            "bary_gradients": ((nF, 3, 3), "f"),
            "neighbours": ((nF, 3), "i"),
            "corner_angles": ((nF, 3), "f"),
            "watertight": ((), "b"),
            "center_mass": ((3,), "f"),
            "min_altitude": ((), "f"),
            "cleaning": ((3,), "i"),
        }
        for name, (shape, kind) in shapes.items():
            a = m[name]
            if a.shape != shape or a.dtype.kind != kind:
                return False
            if kind == "f" and name != "center_mass" and not np.all(np.isfinite(a)):
                return False
        if nF == 0 or F.min() < 0 or F.max() >= nV:
            return False
        given, kept, closed = (int(x) for x in m["cleaning"])
        if not nF <= kept <= given or closed not in (0, 1):
            return False
        if m["neighbours"].min() < -1 or m["neighbours"].max() >= nF:
            return False
        if bool(m["watertight"]) and not np.all(np.isfinite(m["center_mass"])):
            return False
        tri = V[F]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # 2 a_f n_f
        if not np.allclose(_normalize(cross), m["face_normals"], rtol=0.0, atol=1e-9):
            return False
        # the vertex normals are those of the faces (recomputed: O(F), as built)
        N = _vertex_normals(tri, F.ravel(), nV)
        return bool(np.allclose(N, m["vertex_normals"], rtol=0.0, atol=1e-9))
    except (KeyError, IndexError, TypeError, ValueError):
        return False


def _load_disk(key: str) -> dict | None:
    data = load_arrays("mesh", key, CACHE_FORMAT_VERSION)
    if data is None or any(name not in data for name in _MODEL_ARRAYS):
        return None
    model = {name: data[name] for name in _MODEL_ARRAYS}
    return model if _model_is_sound(model) else None


def _save_disk(key: str, model: dict) -> None:
    arrays = {name: model[name] for name in _MODEL_ARRAYS}
    if save_arrays("mesh", key, CACHE_FORMAT_VERSION, arrays):
        CACHE_STATS["disk_writes"] += 1


def _model_for(
    vertices: np.ndarray, faces: np.ndarray, budget: int, name: str
) -> tuple[str, dict, str]:
    """(key, model, source) with source "memory", "disk" or "built"."""
    key = _content_key(vertices, faces, budget)
    model = _MEMORY_CACHE.get(key)
    if model is not None:
        _MEMORY_CACHE.move_to_end(key)
        CACHE_STATS["memory_hits"] += 1
        return key, model, "memory"
    model = _load_disk(key)
    source = "disk"
    if model is None:
        model = _build_model(vertices, faces, budget, _Progress(name, len(faces)))
        CACHE_STATS["builds"] += 1
        if len(model["faces"]) == 0:  # nothing left after cleaning: not cached, rejected
            return key, model, "built"
        _save_disk(key, model)
        source = "built"
    else:
        CACHE_STATS["disk_hits"] += 1
    for arr in model.values():  # shared by every instance with this content: read-only
        arr.setflags(write=False)
    _MEMORY_CACHE[key] = model
    while len(_MEMORY_CACHE) > _MEMORY_CACHE_SIZE:
        _MEMORY_CACHE.popitem(last=False)
    return key, model, source


# ----------------------------------------------------------------------------- geometry helpers


def _normalize(v: np.ndarray) -> np.ndarray:
    """Rows of v scaled to unit length (zero rows stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) taking unit vectors a to b by the smallest angle.

    ``R = I - (a + b)(a + b)^T / (1 + a.b) + 2 b a^T``; where ``a.b <= -1 + 1e-9``
    (opposite vectors, no unique rotation) the identity is returned.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = np.sum(a * b, axis=-1)[..., None, None]
    s = a + b
    ok = c > -1.0 + 1e-9
    denom = np.where(ok, 1.0 + c, 1.0)
    eye = np.broadcast_to(np.eye(3), s.shape[:-1] + (3, 3))
    R = eye - s[..., :, None] * s[..., None, :] / denom + 2.0 * b[..., :, None] * a[..., None, :]
    return np.where(ok, R, eye)


def _tangent_bases(normals: np.ndarray) -> np.ndarray:
    """(m, 3, 2) orthonormal tangent bases [e1 e2] with e1 = P a / |P a| (surface.py's axes)."""
    a = np.where(
        (np.linalg.norm(np.cross(normals, REFERENCE_AXES[0]), axis=1) >= POLE_TOL)[:, None],
        REFERENCE_AXES[0],
        REFERENCE_AXES[1],
    )  # (m, 3)
    e1 = _normalize(a - np.sum(a * normals, axis=1, keepdims=True) * normals)
    e2 = np.cross(normals, e1)
    return np.stack([e1, e2], axis=2)


def _accumulate(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum rows of values (m, ...) into n bins by index (m,): out (n, ...)."""
    flat = values.reshape(len(values), -1)
    out = np.empty((n, flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.bincount(index, weights=flat[:, c], minlength=n)
    return out.reshape((n,) + values.shape[1:])


def _corner_angles(tri: np.ndarray) -> np.ndarray:
    """(F, 3) interior angles [rad] of triangles tri (F, 3, 3) at their three corners."""
    a = _normalize(np.roll(tri, -1, axis=1) - tri)  # corner i -> i+1
    b = _normalize(np.roll(tri, 1, axis=1) - tri)  # corner i -> i-1
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=2), np.sum(a * b, axis=2))


def _mixed_voronoi_areas(tri: np.ndarray, angles: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """(F, 3) mixed Voronoi corner areas [m^2] (Meyer, Desbrun, Schroeder, Barr 2003).

    Non-obtuse triangle: ``A_i = (|e_{i+1}|^2 cot a_{i+1} + |e_{i+2}|^2 cot a_{i+2}) / 8``
    with ``e_j`` the edge opposite corner j; obtuse: area / 2 at the obtuse corner,
    area / 4 at the others.
    """
    e2 = np.sum((np.roll(tri, -1, axis=1) - np.roll(tri, 1, axis=1)) ** 2, axis=2)  # (F, 3)
    cot = 1.0 / np.tan(np.clip(angles, 1e-12, np.pi - 1e-12))
    vor = (np.roll(e2 * cot, -1, axis=1) + np.roll(e2 * cot, 1, axis=1)) / 8.0
    obtuse = angles > 0.5 * np.pi
    any_obtuse = obtuse.any(axis=1, keepdims=True)
    mixed = np.where(obtuse, areas[:, None] / 2.0, areas[:, None] / 4.0)
    return np.where(any_obtuse, mixed, vor)


def _merged_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[trimesh.Trimesh, bool, int]:
    """The mesh with duplicate vertices merged, duplicate and degenerate faces dropped:
    (mesh, whether the merged mesh was closed before the faces were dropped, faces before)."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    mesh.merge_vertices()
    closed = bool(len(mesh.faces) and mesh.is_watertight and mesh.is_winding_consistent)
    before = len(mesh.faces)
    mesh.update_faces(mesh.unique_faces())
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    return mesh, closed, before


def _decimated(mesh: trimesh.Trimesh, budget: int) -> trimesh.Trimesh:
    """The mesh reduced to ``budget`` faces by quadric decimation (Garland & Heckbert 1997,
    fast_simplification's implementation), duplicate and degenerate faces dropped again."""
    import fast_simplification

    v, f = fast_simplification.simplify(
        np.asarray(mesh.vertices, dtype=np.float64),
        np.asarray(mesh.faces, dtype=np.int64),
        target_count=int(budget),
    )
    return _merged_mesh(v, f)[0]


def _clean_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Orient every face of a merged mesh (:func:`_merged_mesh`) outward.

    Orientation: the winding is made consistent (:func:`_consistent_winding`), then each
    connected piece is flipped if its signed volume about its own centroid,
    ``sum_f (c_f - c) . (a_f n_f) / 3``, is negative (exact for closed pieces,
    a majority vote for open ones).
    """
    if len(mesh.faces) == 0:
        return mesh
    if not mesh.is_winding_consistent:
        mesh = trimesh.Trimesh(
            vertices=mesh.vertices,
            faces=_consistent_winding(mesh.faces, mesh.face_adjacency, mesh.face_adjacency_edges),
            process=False,
        )
    F = len(mesh.faces)
    labels = np.zeros(F, dtype=np.int64)
    for i, comp in enumerate(
        trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(F))
    ):
        labels[comp] = i
    tri = mesh.vertices[mesh.faces]  # (F, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3) = 2 a_f n_f
    centroid = tri.mean(axis=1)  # (F, 3)
    area = 0.5 * np.linalg.norm(cross, axis=1)  # (F,) [m^2]
    n_comp = labels.max() + 1
    w = np.bincount(labels, weights=area, minlength=n_comp)
    c = _accumulate(labels, centroid * area[:, None], n_comp) / w[:, None]  # (C, 3)
    vol = np.bincount(
        labels, weights=np.sum((centroid - c[labels]) * cross, axis=1), minlength=n_comp
    )
    flip = vol[labels] < 0
    if flip.any():
        faces = mesh.faces.copy()
        faces[flip] = faces[flip][:, ::-1]
        mesh = trimesh.Trimesh(vertices=mesh.vertices, faces=faces, process=False)
    return mesh


def _edge_direction(faces: np.ndarray, face: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(E,) True where face ``face[e]`` runs along its edge ``edges[e] = (a, b)`` from a to b."""
    f = faces[face]  # (E, 3)
    at_a = np.argmax(f == edges[:, :1], axis=1)  # corner of a in the face
    return f[np.arange(len(f)), (at_a + 1) % 3] == edges[:, 1]


def _consistent_winding(faces: np.ndarray, adjacency: np.ndarray, edges: np.ndarray):
    """Faces re-wound so that every pair of adjacent faces runs its shared edge in opposite
    directions (a consistent orientation), keeping the first face of each connected piece.

    Two adjacent faces f, g agree when they run their edge (a, b) in opposite directions;
    otherwise one of them must be flipped: ``r(f, g) = 1``. Over a spanning tree of the
    face graph (breadth-first from a virtual root joined to one face of every piece, with
    ``r = 0``), face v is flipped when the XOR of r along its tree path to the root is 1;
    the XORs are accumulated by pointer jumping (log2(depth) vectorised passes). On a
    non-orientable piece no winding is consistent and the tree's choice is kept. Uses
    scipy's graph routines (trimesh's ``fix_winding`` needs networkx, not a dependency).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    F = len(faces)
    pairs = np.sort(np.asarray(adjacency, dtype=np.int64).reshape(-1, 2), axis=1)
    pairs, first = np.unique(pairs, axis=0, return_index=True)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)[first]
    same = _edge_direction(faces, pairs[:, 0], edges) == _edge_direction(faces, pairs[:, 1], edges)
    flip = same  # r(f, g) = 1: the two faces run their shared edge the same way
    n_comp, labels = connected_components(
        coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(F, F)),
        directed=False,
    )
    heads = np.unique(labels, return_index=True)[1]  # one face per piece
    root = F
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.full(n_comp, root), heads])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], heads, np.full(n_comp, root)])
    data = np.concatenate([flip, flip, np.zeros(2 * n_comp, dtype=bool)]).astype(np.int8) + 1
    graph = coo_matrix((data, (rows, cols)), shape=(F + 1, F + 1)).tocsr()
    _, pred = breadth_first_order(graph, root, directed=True, return_predecessors=True)
    pred[root] = root
    parity = (np.asarray(graph[pred, np.arange(F + 1)]).ravel() - 1).clip(0).astype(np.int8)
    parity[root] = 0
    anc = pred
    while np.any(anc != root):
        parity = parity ^ parity[anc]
        anc = anc[anc]
    out = np.array(faces, dtype=np.int64)
    flipped = parity[:F].astype(bool)
    out[flipped] = out[flipped][:, ::-1]
    return out


def _neighbour_table(faces: np.ndarray, adjacency: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(F, 3) face across the edge opposite each corner, -1 on a boundary (or non-manifold) edge."""
    nbr = np.full(faces.shape, -1, dtype=np.int64)
    for side in (0, 1):
        f, g = adjacency[:, side], adjacency[:, 1 - side]
        ff = faces[f]  # (E, 3)
        in_edge = (ff == edges[:, :1]) | (ff == edges[:, 1:])
        k = np.argmin(in_edge, axis=1)  # the corner not on the shared edge
        nbr[f, k] = g
    return nbr


def _fit_second_form(eu, ev, du, dv) -> np.ndarray:
    """Least-squares symmetric 2 x 2 forms (F, 2, 2) with ``II (eu, ev) = (du, dv)`` per edge.

    eu, ev, du, dv: (F, 3) face-basis coordinates of the three edges and of the
    normal differences along them (Rusinkiewicz 2004, section 3).
    """
    F = len(eu)
    A = np.zeros((F, 6, 3))
    A[:, 0::2, 0], A[:, 0::2, 1] = eu, ev
    A[:, 1::2, 1], A[:, 1::2, 2] = eu, ev
    rhs = np.empty((F, 6))
    rhs[:, 0::2], rhs[:, 1::2] = du, dv
    x = np.einsum("fij,fj->fi", np.linalg.pinv(A), rhs)  # (F, 3): e, f, g
    return np.stack([np.stack([x[:, 0], x[:, 1]], -1), np.stack([x[:, 1], x[:, 2]], -1)], -2)


def _fit_third_form(eu, ev, d11, d12, d22) -> np.ndarray:
    """Least-squares fully symmetric 2 x 2 x 2 tensors (F, 2, 2, 2) from tensor differences.

    ``C(e) = [[a eu + b ev, b eu + c ev], [b eu + c ev, c eu + d ev]]`` fitted to the
    differences of the vertex second forms along the three edges (Rusinkiewicz 2004, section 4).
    """
    F = len(eu)
    A = np.zeros((F, 9, 4))
    for r in range(3):
        A[:, r::3, r], A[:, r::3, r + 1] = eu, ev
    rhs = np.empty((F, 9))
    rhs[:, 0::3], rhs[:, 1::3], rhs[:, 2::3] = d11, d12, d22
    a, b, c, d = np.einsum("fij,fj->fi", np.linalg.pinv(A), rhs).T
    C = np.empty((F, 2, 2, 2))
    C[:, 0, 0, 0] = a
    C[:, 0, 0, 1] = C[:, 0, 1, 0] = C[:, 1, 0, 0] = b
    C[:, 0, 1, 1] = C[:, 1, 0, 1] = C[:, 1, 1, 0] = c
    C[:, 1, 1, 1] = d
    return C


class _Progress:
    """Stage lines on stderr for a model build that has run longer than
    :data:`PROGRESS_AFTER_S` (``dexqp: mesh model of NAME (F faces): STAGE, t s``)."""

    def __init__(self, name: str, faces: int):
        self.name, self.faces = name, faces
        self.t0 = time.perf_counter()

    def __call__(self, stage: str) -> None:
        elapsed = time.perf_counter() - self.t0
        if elapsed > PROGRESS_AFTER_S:
            print(
                f"dexqp: mesh model of {self.name} ({self.faces} faces): {stage}, {elapsed:.1f} s",
                file=sys.stderr,
                flush=True,
            )


def _vertex_normals(tri: np.ndarray, corner_v: np.ndarray, nV: int) -> np.ndarray:
    """(V, 3) unit vertex normals by Max's weights: the sum over a vertex's corners of
    ``(a x b) / (|a|^2 |b|^2)``, a and b the corner's two edges in winding order."""
    ea = np.roll(tri, -1, axis=1) - tri  # (F, 3, 3) corner i -> i+1
    eb = np.roll(tri, -2, axis=1) - tri  # (F, 3, 3) corner i -> i+2
    wn = np.cross(ea, eb) / (np.sum(ea * ea, 2) * np.sum(eb * eb, 2))[:, :, None]  # [1/m^2]
    return _normalize(_accumulate(corner_v, wn.reshape(-1, 3), nV))


def _build_model(
    vertices: np.ndarray, faces: np.ndarray, budget: int, progress=lambda stage: None
) -> dict:
    """The augmented object model of a mesh: cleaned arrays and per-vertex / per-face
    geometry; a mesh of more than ``budget`` faces is decimated to it first
    (:func:`_decimated`). ``progress(stage)`` is called as each stage starts."""
    merged, closed, input_faces = _merged_mesh(vertices, faces)
    kept = len(merged.faces)
    if kept > budget:
        progress(f"decimating {kept} faces to {budget}")
        merged = _decimated(merged, budget)
    progress("orienting the faces")
    mesh = _clean_mesh(merged)
    V = np.asarray(mesh.vertices, dtype=np.float64)  # (V, 3) [m]
    Fc = np.asarray(mesh.faces, dtype=np.int64)  # (F, 3)
    nV, nF = len(V), len(Fc)
    if nF == 0:
        return {"vertices": V, "faces": Fc}
    progress("normals and curvature")
    tri = V[Fc]  # (F, 3, 3)
    edge = np.roll(tri, -2, axis=1) - np.roll(tri, -1, axis=1)  # (F, 3, 3) e_i = p_{i+2} - p_{i+1}
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3)
    dbl_area = np.linalg.norm(cross, axis=1)  # (F,) [m^2]
    fn = cross / dbl_area[:, None]  # (F, 3)
    area = 0.5 * dbl_area
    angles = _corner_angles(tri)  # (F, 3) [rad]
    # barycentric gradients: grad b_i = n_f x e_i / (2 a_f)                        [1/m]
    grads = np.cross(fn[:, None, :], edge) / dbl_area[:, None, None]  # (F, 3, 3)
    # smallest altitude of each face [m]: 2 a / longest edge
    min_alt = dbl_area / np.linalg.norm(edge, axis=2).max(axis=1)
    # vertex normals by Max's weights: sum over corners of (a x b) / (|a|^2 |b|^2), a, b the
    # corner's two edges in winding order (exact when the vertex and its neighbours lie on a
    # sphere; the weighting Rusinkiewicz 2004 uses)
    corner_v = Fc.ravel()  # (3F,)
    N = _vertex_normals(tri, corner_v, nV)  # (V, 3)
    # Rusinkiewicz: per-face second fundamental form in the face basis (u, v)
    u = _normalize(edge[:, 0])
    v = np.cross(fn, u)
    U = np.stack([u, v], axis=2)  # (F, 3, 2)
    eu, ev = np.einsum("fkx,fx->fk", edge, u), np.einsum("fkx,fx->fk", edge, v)  # (F, 3) [m]
    Nc = N[Fc]  # (F, 3, 3) corner normals
    dN = np.roll(Nc, -2, axis=1) - np.roll(Nc, -1, axis=1)  # (F, 3, 3) N_{i+2} - N_{i+1}
    dNu, dNv = np.einsum("fkx,fx->fk", dN, u), np.einsum("fkx,fx->fk", dN, v)  # (F, 3) [1]
    II_f = _fit_second_form(eu, ev, dNu, dNv)  # (F, 2, 2) [1/m]
    # corner maps from face coordinates to vertex coordinates: M = E_v^T R(n_f -> N_v) U_f
    E = _tangent_bases(N)  # (V, 3, 2)
    Rfv = _rotation_between(np.broadcast_to(fn[:, None, :], Nc.shape), Nc)  # (F, 3, 3, 3)
    M = np.einsum("fkxa,fkxy,fyb->fkab", E[Fc], Rfv, U)  # (F, 3, 2, 2)
    w = _mixed_voronoi_areas(tri, angles, area)  # (F, 3) [m^2]
    wsum = np.bincount(corner_v, weights=w.ravel(), minlength=nV)  # (V,)
    wsum = np.where(wsum > 0, wsum, 1.0)
    II_c = np.einsum("fkai,fij,fkbj->fkab", M, II_f, M) * w[:, :, None, None]
    II_v = _accumulate(corner_v, II_c.reshape(-1, 2, 2), nV) / wsum[:, None, None]  # (V, 2, 2)
    II_v = 0.5 * (II_v + np.swapaxes(II_v, 1, 2))
    K = np.einsum("vxa,vab,vyb->vxy", E, II_v, E)  # (V, 3, 3) [1/m]
    # derivative of curvature: vertex forms back in face coordinates, differences along edges
    II_fc = np.einsum("fkia,fkij,fkjb->fkab", M, II_v[Fc], M)  # (F, 3, 2, 2) M^T II M
    dII = np.roll(II_fc, -2, axis=1) - np.roll(II_fc, -1, axis=1)  # (F, 3, 2, 2)
    C_f = _fit_third_form(eu, ev, dII[..., 0, 0], dII[..., 0, 1], dII[..., 1, 1])  # [1/m^2]
    C_c = np.einsum("fkai,fkbj,fkcl,fijl->fkabc", M, M, M, C_f) * w[:, :, None, None, None]
    C_v = _accumulate(corner_v, C_c.reshape(-1, 2, 2, 2), nV) / wsum[:, None, None, None]
    DKv = np.einsum("vxa,vyb,vzc,vabc->vxyz", E, E, E, C_v)  # (V, 3, 3, 3) [1/m^2]
    progress("neighbour table")
    adj = np.asarray(mesh.face_adjacency, dtype=np.int64).reshape(-1, 2)
    adj_edges = np.asarray(mesh.face_adjacency_edges, dtype=np.int64).reshape(-1, 2)
    watertight = bool(mesh.is_watertight and mesh.is_winding_consistent)
    com = np.asarray(mesh.center_mass, dtype=float) if watertight else np.full(3, np.nan)
    return {
        "vertices": V,
        "faces": Fc,
        "face_normals": fn,
        "face_areas": area,
        "vertex_normals": N,
        "curvature": K,
        "curvature_derivative": DKv,
        "bary_gradients": grads,
        "neighbours": _neighbour_table(Fc, adj, adj_edges),
        "corner_angles": angles,
        "watertight": np.bool_(watertight),
        "center_mass": com,
        "min_altitude": np.float64(np.median(min_alt)),
        # faces given, faces kept by the cleaning (before any decimation), 1 if the cleaning
        # closed the mesh (one array: each .npz member costs a read)
        "cleaning": np.array([input_faces, kept, int(watertight and not closed)], np.int64),
    }


def _mesh_error(key: str, expected: str, got: object = None, path: str | None = None):
    """InputError for the mesh; a mesh file's full path goes into the message (never shortened).

    The error's ``file`` stays None so that the task-file loader can attribute it
    to the task file with :meth:`InputError.with_file`.
    """
    if path is not None:
        expected = f"{expected} in mesh file {path}"
    return InputError(key, expected, got)


# ----------------------------------------------------------------------------- the surface


class MeshSurface(Surface):
    """A triangle mesh as a surface: smooth interpolated normals, curvature and walks.

    Construct from a ``trimesh.Trimesh`` (or Scene), :meth:`from_arrays` or
    :meth:`from_file`. Vertices closer than trimesh's merge tolerance are merged
    (so normals are shared across faces) and degenerate faces dropped. The model
    (see the module docstring) is computed once per mesh content and cached in
    memory and on disk (``$DEXQP_CACHE_DIR`` or ``~/.cache/dexqp``).

    Attributes:
        vertices: (V, 3) [m]; faces: (F, 3) outward-wound vertex indices.
        vertex_normals: (V, 3); curvature: (V, 3, 3) [1/m] per-vertex tensors K_k.
        cache_source: where this instance's model came from: "memory", "disk" or "built".
    """

    kind = "mesh"

    def __init__(
        self,
        mesh,
        *,
        file: str | os.PathLike | None = None,
        scale: float = 1.0,
        face_budget: int | None = None,
    ):
        self.file = None if file is None else str(file)
        where = self.file
        tm = as_trimesh(mesh, where)
        s = float(scale)
        if not np.isfinite(s) or s <= 0:
            raise _mesh_error("object.scale", "a finite number > 0", scale)
        self.scale = s
        budget = DEFAULT_FACE_BUDGET if face_budget is None else face_budget
        if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 4:
            raise _mesh_error("object.max_faces", "an integer >= 4", face_budget)
        self.face_budget = int(budget)
        raw = np.asarray(tm.vertices, dtype=np.float64)
        faces = np.asarray(tm.faces, dtype=np.int64)
        self._check_arrays(raw, faces, where)
        with np.errstate(over="ignore"):
            verts = raw * s
        if not np.all(np.isfinite(verts)):
            raise _mesh_error("object.scale", "a scale that keeps the vertices finite", scale)
        name = self.file or "the mesh"
        key, model, source = _model_for(verts, faces, self.face_budget, name)
        if len(model["faces"]) == 0:
            raise _mesh_error(
                "object.file" if where else "object.faces",
                "a mesh with at least one non-degenerate face",
                "no faces left",
                where,
            )
        self._key = key
        self._model = model
        self.cache_source = source
        self.vertices = model["vertices"]  # (V, 3) [m]
        self.faces = model["faces"]  # (F, 3)
        self.face_normals = model["face_normals"]  # (F, 3)
        self.vertex_normals = model["vertex_normals"]  # (V, 3)
        self.curvature = model["curvature"]  # (V, 3, 3) [1/m]
        self.curvature_derivative = model["curvature_derivative"]  # (V, 3, 3, 3) [1/m^2]
        self.neighbours = model["neighbours"]  # (F, 3)
        self._grads = model["bary_gradients"]  # (F, 3, 3) [1/m]
        self._angles = model["corner_angles"]  # (F, 3) [rad]
        self._watertight = bool(model["watertight"])
        lo, hi = self.vertices.min(axis=0), self.vertices.max(axis=0)
        self._length_scale = float(0.5 * np.linalg.norm(hi - lo))  # [m]
        self._h = float(model["min_altitude"])  # [m]
        self._tm = None  # trimesh.Trimesh of the cleaned mesh, built on first use
        self._tree = None  # KD-trees for closest points, built on first use
        #: per-instance memo of quantities derived from this mesh by higher layers
        #: (e.g. :func:`dexqp.grasp.object_model.vertex_wrenches`); keys are chosen by them
        self.memo: dict = {}
        #: what the user must know about this mesh (also warned as MeshWarning): repairs,
        #: decimation, a size no hand fits; the result JSON lists them under "warnings"
        self.warnings: tuple[str, ...] = tuple(self._notes(name, float((hi - lo).max())))
        for text in self.warnings:
            warnings.warn(MeshWarning(text), stacklevel=_caller_stacklevel())

    def _notes(self, name: str, extent: float) -> list[str]:
        """The warnings of :attr:`warnings` (docs/mesh.md, "Warnings")."""
        m = self._model
        given, kept, closed = (int(x) for x in m["cleaning"])
        F = len(self.faces)
        notes = []
        if kept < given:
            notes.append(
                f"{name}: {given - kept} of {given} faces dropped (duplicate or degenerate)"
            )
        if F < kept:
            notes.append(
                f"{name} has {kept} faces, more than the planning budget of "
                f"{self.face_budget} (object.max_faces): decimated to {F} faces"
            )
        if not self._watertight:
            notes.append(
                f"{name} is not watertight: its centre of mass cannot be computed "
                "and must be given in the task file"
            )
        elif closed:
            notes.append(
                f"{name} is not closed and consistently wound as given; the cleaning "
                "(removing duplicate and degenerate faces, repairing the winding) closed it, so "
                "its centre of mass is computed (uniform density) unless given"
            )
        if extent > MAX_OBJECT_EXTENT:
            notes.append(
                f"{name} is {extent:.4g} m across, larger than any hand could hold "
                f"(> {MAX_OBJECT_EXTENT:g} m): are its units millimetres? then set "
                "object.scale = 0.001"
            )
        elif extent < MIN_OBJECT_EXTENT:
            notes.append(
                f"{name} is {extent:.4g} m across, smaller than a fingertip "
                f"(< {MIN_OBJECT_EXTENT:g} m): check its units and object.scale"
            )
        return notes

    # -- construction ---------------------------------------------------------------------

    @staticmethod
    def _check_arrays(verts: np.ndarray, faces: np.ndarray, where: str | None) -> None:
        key_v = "object.file" if where else "object.vertices"
        key_f = "object.file" if where else "object.faces"
        if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) == 0:
            raise _mesh_error(key_v, "a non-empty (V, 3) array of vertices", verts.shape, where)
        bad = ~np.all(np.isfinite(verts), axis=1) if verts.size else np.zeros(0, bool)
        if bad.any():
            first = int(np.argmax(bad))
            raise _mesh_error(
                key_v,
                "finite vertex coordinates",
                f"NaN or inf in {int(bad.sum())} of the mesh's {len(verts)} vertices "
                f"(first: vertex {first})",
                where,
            )
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise _mesh_error(key_f, "a non-empty (F, 3) array of triangles", faces.shape, where)
        if faces.min() < 0 or faces.max() >= len(verts):
            raise _mesh_error(
                key_f,
                f"vertex indices in [0, {len(verts) - 1}]",
                [int(faces.min()), int(faces.max())],
                where,
            )

    @classmethod
    def from_arrays(
        cls, vertices, faces, scale: float = 1.0, face_budget: int | None = None
    ) -> MeshSurface:
        """A mesh from vertices (V, 3) [m] and triangles (F, 3) of vertex indices."""
        v = np.asarray(vertices, dtype=float)
        try:
            f = np.asarray(faces, dtype=np.int64)
        except (TypeError, ValueError) as exc:
            raise InputError("object.faces", "an (F, 3) array of integers", faces) from exc
        cls._check_arrays(v, f, None)
        tm = trimesh.Trimesh(vertices=v, faces=f, process=False)
        return cls(tm, scale=scale, face_budget=face_budget)

    @classmethod
    def from_file(cls, path, scale: float = 1.0, face_budget: int | None = None) -> MeshSurface:
        """Load an STL, OBJ, PLY or GLB file; the coordinates are multiplied by ``scale``;
        a mesh of more than ``face_budget`` faces (default :data:`DEFAULT_FACE_BUDGET`) is
        decimated to it. The file is read as it is (trimesh's ``process=False``: a NaN
        vertex is reported, not dropped with its faces); the cleaning is the constructor's.

        Raises:
            InputError: key "object.file" for a missing, unreadable or empty file.
        """
        p = Path(path).expanduser()
        if not p.is_file():
            raise InputError(
                "object.file", f"an existing STL, OBJ, PLY or GLB file; no such file: {p}"
            )
        ext = p.suffix.lower().lstrip(".")
        if ext not in SUPPORTED_FORMATS:
            raise InputError("object.file", f"a .stl, .obj, .ply or .glb file, not {p}")
        loaded = read_mesh_file(p, ext)
        tm = as_trimesh(loaded, str(p))
        if len(tm.faces) == 0 or len(tm.vertices) == 0:
            raise _mesh_error("object.file", "a mesh with at least one face", "none", str(p))
        return cls(tm, file=p, scale=scale, face_budget=face_budget)

    # -- properties -----------------------------------------------------------------------

    @property
    def cache_key(self) -> str:
        """SHA-256 (hex) of the input vertex/face arrays and the cache format version."""
        return self._key

    @property
    def watertight(self) -> bool:
        return self._watertight

    @property
    def length_scale(self) -> float:
        """Half the bounding-box diagonal [m]."""
        return self._length_scale

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The cleaned mesh as a ``trimesh.Trimesh``."""
        if self._tm is None:
            self._tm = trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)
        return self._tm

    def default_center_of_mass(self) -> np.ndarray | None:
        """trimesh's centre of mass (uniform density) [m] if watertight, else None."""
        return self._model["center_mass"].copy() if self._watertight else None

    def default_torque_scale(self, center) -> float:
        """Largest distance [m] from ``center`` to a vertex (docs/definitions.md)."""
        c = np.asarray(center, dtype=float).reshape(3)
        return float(np.max(np.linalg.norm(self.vertices - c, axis=1)))

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "file": self.file,
            "scale": self.scale,
            "faces": int(len(self.faces)),
            "vertices": int(len(self.vertices)),
            "watertight": self._watertight,
            "cache_key": self._key,
        }

    # -- closest points -------------------------------------------------------------------

    def _index(self) -> TriangleIndex:
        """The closest-point search structures (:class:`dexqp.geometry.closest.TriangleIndex`),
        built on first use."""
        if self._tree is None:
            self._tree = TriangleIndex(self.vertices, self.faces, self._length_scale)
        return self._tree

    def closest(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest mesh points of points (m, 3) [m]: (q (m, 3) [m], face (m,), bary (m, 3)).

        Exact, by bounds (:mod:`dexqp.geometry.closest`): the nearest vertex (KD-tree) is
        at distance ``u`` >= the distance to the mesh; a face with centroid c and bounding
        radius r can only be closer if ``|x - c| - r <= u``, and the centroid KD-tree lists
        those. The candidates' closest points are computed in closed form (in-plane foot
        or clamped edge projections); ``q = sum_k b_k V_k`` lies on its face.
        """
        return self._index().closest(points)

    def outside_bound(self, points) -> np.ndarray:
        """(m,) [m] a lower bound on the signed distance of points (m, 3) that holds where
        it is positive, or -inf everywhere for a mesh that is not closed: the largest
        excess ``a_i . x - h_i`` over the mesh's bounding half-spaces
        (:meth:`dexqp.geometry.closest.TriangleIndex.outside_bound`). A point with a
        positive bound is outside the solid by at least the bound."""
        x = np.atleast_2d(np.asarray(points, dtype=float)).reshape(-1, 3)
        if not self._watertight:
            return np.full(len(x), -np.inf)
        return self._index().outside_bound(x)

    def locate_samples(self, positions, normals) -> list[SurfacePoint]:
        """The SurfacePoints of sample points (:meth:`sample`) at ``positions`` (m, 3) [m]
        with their unit ``normals`` (m, 3), in one closest-point query: of the faces
        whose closest point is within round-off (1e-9 of the length scale) of the
        nearest, the one whose interpolated normal (:meth:`normal_at`) is nearest the
        sample's. Where faces coincide (a sheet of zero thickness: two faces at the same
        place, opposite normals) :meth:`locate` may take the other face than the one the
        point was drawn on, and the site would not be the sample point the object model
        scored; elsewhere the nearest face is the only one and this is :meth:`locate`."""
        x = np.atleast_2d(np.asarray(positions, dtype=float)).reshape(-1, 3)
        nrm = np.atleast_2d(np.asarray(normals, dtype=float)).reshape(-1, 3)
        owner, cand, b, _, d2 = self._index().near_faces(x)
        b = b.T
        best = np.full(len(x), np.inf)
        np.minimum.at(best, owner, d2)
        tied = d2 <= best[owner] + (1e-9 * self._length_scale) ** 2
        nt = np.einsum("ck,ckx->cx", b, self.vertex_normals[self.faces[cand]])
        nt /= np.linalg.norm(nt, axis=1, keepdims=True)
        # by point, then the nearest normal (largest n . n_sample), then the distance
        align = np.where(tied, -np.einsum("cx,cx->c", nt, nrm[owner]), np.inf)
        order = np.lexsort((d2, align, owner))
        first = order[np.searchsorted(owner[order], np.arange(len(x)))]
        return [self.point_at(int(cand[i]), b[i]) for i in first]

    def locate_sample(self, position, normal) -> SurfacePoint:
        """:meth:`locate_samples` of one sample point."""
        return self.locate_samples(position, normal)[0]

    def project(self, points) -> np.ndarray:
        return self.closest(points)[0]

    def sample(self, count: int, seed: int = 0) -> SurfaceSample:
        """Area-uniform points with the smooth frames of :meth:`point_at` (so of :meth:`locate`).

        A 3-D :func:`dexqp.geometry.sampling.kronecker_sequence` (u0, u1, u2): u0 picks the
        face by inverting the cumulative face areas (face f with probability ``a_f / A``,
        stratified), (u1, u2) the point inside it
        (:func:`~dexqp.geometry.sampling.triangle_points`). The normal and curvature tensor
        are interpolated as in :meth:`point_at`, vectorised, and framed by
        :func:`~dexqp.geometry.sampling.tangent_frames` (build_point's rule, vectorised).
        """
        count = check_count(count)
        u = kronecker_sequence(count, 3, seed)
        areas = np.asarray(self._model["face_areas"], dtype=float)
        cum = np.cumsum(areas)
        total = float(cum[-1])
        face = np.minimum(np.searchsorted(cum, u[:, 0] * total, side="right"), len(areas) - 1)
        b = triangle_points(u[:, 1], u[:, 2])  # (N, 3)
        idx = self.faces[face]  # (N, 3)
        p = np.einsum("nk,nkx->nx", b, self.vertices[idx])
        nt = np.einsum("nk,nkx->nx", b, self.vertex_normals[idx])
        n = nt / np.linalg.norm(nt, axis=1, keepdims=True)
        Kb = np.einsum("nk,nkij->nij", b, self.curvature[idx])
        P = np.eye(3) - n[:, :, None] * n[:, None, :]
        K = P @ Kb @ P
        return SurfaceSample.from_geometry(p, n, K, self._length_scale, total, seed)

    def locate(self, point) -> SurfacePoint:
        _, fid, b = self.closest(np.asarray(point, dtype=float).reshape(1, 3))
        return self.point_at(int(fid[0]), b[0])

    def locate_points(self, points) -> list[SurfacePoint]:
        """:meth:`locate` of each of points (m, 3): one :meth:`closest` query for all (the
        same answers: each point's candidates and nearest face are its own)."""
        _, fid, b = self.closest(np.asarray(points, dtype=float).reshape(-1, 3))
        return [self.point_at(int(f), bb) for f, bb in zip(fid, b)]

    # -- local geometry -------------------------------------------------------------------

    def position_at(self, face: int, bary) -> np.ndarray:
        """``p = sum_k b_k V_k`` [m], (3,)."""
        return np.asarray(bary, dtype=float) @ self.vertices[self.faces[face]]

    def normal_at(self, face: int, bary) -> np.ndarray:
        """Interpolated unit normal ``n = n~ / |n~|``, ``n~ = sum_k b_k N_k``, (3,)."""
        nt = np.asarray(bary, dtype=float) @ self.vertex_normals[self.faces[face]]
        return nt / np.linalg.norm(nt)

    def curvature_at(self, face: int, bary) -> np.ndarray:
        """Interpolated tangent tensor ``K = P (sum_k b_k K_k) P`` [1/m], (3, 3)."""
        n = self.normal_at(face, bary)
        P = np.eye(3) - np.outer(n, n)
        Kb = np.einsum("k,kij->ij", np.asarray(bary, float), self.curvature[self.faces[face]])
        return P @ Kb @ P

    def _transport(self, face: int, n: np.ndarray) -> np.ndarray:
        """Dp: rotation (3, 3) taking the tangent plane of n onto the plane of ``face``."""
        return _rotation_between(n, self.face_normals[face])

    def point_at(self, face: int, bary) -> SurfacePoint:
        """The SurfacePoint at barycentric coordinates ``bary`` of ``face`` (module docstring)."""
        face = int(face)
        b = np.asarray(bary, dtype=float)
        idx = self.faces[face]
        Nk = self.vertex_normals[idx]  # (3, 3) rows N_k
        Kk = self.curvature[idx]  # (3, 3, 3) [1/m]
        nt = b @ Nk
        s = np.linalg.norm(nt)
        n = nt / s
        P = np.eye(3) - np.outer(n, n)
        Kb = np.einsum("k,kij->ij", b, Kk)
        K = P @ Kb @ P
        R = self._transport(face, n)  # Dp
        GR = self._grads[face] @ R  # (3, 3): db = GR v [1/m]
        Dn = P @ Nk.T @ GR / s  # (3, 3) [1/m]
        dKb = np.einsum("ka,kij->ija", GR, Kk)  # (3, 3, 3) [1/m^2]
        # dP[:, :, a] = -(dn_a n^T + n dn_a^T) with dn_a = Dn[:, a]
        dP = -(np.einsum("ia,j->ija", Dn, n) + np.einsum("i,ja->ija", n, Dn))  # (3, 3, 3)
        DK = (
            np.einsum("ija,jk,kl->ila", dP, Kb, P)
            + np.einsum("ij,jk,kla->ila", P, Kb, dP)
            + np.einsum("ij,jka,kl->ila", P, dKb, P)
        )
        p = b @ self.vertices[idx]
        return build_point(p, n, K, R, Dn, DK, self._length_scale, patch=(face, b.copy()))

    # -- walking --------------------------------------------------------------------------

    def _site_patch(self, site: SurfacePoint) -> tuple[int, np.ndarray]:
        patch = site.patch
        if isinstance(patch, tuple) and len(patch) == 2:
            face, b = patch
            if isinstance(face, (int, np.integer)) and 0 <= face < len(self.faces):
                b = np.asarray(b, dtype=float)
                if b.shape == (3,) and np.linalg.norm(
                    self.position_at(face, b) - site.position
                ) <= 1e-9 * max(self._length_scale, 1.0):
                    return int(face), b
        _, fid, b = self.closest(site.position[None])
        return int(fid[0]), b[0]

    def move(self, site: SurfacePoint, ds) -> SurfacePoint:
        """Walk ``|ds|`` [m] along the mesh from ``site`` in the direction ``du t1 + dv t2``.

        The direction is carried into the site's face plane by the rotation ``Dp``
        (so ``d move / d ds = site.dp`` at ds = 0) and followed by :meth:`walk`.
        """
        ds = np.asarray(ds, dtype=float).reshape(2)
        if not np.any(ds):
            return site
        face, b = self._site_patch(site)
        n = self.normal_at(face, b)
        d = ds[0] * site.t1 + ds[1] * site.t2
        d = d - (d @ n) * n  # tangent at the located point (no-op for our own sites)
        d *= np.linalg.norm(ds) / max(np.linalg.norm(d), 1e-300)
        end = self.walk(face, b, self._transport(face, n) @ d)
        return self.point_at(end.face, end.bary)

    def walk(self, face: int, bary, d) -> WalkResult:
        """Straightest walk from (face, bary) along the vector ``d`` [m] of the face's plane.

        Inside a face the walk is a straight segment; at an edge the rest of the
        vector is rotated about the edge into the next face (its components along
        the edge and across it are kept); at an interior vertex of total angle
        Theta it leaves at Theta / 2 from the incoming direction; a walk that
        starts at a vertex pointing outside its face turns around the vertex to
        the face containing that direction (developed angle). At a boundary edge
        or vertex the walk stops ("boundary").
        """
        F, V, nbr = self.faces, self.vertices, self.neighbours
        face = int(face)
        b = _clip_bary(np.asarray(bary, dtype=float))
        nf = self.face_normals[face]
        r = np.asarray(d, dtype=float)
        r = r - (r @ nf) * nf
        total = float(np.linalg.norm(np.asarray(d, dtype=float)))
        if np.linalg.norm(r) > 0:
            r *= total / np.linalg.norm(r)
        path = [b @ V[F[face]]]
        travelled = 0.0
        status = "complete"
        entry = -1  # the edge (opposite corner) the walk came in by
        just_turned = False
        cap = TOL.crossing_factor * (int(math.ceil(total / self._h)) + 10)
        crossings = 0
        tiny = 1e-15 * max(self._length_scale, total)
        while True:
            rn = float(np.linalg.norm(r))
            if rn <= tiny:
                break
            j = int(np.argmax(b))
            if not just_turned and b[j] >= 1.0 - TOL.vertex:
                turned = self._leave_vertex(face, j, r, arriving=False)
                if turned is None:
                    status = "boundary"
                    break
                face, b, r = turned
                entry = -1
            just_turned = False
            db = self._grads[face] @ r  # (3,) barycentric change over the whole rest
            t, k = np.inf, -1
            for i in range(3):
                if i != entry and db[i] < 0.0:
                    ti = b[i] / -db[i]
                    if ti < t:
                        t, k = ti, i
            if t >= 1.0:
                b = _clip_bary(b + db)
                travelled += rn
                path.append(b @ V[F[face]])
                break
            t = max(t, 0.0)
            b_exit = b + t * db
            b_exit[k] = 0.0
            b_exit = _clip_bary(b_exit)
            travelled += t * rn
            r = (1.0 - t) * r
            crossings += 1
            if crossings > cap:
                b = b_exit
                path.append(b @ V[F[face]])
                status = "truncated"
                warnings.warn(
                    MeshWarning(
                        f"walk truncated after {crossings} face crossings "
                        f"({travelled:.3g} m of {total:.3g} m)"
                    ),
                    stacklevel=_caller_stacklevel(),
                )
                break
            others = ((k + 1) % 3, (k + 2) % 3)
            if min(b_exit[others[0]], b_exit[others[1]]) < TOL.vertex:
                jv = others[0] if b_exit[others[0]] > b_exit[others[1]] else others[1]
                b = np.zeros(3)
                b[jv] = 1.0
                path.append(V[F[face, jv]].copy())
                turned = self._leave_vertex(face, jv, r, arriving=True)
                if turned is None:
                    status = "boundary"
                    break
                face, b, r = turned
                entry = -1
                just_turned = True
                continue
            path.append(b_exit @ V[F[face]])
            g = int(nbr[face, k])
            if g < 0:
                b = b_exit
                status = "boundary"
                break
            ia, ic = F[face, others[0]], F[face, others[1]]
            fg = F[g]
            la, lc = int(np.flatnonzero(fg == ia)[0]), int(np.flatnonzero(fg == ic)[0])
            kg = 3 - la - lc
            e = V[ic] - V[ia]
            e /= np.linalg.norm(e)
            r_e = r @ e
            r_perp = np.linalg.norm(r - r_e * e)
            w = V[fg[kg]] - V[ia]
            w = w - (w @ e) * e
            w /= np.linalg.norm(w)
            r = r_e * e + r_perp * w  # unfolded into g, pointing into g
            b = np.zeros(3)
            b[la], b[lc] = b_exit[others[0]], b_exit[others[1]]
            face, entry = g, kg
        return WalkResult(face=face, bary=b, length=travelled, path=np.array(path), status=status)

    def _fan(self, face: int, j: int):
        """Faces around vertex ``F[face, j]`` by developed angle [rad], from the edge to corner j+1.

        Returns (ccw, cw, theta, closed): ccw lists (face, corner, start angle) going
        counter-clockwise about the normals, starting with ``face`` at 0; cw lists
        (face, corner, end angle <= 0) going the other way (empty for a closed fan);
        theta is the total angle of a closed fan (else of the ccw part).
        """
        F, nbr, ang = self.faces, self.neighbours, self._angles
        v = F[face, j]
        ccw = [(face, j, 0.0)]
        acc = float(ang[face, j])
        f, jj, closed = face, j, False
        for _ in range(TOL.max_fan):
            g = int(nbr[f, (jj + 1) % 3])  # across the edge (v, corner j+2)
            if g < 0:
                break
            if g == face:
                closed = True
                break
            loc = np.flatnonzero(F[g] == v)
            if len(loc) != 1 or F[g, (loc[0] + 1) % 3] != F[f, (jj + 2) % 3]:
                break  # inconsistent winding or non-manifold: treat as open
            f, jj = g, int(loc[0])
            ccw.append((f, jj, acc))
            acc += float(ang[f, jj])
        if closed:
            return ccw, [], acc, True
        cw = []
        end = 0.0
        f, jj = face, j
        for _ in range(TOL.max_fan):
            g = int(nbr[f, (jj + 2) % 3])  # across the edge (v, corner j+1)
            if g < 0:
                break
            loc = np.flatnonzero(F[g] == v)
            if len(loc) != 1 or F[g, (loc[0] + 2) % 3] != F[f, (jj + 1) % 3]:
                break
            f, jj = g, int(loc[0])
            cw.append((f, jj, end))
            end -= float(ang[f, jj])
        return ccw, cw, acc, False

    def _leave_vertex(self, face: int, j: int, r: np.ndarray, arriving: bool):
        """New (face, bary, r) for a walk at vertex ``F[face, j]`` with rest vector r, or None.

        arriving: the walk reached the vertex moving inside ``face`` along r; it leaves
        at half the total angle from the reversed direction (Polthier & Schmies), or,
        at a boundary vertex, straight on in the developed fan (angle + pi).
        Otherwise r is a direction at the vertex in ``face``'s plane, followed in the
        developed fan (mod the total angle).
        """
        F, V = self.faces, self.vertices
        vtx = V[F[face, j]]
        ea = V[F[face, (j + 1) % 3]] - vtx
        ea /= np.linalg.norm(ea)
        m = np.cross(self.face_normals[face], ea)
        theta_f = float(self._angles[face, j])
        rn = float(np.linalg.norm(r))
        if arriving:
            psi = float(np.clip(np.arctan2(-(r @ m), -(r @ ea)), 0.0, theta_f))
        else:
            psi = float(np.arctan2(r @ m, r @ ea))
            if 0.0 <= psi <= theta_f:
                return self._direction_in(face, j, psi, rn)
        ccw, cw, theta, closed = self._fan(face, j)
        if arriving:
            target = psi + (0.5 * theta if closed else np.pi)
        else:
            target = psi
        if closed:
            target = target % theta
        if target >= 0.0:
            for f, jj, start in ccw:
                if start <= target <= start + self._angles[f, jj]:
                    return self._direction_in(f, jj, target - start, rn)
            return None
        for f, jj, end in cw:
            if end - self._angles[f, jj] <= target <= end:
                return self._direction_in(f, jj, target - (end - self._angles[f, jj]), rn)
        return None

    def _direction_in(self, face: int, j: int, phi: float, length: float):
        """(face, bary at corner j, vector of ``length`` at angle phi from the edge j -> j+1)."""
        F, V = self.faces, self.vertices
        theta = float(self._angles[face, j])
        phi = float(np.clip(phi, TOL.wedge_nudge * theta, (1.0 - TOL.wedge_nudge) * theta))
        vtx = V[F[face, j]]
        ea = V[F[face, (j + 1) % 3]] - vtx
        ea /= np.linalg.norm(ea)
        m = np.cross(self.face_normals[face], ea)
        b = np.zeros(3)
        b[j] = 1.0
        return face, b, length * (np.cos(phi) * ea + np.sin(phi) * m)

    # -- augmented object model -----------------------------------------------------------

    def vertex_points(self) -> list[SurfacePoint]:
        """SurfacePoints at the vertices from the smooth per-vertex estimates.

        At vertex k: ``n = N_k``, ``K = K_k``, ``Dp = P`` (tangent plane), ``Dn = K_k``
        and ``DK = C_k`` (Rusinkiewicz's curvature derivative), rather than the
        one-sided derivatives of one incident face. The patch is one incident face.
        """
        pts = self._model.get("_vertex_points")
        if pts is None:
            F = self.faces
            nV = len(self.vertices)
            vf = np.empty(nV, dtype=np.int64)
            vj = np.empty(nV, dtype=np.int64)
            vf[F.ravel()] = np.repeat(np.arange(len(F)), 3)
            vj[F.ravel()] = np.tile(np.arange(3), len(F))
            pts = []
            for k in range(nV):
                n = self.vertex_normals[k]
                P = np.eye(3) - np.outer(n, n)
                b = np.zeros(3)
                b[vj[k]] = 1.0
                pts.append(
                    build_point(
                        self.vertices[k],
                        n,
                        self.curvature[k],
                        P,
                        self.curvature[k],
                        self.curvature_derivative[k],
                        self._length_scale,
                        patch=(int(vf[k]), b),
                    )
                )
            self._model["_vertex_points"] = pts
        return pts

    def vertex_frames(self) -> dict[str, np.ndarray]:
        """Stacked :meth:`vertex_points`: position, normal, t1, t2 (V, 3), curvatures (V, 2),
        dp, dn, dt1, dt2 (V, 3, 2)."""
        frames = self._model.get("_vertex_frames")
        if frames is None:
            pts = self.vertex_points()
            names = ("position", "normal", "t1", "t2", "curvatures", "dp", "dn", "dt1", "dt2")
            frames = {nm: np.array([getattr(q, nm) for q in pts]) for nm in names}
            for arr in frames.values():
                arr.setflags(write=False)
            self._model["_vertex_frames"] = frames
        return frames


def _caller_stacklevel() -> int:
    """stacklevel for warnings.warn that points at the first frame outside this module."""
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_globals.get("__name__") == __name__:
        frame, level = frame.f_back, level + 1
    return level


def _clip_bary(b: np.ndarray) -> np.ndarray:
    """Barycentric coordinates clipped to >= 0 and renormalised to sum 1."""
    b = np.maximum(b, 0.0)
    return b / b.sum()
