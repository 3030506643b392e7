"""The object for the simulator, from a result JSON's ``object`` block.

Collision shape (docs/validation.md):

- ``sphere``, ``ellipsoid``, ``cylinder``: the MuJoCo primitive of the same parameters
  (exact).
- ``infinite_cylinder``: a finite MuJoCo cylinder of the same radius and axis, reaching
  ``CYLINDER_EXTENSION`` = 3 cm beyond the outermost site each way along the axis. The
  protocol fails any motion over 2 cm, so within every motion that can still count as
  held the 6 mm fingertips stay 4 mm or more from the ends: they touch the same surface
  as on the infinite cylinder. Its inertia is the finite piece's at the mass below.
- ``mesh``: the mesh file (absolute ``file``, multiplied by ``scale``). It is convex when
  ``volume / hull volume > CONVEX_RATIO`` (a watertight mesh; 0.99: a dent of 1% of the
  volume is below what a 6 mm fingertip resolves on a 3-12 cm object), and then its convex
  hull is the collision shape; otherwise, up to ``FACETS_MAX_FACES`` faces, its facets
  (one thin convex prism per face, :func:`facet_prisms`: the faceted surface itself), and
  above that (or with ``collision = "decomposition"``) an approximate convex decomposition by CoACD
  (Wei et al. 2022, threshold ``COACD_THRESHOLD`` = 0.05, CoACD's default concavity), whose
  parts are cached by content (:mod:`dexqp.cache`, kind ``"coacd"``: the parts' vertices
  and faces concatenated, with offsets). MuJoCo collides mesh geoms through their convex
  hulls, so every part must be convex: the hull and CoACD's parts are.

Mass and inertia: m from the result's ``load.mass`` when present and positive, else
``DEFAULT_MASS`` = 0.15 kg (the issue's test object). The inertia is the solid's at
uniform density (trimesh's mass properties for meshes; the formulas
``2/5 m r^2`` (sphere), ``m/5 (b^2 + c^2), ..`` (ellipsoid, in its axes),
``m r^2 / 2`` about the axis and ``m (3 r^2 + h^2) / 12`` across it (cylinder)),
moved to the planner's centre of mass c (``model.center_of_mass``) by the parallel-axis
theorem ``I_c = I_g + m (|d|^2 I - d d^T)``, ``d = c - g`` (g the solid's centroid): the
free body's centre of mass is the point the planner took torques about.

Normals: the simulator's contact normal on a mesh is the normal of the face it touches,
which on a coarse mesh can differ much from the planner's interpolated (smooth) normal at
the same point (measured: up to 52 degrees on a 470-face benchmark mesh).
:meth:`SimObject.contact_normals` gives the faces' normals; the validation squeezes
along them (the grasp at the planned points, on the polyhedron that is simulated) and
reports each site's deviation from the planned normal.

Sites: :meth:`SimObject.site_distances` is each site's signed distance to the collision
shape (positive outside; for the parts' union the smallest over the parts, exact outside
and the depth inside the deepest part). A site farther than ``SITE_TOLERANCE`` = 2 mm
from the shape makes the test meaningless (the fingertip would touch another surface than
the one planned on): :func:`check_sites` refuses it with one line.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dexqp.cache import load_arrays, save_arrays
from dexqp.errors import InputError

DEFAULT_MASS = 0.15  # [kg]
CONVEX_RATIO = 0.99
COACD_THRESHOLD = 0.05
SITE_TOLERANCE = 2e-3  # [m]
CYLINDER_EXTENSION = 0.03  # [m] beyond the outermost site, each way
#: a mesh's collision shapes: "auto" (the hull of a convex mesh; else the facets up to
#: FACETS_MAX_FACES faces, CoACD's parts above), "facets" (one thin prism per face: the
#: faceted surface itself, :func:`facet_prisms`) or "decomposition" (CoACD's parts)
COLLISION_SHAPES = ("auto", "facets", "decomposition")
#: "auto" simulates a non-convex mesh of at most this many faces as its facets: the
#: surface the planner planned on (the fingertip's offset model is exact on it), where
#: CoACD's parts add volume and turn the normals (measured: docs/validation.md, "Which
#: criterion makes grasps hold"). The facets cost more to simulate as the faces grow
#: (one validation, 2-core machine under load: 0.9 s of CPU at 296 faces, 1.7 s at 1184,
#: 3.8 s at 4736), so larger meshes keep CoACD's handful of cached parts.
FACETS_MAX_FACES = 2000
#: depth of the facet prisms below the surface [m]
FACET_DEPTH = 3e-3
CACHE_KIND = "coacd"
CACHE_VERSION = 1


@dataclass(frozen=True)
class Part:
    """One collision geom: a MuJoCo primitive (``kind`` "sphere", "ellipsoid",
    "cylinder": ``size`` as MuJoCo reads it, ``pos`` [m], ``rotation`` 3 x 3) or a convex
    mesh (``kind`` "mesh": ``vertices`` (V, 3) [m], ``faces`` (F, 3), object frame)."""

    kind: str
    size: tuple = ()
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None


@dataclass(frozen=True)
class SimObject:
    """The simulated object.

    Attributes:
        kind: the result's object kind.
        parts: the collision geoms.
        shape: "primitive", "finite cylinder" (of an infinite one), "hull" or
            "decomposition".
        mass: m [kg]; mass_source: "load" or "default".
        center_of_mass: c [m], object frame.
        inertia: (3, 3) about c [kg m^2].
        cache_source: for a decomposition, "built" or "disk"; else "".
        describe: the result's object block.
    """

    kind: str
    parts: tuple
    shape: str
    mass: float
    mass_source: str
    center_of_mass: np.ndarray
    inertia: np.ndarray
    cache_source: str
    describe: dict
    surface: object = None  # trimesh.Trimesh of a mesh object (its faces), else None

    def contact_normals(self, points, planned, radius: float = 0.0) -> np.ndarray:
        """The outward normals (m, 3) the simulated surface has at the points: for a mesh
        the normal of its face nearest each point (the polyhedron the simulator collides
        with), for the exact primitives the planned normals ``planned`` (m, 3).

        With a fingertip ``radius`` r > 0 [m] (a plan on the mesh's offset surface,
        :mod:`dexqp.geometry.offset`), a mesh's normal is that of a ball of radius r
        centred at ``c = p + r n_planned`` touching the mesh: ``(c - q) / |c - q|``, q the
        mesh point closest to c (the face normal on a face, between the faces' normals
        around an edge)."""
        planned = np.atleast_2d(np.asarray(planned, dtype=float))
        planned = planned / np.linalg.norm(planned, axis=1, keepdims=True)
        if self.surface is None:
            return planned
        import trimesh

        x = np.atleast_2d(np.asarray(points, dtype=float))
        if radius > 0:
            c = x + radius * planned
            q, dist, _ = trimesh.proximity.closest_point(self.surface, c)
            return (c - q) / np.maximum(dist, 1e-12)[:, None]
        _, _, face = trimesh.proximity.closest_point(self.surface, x)
        return np.asarray(self.surface.face_normals[face], dtype=float)

    def site_distances(self, points) -> np.ndarray:
        """Signed distance [m] of each point (m, 3) to the collision shape (+ outside)."""
        x = np.atleast_2d(np.asarray(points, dtype=float))
        return np.min([_part_distance(p, self.describe, x) for p in self.parts], axis=0)


def _rotation(block: dict, key: str) -> np.ndarray:
    return np.asarray(block.get(key, np.eye(3)), dtype=float).reshape(3, 3)


def _axis_rotation(axis) -> np.ndarray:
    """A rotation whose third column is ``axis`` (unit)."""
    z = np.asarray(axis, dtype=float)
    z = z / np.linalg.norm(z)
    a = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = a - (a @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _shift(inertia: np.ndarray, mass: float, d: np.ndarray) -> np.ndarray:
    """Parallel axis: the inertia about a point displaced by d from the centroid."""
    return inertia + mass * (float(d @ d) * np.eye(3) - np.outer(d, d))


def _part_distance(part: Part, block: dict, x: np.ndarray) -> np.ndarray:
    if part.kind == "sphere":
        return np.linalg.norm(x - part.pos, axis=1) - part.size[0]
    if part.kind == "cylinder":
        local = (x - part.pos) @ part.rotation
        dr = np.linalg.norm(local[:, :2], axis=1) - part.size[0]
        dz = np.abs(local[:, 2]) - part.size[1]
        out = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
        return out + np.minimum(np.maximum(dr, dz), 0.0)
    if part.kind == "ellipsoid":
        from dexqp.geometry.analytic import Ellipsoid

        e = Ellipsoid(part.size, part.pos, part.rotation)
        local = (x - part.pos) @ part.rotation
        inside = ((local / np.asarray(part.size)) ** 2).sum(axis=1) <= 1.0
        d = np.linalg.norm(e.project(x) - x, axis=1)
        return np.where(inside, -d, d)
    return _convex_distance(part.vertices, part.faces, x)


def _convex_distance(vertices, faces, x: np.ndarray) -> np.ndarray:
    """Signed distance to a convex polytope: exact outside (the closest point on its
    triangles, all of them, vectorised), ``max_f (n_f . (x - v_f))`` inside (the depth
    below the nearest facet's plane)."""
    from trimesh.triangles import closest_point, normals

    tri = vertices[faces]  # (F, 3, 3)
    nrm, ok = normals(tri)
    tri = tri[ok]
    m, f = len(x), len(tri)
    q = closest_point(np.tile(tri, (m, 1, 1)), np.repeat(x, f, axis=0))
    dist = np.linalg.norm(q - np.repeat(x, f, axis=0), axis=1).reshape(m, f).min(axis=1)
    depth = ((x[:, None, :] - tri[None, :, 0]) * nrm[None]).sum(axis=2).max(axis=1)
    return np.where(depth <= 0.0, depth, dist)


def check_sites(obj: SimObject, positions, names, file: str | None = None) -> np.ndarray:
    """The sites' signed distances (m,) [m]; InputError (one line naming the site and
    its distance) when one is farther than SITE_TOLERANCE from the collision shape."""
    d = obj.site_distances(positions)
    worst = int(np.argmax(np.abs(d)))
    if abs(d[worst]) > SITE_TOLERANCE:
        raise InputError(
            f"sites[{worst}]",
            f"a site within {SITE_TOLERANCE * 1e3:g} mm of the {obj.shape} collision shape "
            f"(site {names[worst]!r} lies {d[worst] * 1e3:+.2f} mm from it)",
            None,
            file,
        )
    return d


def _mass(result: dict) -> tuple[float, str]:
    load = result.get("load")
    if isinstance(load, dict):
        m = load.get("mass")
        if isinstance(m, (int, float)) and np.isfinite(m) and m > 0:
            return float(m), "load"
    return DEFAULT_MASS, "default"


def _number(block: dict, key: str, file, shape=None):
    v = block.get(key)
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or not np.all(np.isfinite(a)) or (shape is not None and a.shape != shape):
        what = "a finite number" if shape is None else f"numbers of shape {shape}"
        raise InputError(f"object.{key}", what, v, file)
    return a if shape is not None else float(a)


def sim_object(result: dict, file: str | None = None, collision: str = "auto") -> SimObject:
    """The :class:`SimObject` of a result (its ``object``, ``model`` and ``load``);
    ``collision`` picks a mesh's collision shape (:data:`COLLISION_SHAPES`)."""
    if collision not in COLLISION_SHAPES:
        raise InputError("collision", " or ".join(COLLISION_SHAPES), collision, file)
    block = result.get("object")
    if not isinstance(block, dict) or "kind" not in block:
        raise InputError("object", "an object block with a kind", block, file)
    kind = block["kind"]
    mass, source = _mass(result)
    try:
        c = np.asarray(result.get("model", {}).get("center_of_mass", (0, 0, 0)), dtype=float)
    except (TypeError, ValueError):
        c = np.full(1, np.nan)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        got = result.get("model", {}).get("center_of_mass")
        raise InputError("model.center_of_mass", "3 finite numbers [m]", got, file)
    if kind == "sphere":
        r, g = _number(block, "radius", file), _number(block, "center", file, (3,))
        parts = (Part("sphere", (r,), g),)
        inertia = 0.4 * mass * r**2 * np.eye(3)
        return SimObject(
            kind, parts, "primitive", mass, source, c, _shift(inertia, mass, c - g), "", block
        )
    if kind == "ellipsoid":
        radii, g = _number(block, "radii", file, (3,)), _number(block, "center", file, (3,))
        R = _rotation(block, "rotation")
        a2 = radii**2
        local = mass / 5.0 * np.diag([a2[1] + a2[2], a2[0] + a2[2], a2[0] + a2[1]])
        parts = (Part("ellipsoid", tuple(radii), g, R),)
        inertia = _shift(R @ local @ R.T, mass, c - g)
        return SimObject(kind, parts, "primitive", mass, source, c, inertia, "", block)
    if kind == "cylinder":
        r, h = _number(block, "radius", file), _number(block, "height", file)
        g = _number(block, "center", file, (3,))
        R = _axis_rotation(_number(block, "axis", file, (3,)))
        parts, inertia = _solid_cylinder(r, h, g, R, mass, c)
        return SimObject(kind, parts, "primitive", mass, source, c, inertia, "", block)
    if kind == "infinite_cylinder":
        r, g = _number(block, "radius", file), _number(block, "center", file, (3,))
        axis = _number(block, "axis", file, (3,))
        R = _axis_rotation(axis)
        h = 2.0 * (_axial_extent(result, g, R[:, 2]) + CYLINDER_EXTENSION)
        parts, inertia = _solid_cylinder(r, h, g, R, mass, c)
        return SimObject(kind, parts, "finite cylinder", mass, source, c, inertia, "", block)
    if kind == "mesh":
        return _mesh_object(block, mass, source, c, file, collision)
    raise InputError("object.kind", "sphere, ellipsoid, cylinder or mesh", kind, file)


def _solid_cylinder(r: float, h: float, g, R, mass: float, c):
    """The part and the inertia [kg m^2] about c of a solid cylinder of radius r and
    height h [m] centred at g with axis R[:, 2]: ``I = diag(m (3 r^2 + h^2) / 12,
    m (3 r^2 + h^2) / 12, m r^2 / 2)`` in its frame, shifted to c (parallel axes)."""
    across = mass * (3 * r**2 + h**2) / 12.0
    local = np.diag([across, across, 0.5 * mass * r**2])
    return (Part("cylinder", (r, 0.5 * h), g, R),), _shift(R @ local @ R.T, mass, c - g)


def _axial_extent(result: dict, center: np.ndarray, axis: np.ndarray) -> float:
    """The largest |(p_i - center) . axis| [m] over the result's sites (0 without any)."""
    try:
        p = np.array([s["position"] for s in result.get("sites", [])], dtype=float)
    except (KeyError, TypeError, ValueError):
        return 0.0
    return float(np.abs((p.reshape(-1, 3) - center) @ axis).max()) if p.size else 0.0


def _load_mesh(block: dict, file):
    import trimesh

    path = block.get("file")
    if not isinstance(path, str) or not Path(path).is_file():
        raise InputError("object.file", "an existing mesh file (absolute path)", path, file)
    scale = _number(block, "scale", file)
    from dexqp.geometry.mesh_file import read_triangle_mesh

    try:
        tm = read_triangle_mesh(Path(path))  # the planner's checked reader
    except InputError as exc:
        raise exc.with_file(file) if file else exc from None
    tm = trimesh.Trimesh(np.asarray(tm.vertices) * scale, np.asarray(tm.faces), process=True)
    return tm


def decompose(vertices: np.ndarray, faces: np.ndarray) -> tuple[list[tuple], str]:
    """CoACD's convex parts [(V_k, F_k)] of a mesh (each stored as its convex hull, wound
    outward), cached by content; and where they came from ("disk" or "built")."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    h.update(f"coacd threshold {COACD_THRESHOLD} seed 0 v{CACHE_VERSION}".encode())
    key = h.hexdigest()[:32]
    stored = load_arrays(CACHE_KIND, key, CACHE_VERSION)
    if stored is not None:
        vo, fo = stored["vertex_offsets"], stored["face_offsets"]
        parts = [
            (
                stored["vertices"][vo[k] : vo[k + 1]],
                stored["faces"][fo[k] : fo[k + 1]],
            )
            for k in range(len(vo) - 1)
        ]
        return parts, "disk"
    import coacd

    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64))
    raw = coacd.run_coacd(mesh, threshold=COACD_THRESHOLD, seed=0)
    parts = [_hull_arrays(v, f) for v, f in raw]
    vo = np.cumsum([0] + [len(v) for v, _ in parts])
    fo = np.cumsum([0] + [len(f) for _, f in parts])
    save_arrays(
        CACHE_KIND,
        key,
        CACHE_VERSION,
        {
            "vertices": np.concatenate([v for v, _ in parts]),
            "faces": np.concatenate([f for _, f in parts]),
            "vertex_offsets": vo,
            "face_offsets": fo,
        },
    )
    return parts, "built"


def _hull_arrays(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull's (vertices, faces) of a mesh: consistently wound outward."""
    import trimesh

    hull = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=True)
    hull = hull.convex_hull
    return np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64)


