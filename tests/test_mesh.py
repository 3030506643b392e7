"""Tests of dexqp.geometry.mesh: projection, normals, curvature, derivatives, walks, cache."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dexqp.errors import InputError
from dexqp.geometry import mesh as meshmod
from dexqp.geometry.analytic import Ellipsoid, Sphere
from dexqp.geometry.closest import closest_bary
from dexqp.geometry.mesh import CACHE_STATS, MeshSurface, MeshWarning, clear_memory_cache
from dexqp.geometry.surface import UMBILIC_TOL
from dexqp.grasp.contact import primitive_wrench_derivatives, primitive_wrenches
from dexqp.grasp.object_model import vertex_wrenches

R = 0.05  # [m] sphere radius
CENTER = np.array([0.01, -0.02, 0.03])  # [m]
RADII = np.array([0.06, 0.04, 0.025])  # [m] ellipsoid semi-axes


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    """Every test writes its disk cache into its own temporary directory."""
    monkeypatch.setenv("DEXQP_CACHE_DIR", str(tmp_path / "cache"))


def _sphere_mesh(sub: int = 4) -> MeshSurface:
    tm = trimesh.creation.icosphere(subdivisions=sub, radius=R)
    tm.apply_translation(CENTER)
    return MeshSurface(tm)


def _ellipsoid_mesh() -> MeshSurface:
    tm = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    tm.vertices *= RADII
    return MeshSurface(tm)


def _interior_points(m: MeshSurface, count: int, rng) -> list[tuple[int, np.ndarray]]:
    """(face, bary) pairs well inside faces (each barycentric >= 0.2)."""
    faces = rng.integers(len(m.faces), size=count)
    b = rng.dirichlet([8.0, 8.0, 8.0], size=count)
    b = 0.2 + 0.4 * b  # in [0.2, 0.6], sums to 1
    return list(zip(faces.tolist(), b, strict=True))


def _path_length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


# ----------------------------------------------------------------------------- projection


def test_projection_lies_on_mesh_and_is_closest():
    m = _sphere_mesh()
    rng = np.random.default_rng(0)
    x = CENTER + rng.normal(scale=2 * R, size=(300, 3))  # inside and outside
    q, fid, b = m.closest(x)
    tri = m.vertices[m.faces[fid]]
    assert np.all(b >= 0) and np.allclose(b.sum(axis=1), 1.0)
    assert np.allclose(np.einsum("mk,mkx->mx", b, tri), q, atol=1e-15)
    # distance from q to the plane of its own face, and to the mesh
    assert np.max(np.abs(np.sum((q - tri[:, 0]) * m.face_normals[fid], axis=1))) < 1e-12
    assert m.distance(q).max() < 1e-12
    # the closest point: brute force over every face (tests the KD-tree pruning) ...
    mine = np.linalg.norm(x - q, axis=1)
    xs = x[:80]
    tri_all = np.broadcast_to(m.vertices[m.faces], (len(xs),) + m.faces.shape + (3,))
    xb = np.repeat(xs, len(m.faces), axis=0)
    bb = closest_bary(tri_all.reshape(-1, 3, 3), xb)
    qb = np.einsum("ck,ckx->cx", bb, tri_all.reshape(-1, 3, 3))
    brute = np.linalg.norm(xb - qb, axis=1).reshape(len(xs), -1).min(axis=1)
    assert np.allclose(mine[:80], brute, rtol=0, atol=1e-15)
    # ... and never farther than trimesh's R-tree query (an independent computation)
    _, dist, _ = trimesh.proximity.closest_point(m.mesh, x)
    assert np.all(mine <= dist + 1e-12)
    assert np.allclose(m.project(x), q)


def test_closest_point_on_a_triangle_beats_dense_sampling():
    rng = np.random.default_rng(10)
    tri = rng.normal(size=(40, 3, 3))
    x = rng.normal(scale=2.0, size=(40, 3))
    b = closest_bary(tri, x)
    assert np.all(b >= 0) and np.allclose(b.sum(axis=1), 1.0)
    best = np.linalg.norm(x - np.einsum("mk,mkx->mx", b, tri), axis=1)
    g = np.linspace(0.0, 1.0, 61)
    s, t = np.meshgrid(g, g)
    grid = np.stack([1 - s - t, s, t], axis=-1).reshape(-1, 3)
    grid = grid[grid[:, 0] >= 0]  # (G, 3) barycentric samples
    samples = np.einsum("gk,mkx->mgx", grid, tri)
    dense = np.linalg.norm(samples - x[:, None], axis=2).min(axis=1)
    assert np.all(best <= dense + 1e-12)
    assert np.all(dense - best < 0.05)  # and the sampling gets close to it


# ----------------------------------------------------------------------------- normals, curvature


def test_sphere_normals_curvature_and_umbilic_frame():
    m = _sphere_mesh()
    sphere = Sphere(R, CENTER)
    rng = np.random.default_rng(1)
    q = m.project(CENTER + rng.normal(size=(100, 3)))
    for p in q:
        sp = m.locate(p)
        radial = (p - CENTER) / np.linalg.norm(p - CENTER)
        assert np.linalg.norm(sp.normal - radial) < 1e-3
        assert np.allclose(sp.curvatures * R, 1.0, rtol=0.05)
        # umbilic by build_point's rule: the reference-axis frame, as the analytic sphere's
        k1, k2 = sp.curvatures
        assert k1 - k2 <= UMBILIC_TOL * max(abs(k1), abs(k2), 1.0 / m.length_scale)
        ref = sphere.locate(p)
        assert np.linalg.norm(sp.t1 - ref.t1) < 1e-2
        assert np.linalg.norm(sp.t2 - ref.t2) < 1e-2
        assert np.allclose(np.cross(sp.t1, sp.t2), sp.normal, atol=1e-12)


def test_vertex_curvature_tensor_is_positive_tangent():
    m = _sphere_mesh()
    N = m.vertex_normals
    P = np.eye(3) - N[:, :, None] * N[:, None, :]  # (V, 3, 3)
    assert np.allclose(m.curvature, np.swapaxes(m.curvature, 1, 2), atol=1e-9)
    assert np.max(np.abs(np.einsum("vij,vj->vi", m.curvature, N))) < 1e-9
    assert np.max(np.abs(m.curvature * R - P)) < 0.05  # dn = K dp, K = P / R on a sphere


def test_inverted_winding_is_fixed():
    tm = trimesh.creation.icosphere(subdivisions=3, radius=R)
    flipped = MeshSurface.from_arrays(tm.vertices, tm.faces[:, ::-1])
    radial = flipped.vertices / np.linalg.norm(flipped.vertices, axis=1, keepdims=True)
    assert np.min(np.sum(flipped.vertex_normals * radial, axis=1)) > 0.999
    assert np.min(np.sum(flipped.face_normals * flipped.vertices[flipped.faces[:, 0]], 1)) > 0
    sp = flipped.locate([0.0, 0.0, 2 * R])
    assert np.allclose(sp.curvatures * R, 1.0, rtol=0.05)


def test_ellipsoid_curvature_and_principal_directions():
    m = _ellipsoid_mesh()
    ell = Ellipsoid(RADII)
    rng = np.random.default_rng(2)
    rel, align = [], []
    for p in m.project(rng.normal(size=(150, 3))):
        sp = m.locate(p)
        sa = ell.locate(p)
        rel.append(np.abs(sp.curvatures - sa.curvatures) / np.abs(sa.curvatures).max())
        assert np.linalg.norm(sp.normal - sa.normal) < 2e-2
        if sa.curvatures[0] - sa.curvatures[1] > 0.3 * sa.curvatures[0]:
            align.append(abs(sp.t1 @ sa.t1))
    rel = np.array(rel)
    assert np.median(rel) < 0.02 and rel.max() < 0.15
    assert len(align) > 30 and np.min(align) > 0.98


# ----------------------------------------------------------------------------- derivatives


@pytest.mark.parametrize("shape", ["sphere", "ellipsoid"])
def test_derivatives_match_finite_differences_of_move(shape):
    m = _sphere_mesh() if shape == "sphere" else _ellipsoid_mesh()
    rng = np.random.default_rng(3)
    h = 1e-6  # [m]: the walk stays in the face
    principal = 0
    for face, b in _interior_points(m, 12, rng):
        sp = m.point_at(face, b)
        principal += sp.curvatures[0] - sp.curvatures[1] > UMBILIC_TOL * sp.curvatures[0]
        for a in range(2):
            ds = np.zeros(2)
            ds[a] = h
            plus, minus = m.move(sp, ds), m.move(sp, -ds)
            assert plus.patch[0] == face and minus.patch[0] == face
            for name, der in (("position", "dp"), ("normal", "dn"), ("t1", "dt1"), ("t2", "dt2")):
                fd = (getattr(plus, name) - getattr(minus, name)) / (2 * h)
                an = getattr(sp, der)[:, a]
                scale = max(1.0, np.linalg.norm(an))
                assert np.linalg.norm(fd - an) <= 1e-5 * scale, (name, a, fd, an)
        # the retraction is an isometry onto the face plane: dp has orthonormal columns
        assert np.allclose(sp.dp.T @ sp.dp, np.eye(2), atol=1e-12)
    if shape == "ellipsoid":
        assert principal >= 8  # the principal-direction branch of build_point was exercised


# ----------------------------------------------------------------------------- walks


@pytest.mark.parametrize("shape", ["ellipsoid", "capsule"])
def test_long_walks_cover_the_requested_length_on_the_surface(shape):
    if shape == "ellipsoid":
        m = _ellipsoid_mesh()
    else:
        m = MeshSurface(trimesh.creation.capsule(height=0.1, radius=0.03, count=[24, 24]))
    rng = np.random.default_rng(4)
    for face, b in _interior_points(m, 15, rng):
        sp = m.point_at(face, b)
        ang = rng.uniform(0, 2 * np.pi)
        L = 4.0 * m.length_scale  # [m], across many faces
        ds = L * np.array([np.cos(ang), np.sin(ang)])
        d = sp.dp @ ds
        walk = m.walk(face, b, d)
        assert walk.status == "complete"
        assert len(walk.path) > 20
        assert abs(_path_length(walk.path) - L) < 1e-9 * L
        assert abs(walk.length - L) < 1e-9 * L
        assert m.distance(walk.path).max() < 1e-9
        end = m.move(sp, ds)
        assert np.allclose(end.position, walk.path[-1], atol=1e-12)
        assert m.distance(end.position[None])[0] < 1e-9


def test_great_circle_walk_returns_to_start():
    m = _sphere_mesh()
    rng = np.random.default_rng(5)
    for face, b in _interior_points(m, 8, rng):
        sp = m.point_at(face, b)
        ang = rng.uniform(0, 2 * np.pi)
        u = np.array([np.cos(ang), np.sin(ang)])
        full = m.walk(face, b, sp.dp @ (2 * np.pi * R * u))
        assert np.linalg.norm(full.path[-1] - sp.position) < 0.05 * R
        # it stays on the great circle's plane, and half of it reaches the antipode
        axis = np.cross(sp.normal, sp.dp @ u)
        axis /= np.linalg.norm(axis)
        assert np.max(np.abs((full.path - CENTER) @ axis)) < 0.05 * R
        half = m.move(sp, np.pi * R * u)
        assert np.linalg.norm(half.position + sp.position - 2 * CENTER) < 0.05 * R


def test_box_walk_unfolds_over_the_edge_exactly():
    box = MeshSurface(trimesh.creation.box(extents=[1.0, 1.0, 1.0]))
    _, fid, b = box.closest([[0.1, -0.2, 0.7]])
    assert np.allclose(box.face_normals[fid[0]], [0, 0, 1])
    walk = box.walk(fid[0], b[0], np.array([1.0, 0.0, 0.0]))
    # 0.4 m to the edge x = 0.5, then 0.6 m down the side x = +0.5
    assert np.allclose(walk.path[-1], [0.5, -0.2, -0.1], atol=1e-12)
    assert np.allclose(box.face_normals[walk.face], [1, 0, 0])
    # a walk over the whole box: around it along x (perimeter 4 m) returns to the start
    loop = box.walk(fid[0], b[0], np.array([4.0, 0.0, 0.0]))
    assert np.allclose(loop.path[-1], [0.1, -0.2, 0.5], atol=1e-12)


def test_walks_through_vertices_and_along_edges():
    m = _sphere_mesh(sub=3)
    rng = np.random.default_rng(6)
    F, V = m.faces, m.vertices
    for _ in range(150):
        face, j = int(rng.integers(len(F))), int(rng.integers(3))
        b = np.zeros(3)
        b[j] = 1.0  # start at a vertex
        nf = m.face_normals[face]
        if rng.uniform() < 0.5:
            d = rng.normal(size=3)  # any direction, often outside this face's corner
            d -= (d @ nf) * nf
        else:
            d = V[F[face, (j + 1) % 3]] - V[F[face, j]]  # exactly along an edge
        d *= 2.0 * R / np.linalg.norm(d)
        walk = m.walk(face, b, d)
        assert walk.status == "complete"
        assert abs(_path_length(walk.path) - 2.0 * R) < 1e-9
        assert m.distance(walk.path).max() < 1e-9


def test_box_corner_walks_are_complete():
    box = MeshSurface(trimesh.creation.box(extents=[0.04, 0.06, 0.08]))
    rng = np.random.default_rng(7)
    for _ in range(100):
        q, fid, b = box.closest(rng.normal(size=(1, 3)))
        d = rng.normal(size=3)
        nf = box.face_normals[fid[0]]
        d -= (d @ nf) * nf
        d *= 0.5 / np.linalg.norm(d)  # [m], several times around the box
        walk = box.walk(fid[0], b[0], d)
        assert walk.status == "complete"
        assert abs(_path_length(walk.path) - 0.5) < 1e-9
        assert box.distance(walk.path).max() < 1e-12


# ----------------------------------------------------------------------------- open meshes


def _open_sphere():
    tm = trimesh.creation.icosphere(subdivisions=3, radius=R)
    keep = tm.triangles_center[:, 2] < 0.8 * R  # a hole around the north pole
    return trimesh.Trimesh(tm.vertices, tm.faces[keep], process=False)


def test_open_mesh_warns_and_has_no_center_of_mass():
    with pytest.warns(MeshWarning, match="centre of mass"):
        m = MeshSurface(_open_sphere())
    assert not m.watertight
    assert m.default_center_of_mass() is None
    assert m.describe()["watertight"] is False
    radial = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    assert np.min(np.sum(m.vertex_normals * radial, axis=1)) > 0.99  # still outward
    # a walk toward the hole stops on its boundary edge, on the mesh
    sp = m.locate([0.0, 0.3 * R, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    ds = np.array([sp.t1 @ up, sp.t2 @ up]) * 3 * R
    face, b = sp.patch
    walk = m.walk(face, b, sp.dp @ ds)
    assert walk.status == "boundary"
    assert walk.length < 3 * R
    assert m.distance(walk.path).max() < 1e-9
    assert walk.path[-1][2] > 0.5 * R


def test_watertight_center_of_mass_and_torque_scale():
    box = trimesh.creation.box(extents=[0.02, 0.04, 0.06])
    box.apply_translation([0.1, 0.2, 0.3])
    m = MeshSurface(box)
    assert m.watertight
    assert np.allclose(m.default_center_of_mass(), [0.1, 0.2, 0.3], atol=1e-12)
    c = m.default_center_of_mass()
    assert np.isclose(m.default_torque_scale(c), 0.5 * np.linalg.norm([0.02, 0.04, 0.06]))
    assert np.isclose(m.length_scale, 0.5 * np.linalg.norm([0.02, 0.04, 0.06]))


# ----------------------------------------------------------------------------- input


def test_merges_duplicate_vertices_and_drops_degenerate_faces():
    tm = trimesh.creation.icosphere(subdivisions=2, radius=R)
    soup_v = tm.vertices[tm.faces].reshape(-1, 3)  # every face its own three vertices
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    degenerate = np.array([[0, 0, 1]])  # repeated vertex
    m = MeshSurface.from_arrays(soup_v, np.vstack([soup_f, degenerate]))
    assert len(m.vertices) == len(tm.vertices)
    assert len(m.faces) == len(tm.faces)
    assert m.watertight


@pytest.mark.parametrize("ext", ["stl", "obj", "ply", "glb"])
def test_load_formats(tmp_path, ext):
    tm = trimesh.creation.icosphere(subdivisions=2, radius=R)
    tm.apply_translation(CENTER)
    path = tmp_path / f"ball.{ext}"
    tm.export(str(path))
    m = MeshSurface.from_file(path, scale=2.0)
    assert len(m.vertices) == len(tm.vertices) and len(m.faces) == len(tm.faces)
    assert m.watertight
    assert np.allclose(np.sort(m.vertices, axis=0), np.sort(2.0 * tm.vertices, axis=0), atol=1e-6)
    d = m.describe()
    assert d["kind"] == "mesh" and d["file"] == str(path) and d["faces"] == len(tm.faces)
    assert d["vertices"] == len(tm.vertices) and d["cache_key"] == m.cache_key


def test_missing_unreadable_and_empty_files(tmp_path):
    missing = tmp_path / "nothere.stl"
    with pytest.raises(InputError, match="nothere.stl") as err:
        MeshSurface.from_file(missing)
    assert err.value.key == "object.file"
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"this is not a mesh\x00\x01\x02")
    with pytest.raises(InputError, match="garbage.ply"):
        MeshSurface.from_file(garbage)
    empty = tmp_path / "points.obj"
    empty.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(InputError) as err:
        MeshSurface.from_file(empty)
    assert err.value.key == "object.file" and "points.obj" in str(err.value)
    with pytest.raises(InputError):
        MeshSurface.from_file(tmp_path / "ball.xyz")


def test_bad_arrays():
    with pytest.raises(InputError):
        MeshSurface.from_arrays(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(InputError):
        MeshSurface.from_arrays(np.eye(3), [[0, 1, 3]])
    with pytest.raises(InputError):
        MeshSurface.from_arrays(np.zeros((3, 3)), [[0, 1, 2]])  # only a degenerate face
    with pytest.raises(InputError):
        MeshSurface.from_arrays(np.eye(3), [[0, 1, 2]], scale=-1.0)


# ----------------------------------------------------------------------------- cache


def _unique_mesh(seed: int) -> trimesh.Trimesh:
    tm = trimesh.creation.icosphere(subdivisions=3, radius=R)
    tm.vertices += np.random.default_rng(seed).normal(scale=1e-4, size=tm.vertices.shape)
    return tm


def test_memory_cache_hit():
    tm = _unique_mesh(11)
    clear_memory_cache()
    builds = CACHE_STATS["builds"]
    first = MeshSurface(tm)
    assert first.cache_source == "built" and CACHE_STATS["builds"] == builds + 1
    hits = CACHE_STATS["memory_hits"]
    second = MeshSurface(tm)
    assert second.cache_source == "memory" and CACHE_STATS["memory_hits"] == hits + 1
    assert CACHE_STATS["builds"] == builds + 1
    assert second.cache_key == first.cache_key
    assert second.curvature is first.curvature
    other = MeshSurface(_unique_mesh(12))
    assert other.cache_key != first.cache_key


def test_disk_cache_round_trip(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXQP_CACHE_DIR", str(tmp_path / "disk"))
    tm = _unique_mesh(13)
    clear_memory_cache()
    built = MeshSurface(tm)
    assert built.cache_source == "built"
    assert (tmp_path / "disk" / f"mesh-{built.cache_key}.npz").is_file()
    clear_memory_cache()
    disk_hits = CACHE_STATS["disk_hits"]
    loaded = MeshSurface(tm)
    assert loaded.cache_source == "disk" and CACHE_STATS["disk_hits"] == disk_hits + 1
    for name in meshmod._MODEL_ARRAYS:
        assert np.array_equal(built._model[name], loaded._model[name], equal_nan=True), name
    p = np.array([0.01, 0.02, 0.04])
    a, b = built.locate(p), loaded.locate(p)
    assert np.array_equal(a.position, b.position) and np.array_equal(a.dt1, b.dt1)


def test_unwritable_cache_directory_is_skipped(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("DEXQP_CACHE_DIR", str(blocker / "cache"))
    clear_memory_cache()
    writes = CACHE_STATS["disk_writes"]
    m = MeshSurface(_unique_mesh(14))
    assert m.cache_source == "built" and CACHE_STATS["disk_writes"] == writes


def test_stale_cache_file_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXQP_CACHE_DIR", str(tmp_path))
    tm = _unique_mesh(15)
    key = MeshSurface(tm).cache_key
    (tmp_path / f"mesh-{key}.npz").write_bytes(b"corrupt")
    clear_memory_cache()
    assert MeshSurface(tm).cache_source == "built"


# ----------------------------------------------------------------------------- object model


def test_vertex_wrenches_match_the_analytic_sphere():
    m = _sphere_mesh(sub=3)
    sphere = Sphere(R, CENTER)
    mu, k, rho = 0.5, 4, R
    W, dW = vertex_wrenches(m, mu, k, CENTER, rho)
    nV = len(m.vertices)
    assert W.shape == (nV, k, 6) and dW.shape == (nV, k, 6, 2)
    assert vertex_wrenches(m, mu, k, CENTER, rho)[0] is W  # memoised
    assert not W.flags.writeable and not dW.flags.writeable
    pts = [sphere.locate(v) for v in m.vertices]
    args = [np.array([getattr(q, a) for q in pts]) for a in ("position", "normal", "t1", "t2")]
    ders = [np.array([getattr(q, a) for q in pts]) for a in ("dp", "dn", "dt1", "dt2")]
    W_ref = primitive_wrenches(*args, mu, k, CENTER, rho)
    dW_ref = primitive_wrench_derivatives(*args, *ders, mu, k, CENTER, rho)
    assert np.max(np.abs(W - W_ref)) < 1e-9
    assert np.max(np.abs(dW - dW_ref)) * R < 0.05
    W2, _ = vertex_wrenches(m, 0.8, 6, CENTER, rho)
    assert W2.shape == (nV, 6, 6)


def test_vertex_curvature_derivative_is_small_on_sphere_and_not_on_ellipsoid():
    sphere = _sphere_mesh(sub=3)
    ell = _ellipsoid_mesh()
    c_sphere = np.median(np.linalg.norm(sphere.curvature_derivative.reshape(-1, 27), axis=1))
    c_ell = np.median(np.linalg.norm(ell.curvature_derivative.reshape(-1, 27), axis=1))
    assert c_sphere * R**2 < 0.05
    assert c_ell * RADII.min() ** 2 > 0.1


def test_move_zero_and_foreign_site():
    m = _sphere_mesh(sub=3)
    sp = m.locate(CENTER + [0.0, 0.0, 2 * R])
    assert m.move(sp, [0.0, 0.0]) is sp
    foreign = Sphere(R, CENTER).locate(CENTER + [0.03, 0.0, 0.04])  # patch None
    moved = m.move(foreign, [0.01, 0.0])
    assert m.distance(moved.position[None])[0] < 1e-9
    assert np.isclose(
        np.linalg.norm(moved.position - m.project(foreign.position[None])[0]), 0.01, rtol=0.05
    )


def test_walk_crossing_limit_truncates_with_a_warning(monkeypatch):
    m = _sphere_mesh(sub=3)
    monkeypatch.setattr(meshmod, "TOL", meshmod.MeshTolerances(crossing_factor=0))
    sp = m.point_at(0, np.full(3, 1.0 / 3.0))
    with pytest.warns(MeshWarning, match="truncated"):
        walk = m.walk(0, np.full(3, 1.0 / 3.0), sp.dp @ np.array([R, 0.0]))
    assert walk.status == "truncated" and walk.length < R
    assert m.distance(walk.path).max() < 1e-12


def test_is_a_surface_of_kind_mesh():
    from dexqp.geometry.surface import Surface

    m = _sphere_mesh(sub=2)
    assert isinstance(m, Surface) and m.kind == "mesh"
    assert set(m.describe()) >= {"kind", "file", "faces", "vertices", "watertight", "cache_key"}
    assert m.describe()["file"] is None


def test_vertex_frames_match_the_analytic_ellipsoid():
    m = _ellipsoid_mesh()
    ell = Ellipsoid(RADII)
    fr = m.vertex_frames()
    err_dn, err_dt1 = [], []
    for k in range(0, len(m.vertices), 5):
        a = ell.locate(fr["position"][k])
        if a.curvatures[0] - a.curvatures[1] < 0.3 * a.curvatures[0]:
            continue  # near an umbilic the principal frame is ill-conditioned
        sign = 1.0 if fr["t1"][k] @ a.t1 > 0 else -1.0
        assert abs(fr["t1"][k] @ a.t1) > 0.98
        err_dn.append(np.linalg.norm(fr["dn"][k] - sign * a.dn))
        err_dn[-1] /= np.linalg.norm(a.dn)
        # flipping (t1, t2) flips both coordinates and t1 itself: dt1 is unchanged
        err_dt1.append(np.linalg.norm(fr["dt1"][k] - a.dt1))
        err_dt1[-1] /= np.linalg.norm(a.dt1)
    assert len(err_dt1) > 100
    assert np.median(err_dn) < 0.02 and np.median(err_dt1) < 0.05


def test_locate_samples_keeps_the_face_a_sample_was_drawn_on():
    """A box with a sheet of zero thickness (two overlapping triangles in the plane z = 0,
    vertices of their own, opposite normals): the samples on the sheet keep their own
    normal, where locate takes one face for both sides; every other sample is located
    exactly as locate does."""
    import warnings

    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    n0 = len(box.vertices)
    front = [[0.03, -0.01, 0.0], [0.06, -0.01, 0.0], [0.03, 0.02, 0.0]]  # normal +z
    back = [[0.031, -0.012, 0.0], [0.031, 0.018, 0.0], [0.062, -0.012, 0.0]]  # normal -z
    v = np.vstack([box.vertices, front, back])
    faces = np.vstack([box.faces, [[n0, n0 + 1, n0 + 2], [n0 + 3, n0 + 4, n0 + 5]]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # not watertight: beside the point
        mesh = MeshSurface.from_arrays(v, faces)
    sample = mesh.sample(4000, 0)
    sheet = (np.abs(sample.position[:, 2]) < 1e-15) & (sample.position[:, 0] > 0.03)
    assert sheet.sum() >= 100
    located = mesh.locate_samples(sample.position, sample.normal)
    np.testing.assert_allclose([p.normal for p in located], sample.normal, atol=1e-9)
    np.testing.assert_allclose([p.position for p in located], sample.position, atol=1e-12)
    plain = [mesh.locate(x) for x in sample.position[sheet]]
    assert any(np.dot(p.normal, n) < 0 for p, n in zip(plain, sample.normal[sheet]))
    for i in np.flatnonzero(~sheet)[::40]:
        q = mesh.locate(sample.position[i])
        np.testing.assert_array_equal(q.normal, located[i].normal)
        np.testing.assert_array_equal(q.t1, located[i].t1)