def facet_prisms(vertices: np.ndarray, faces: np.ndarray, depth: float = FACET_DEPTH):
    """One convex part per face: the triangle and its copy ``depth`` [m] below it along the
    face's inward normal (a prism of 6 vertices, 8 triangles wound outward). Their union
    is a shell under the mesh whose outer surface is the mesh itself (exact where the
    solid is thicker than ``depth``)."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    ok = area2 > 1e-14
    tri, n = tri[ok], n[ok] / area2[ok, None]
    pf = np.array(
        [[0, 1, 2], [3, 5, 4], [0, 3, 4], [0, 4, 1], [1, 4, 5], [1, 5, 2], [2, 5, 3], [2, 3, 0]]
    )
    return [(np.vstack([t, t - depth * nf]), pf) for t, nf in zip(tri, n)]


def _mesh_object(
    block: dict, mass: float, source: str, c: np.ndarray, file, collision: str = "auto"
) -> SimObject:
    tm = _load_mesh(block, file)
    hull = tm.convex_hull
    convex = tm.is_watertight and tm.volume > CONVEX_RATIO * hull.volume
    if collision == "auto" and not convex:
        collision = "facets" if len(tm.faces) <= FACETS_MAX_FACES else "decomposition"
    if collision == "facets":
        parts = tuple(
            Part("mesh", vertices=v, faces=f) for v, f in facet_prisms(tm.vertices, tm.faces)
        )
        shape, cache = "facets", ""
    elif convex and collision == "auto":
        v, f = _hull_arrays(tm.vertices, tm.faces)
        parts, shape, cache = (Part("mesh", vertices=v, faces=f),), "hull", ""
    else:
        raw, cache = decompose(np.asarray(tm.vertices), np.asarray(tm.faces))
        parts = tuple(Part("mesh", vertices=v, faces=f) for v, f in raw)
        shape = "decomposition"
    solid = tm if tm.is_watertight else hull
    props = solid.mass_properties  # at density 1: mass = volume
    g = np.asarray(props["center_mass"], dtype=float)
    inertia = np.asarray(props["inertia"], dtype=float) * (mass / float(props["mass"]))
    return SimObject(
        "mesh", parts, shape, mass, source, c, _shift(inertia, mass, c - g), cache, block, tm
    )
