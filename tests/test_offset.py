"""The offset surface of a mesh (dexqp.geometry.offset): a fingertip ball's contact."""

import numpy as np
import pytest
import trimesh

from dexqp.errors import InputError
from dexqp.geometry.mesh import MeshSurface
from dexqp.geometry.offset import OffsetMeshSurface

R_TIP = 0.006
HALF = 0.02  # the box's half side [m]


@pytest.fixture(scope="module")
def box():
    return OffsetMeshSurface(MeshSurface(trimesh.creation.box(extents=[2 * HALF] * 3)), R_TIP)


def test_face_contact_is_the_face_normal(box):
    s = box.locate([0.005, 0.003, 0.05])
    np.testing.assert_allclose(s.position, [0.005, 0.003, HALF], atol=1e-12)
    np.testing.assert_allclose(s.normal, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(box.centre_of(s), [0.005, 0.003, HALF + R_TIP], atol=1e-12)
    np.testing.assert_allclose(s.curvatures, [0, 0], atol=1e-9)
    # on a face the contact moves with the centre: dp is the tangent frame itself
    np.testing.assert_allclose(s.dp, np.stack([s.t1, s.t2], axis=1), atol=1e-12)
    np.testing.assert_allclose(s.dn, 0, atol=1e-12)


@pytest.mark.parametrize("angle", [0.3, np.pi / 4, 1.2])
def test_edge_contact_rotates_between_the_faces(box, angle):
    """A point beyond the edge x = y = HALF, z = 0.004, at angle ``angle`` from +x: the
    contact is on the edge, the normal at that angle, the centre at distance r."""
    u = np.array([np.cos(angle), np.sin(angle), 0.0])
    x = np.array([HALF, HALF, 0.004]) + 0.03 * u
    s = box.locate(x)
    np.testing.assert_allclose(s.position, [HALF, HALF, 0.004], atol=1e-12)
    np.testing.assert_allclose(s.normal, u, atol=1e-12)
    c = box.centre_of(s)
    assert abs(np.linalg.norm(c - s.position) - R_TIP) < 1e-12
    # the cylinder of radius r about the edge: curvatures (1/r, 0), the contact slides
    # along the edge only
    np.testing.assert_allclose(np.sort(s.curvatures), [0, 1 / R_TIP], rtol=1e-9, atol=1e-9)
    e = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(s.dp, np.outer(e, e @ np.stack([s.t1, s.t2], axis=1)), atol=1e-12)


def test_vertex_contact_is_a_sphere(box):
    u = np.ones(3) / np.sqrt(3)
    s = box.locate(HALF * np.ones(3) + 0.02 * u)
    np.testing.assert_allclose(s.position, HALF * np.ones(3), atol=1e-12)
    np.testing.assert_allclose(s.normal, u, atol=1e-12)
    np.testing.assert_allclose(s.curvatures, [1 / R_TIP] * 2, rtol=1e-9)
    np.testing.assert_allclose(s.dp, 0, atol=1e-12)


def test_walk_over_an_edge_is_continuous(box):
    """Walking from the top face over the edge x = HALF: the normal turns from +z to +x
    continuously (steps of 0.5 mm change it by at most 0.5 mm / r rad), the contact stays
    on the box and the centre at distance r."""
    s = box.locate([0.0, 0.0, 0.05])
    normals = [s.normal]
    for _ in range(80):
        fwd = np.cross(s.normal, [0.0, -1.0, 0.0])  # +x on the top, -z on the +x face
        ds = np.array([s.t1 @ fwd, s.t2 @ fwd])
        s = box.move(s, ds * 5e-4 / np.linalg.norm(ds))
        c = box.centre_of(s)
        assert abs(np.linalg.norm(c - s.position) - R_TIP) < 1e-9
        assert np.max(np.abs(s.position)) <= HALF + 1e-12
        normals.append(s.normal)
    normals = np.array(normals)
    turn = np.arccos(np.clip(np.sum(normals[1:] * normals[:-1], axis=1), -1, 1))
    assert turn.max() <= 5e-4 / R_TIP * (1 + 1e-6)
    np.testing.assert_allclose(normals[-1], [1, 0, 0], atol=1e-9)  # down the +x face


@pytest.mark.parametrize("where", ["face", "edge", "vertex"])
def test_derivatives_match_finite_differences(box, where):
    """dp, dn, dt1, dt2 of a site against central differences of move(site, +-h e_a)."""
    x = {
        "face": [0.004, -0.007, 0.05],
        "edge": [HALF + 0.01, HALF + 0.02, 0.003],
        "vertex": [HALF + 0.01, HALF + 0.012, HALF + 0.009],
    }[where]
    s = box.locate(x)
    h = 1e-6
    for a in range(2):
        e = np.zeros(2)
        e[a] = h
        sp, sm = box.move(s, e), box.move(s, -e)
        for name in ("position", "normal", "t1", "t2"):
            fd = (getattr(sp, name) - getattr(sm, name)) / (2 * h)
            d = {"position": s.dp, "normal": s.dn, "t1": s.dt1, "t2": s.dt2}[name][:, a]
            np.testing.assert_allclose(fd, d, atol=2e-4 / R_TIP, err_msg=f"{where} {name}")


def test_sphere_mesh_behaves_like_a_sphere_of_radius_R_plus_r():
    """An icosphere of radius R: the centres lie on the sphere of radius R + r, the
    contact points on the sphere of radius R (within the faceting), the normals radial."""
    R = 0.03
    ico = trimesh.creation.icosphere(subdivisions=4, radius=R)
    o = OffsetMeshSurface(MeshSurface(ico), R_TIP)
    sag = R * (1 - np.cos(np.max(ico.edges_unique_length) / R))  # the faceting's depth
    rng = np.random.default_rng(3)
    for x in rng.normal(size=(10, 3)):
        s = o.locate(0.1 * x / np.linalg.norm(x))
        c = o.centre_of(s)
        assert abs(np.linalg.norm(c) - (R + R_TIP)) <= sag
        assert abs(np.linalg.norm(s.position) - R) <= sag
        # the normal is a face's (or between faces'): off the radial direction by at most
        # the angle a face subtends
        radial = c / np.linalg.norm(c)
        assert np.arccos(min(1.0, s.normal @ radial)) <= np.max(ico.edges_unique_length) / R
        # and the normal is the direction from the contact to the centre
        np.testing.assert_allclose(s.normal, (c - s.position) / R_TIP, atol=1e-9)


def test_sample_area_and_normals(box):
    """The box's offset (faces and edge quarter-cylinders, no vertex patches) has area
    6 (2 a)^2 + 12 (2 a) r pi / 2; every sampled normal is that of its contact."""
    sample = box.sample(600, seed=1)
    expect = 6 * (2 * HALF) ** 2 + 12 * (2 * HALF) * R_TIP * np.pi / 2
    assert abs(sample.area - expect) < 1e-12
    for p, n in zip(sample.position[:50], sample.normal[:50]):
        s = box.locate(p + 0.01 * n)
        np.testing.assert_allclose(s.normal, n, atol=1e-9)
        np.testing.assert_allclose(s.position, p, atol=1e-9)


def _l_prism() -> MeshSurface:
    """An L-shaped prism (cm): the L (0,0) (4,0) (4,2) (2,2) (2,4) (0,4) in the xz-plane,
    y in [-1, 1]; its concave crease runs along y at x = z = 2 cm."""
    L = 0.01 * np.array([[0, 0], [4, 0], [4, 2], [2, 2], [2, 4], [0, 4]], dtype=float)
    V = np.array([[x, y, z] for y in (-0.01, 0.01) for x, z in L])
    cap = [(0, 1, 2), (0, 2, 3), (0, 3, 5), (3, 4, 5)]
    faces = [t for t in cap] + [(a + 6, c + 6, b + 6) for a, b, c in cap]
    for i in range(6):
        j = (i + 1) % 6
        faces += [(i, j + 6, j), (i, i + 6, j + 6)]
    return MeshSurface.from_arrays(V, np.array(faces))


def test_concave_crease_has_an_honest_jump():
    """Over the concave crease of an L the ball touches both faces at once (its centre at
    (2 cm + r, ., 2 cm + r)); walking across, the normal jumps from one face's to the
    other's."""
    o = OffsetMeshSurface(_l_prism(), R_TIP)
    s = o.locate([0.03, 0.0, 0.03])  # over the lower bar's top, near the crease
    np.testing.assert_allclose(s.normal, [0, 0, 1], atol=1e-12)
    normals = [s.normal]
    for _ in range(40):  # walk towards -x, into the crease and up the upper bar's side
        fwd = np.array([-1.0, 0.0, 0.0]) - (s.normal @ [-1.0, 0, 0]) * s.normal
        ds = np.array([s.t1 @ fwd, s.t2 @ fwd])
        s = o.move(s, ds * 5e-4 / np.linalg.norm(ds))
        normals.append(s.normal)
    c = o.centre_of(s)
    np.testing.assert_allclose(c[[0, 2]], [0.02 + R_TIP, 0.02 + R_TIP], atol=1e-9)
    # the centre is stuck in the crease (walking into the wall): distance r from both faces
    d = o.base.distance(c[None])[0]
    assert abs(d - R_TIP) < 1e-9
    assert normals[-1] @ [0, 0, 1] > 0.999 or normals[-1] @ [1, 0, 0] > 0.999
    corner = o.locate([0.02 + R_TIP, 0.0, 0.02 + R_TIP])
    np.testing.assert_allclose(o.centre_of(corner)[[0, 2]], [0.02 + R_TIP] * 2, atol=1e-9)


def test_radius_checked():
    m = MeshSurface(trimesh.creation.box(extents=[0.04] * 3))
    for bad in (0.0, -1e-3, np.nan, 1.0):
        with pytest.raises(InputError, match="object.fingertip_radius"):
            OffsetMeshSurface(m, bad)
    o = OffsetMeshSurface(m, R_TIP)
    assert o.describe()["fingertip_radius"] == R_TIP
    assert o.cache_key != m.cache_key


def test_task_file_key_and_result_record(tmp_path):
    """object.fingertip_radius builds the offset surface (0: the smooth mesh), the result's
    object block records it, and bad values are one-line errors naming the key."""
    from dexqp.io.taskfile import DEFAULT_FINGERTIP_RADIUS, build_surface

    mesh = tmp_path / "box.stl"
    trimesh.creation.box(extents=[0.04] * 3).export(mesh)
    s = build_surface({"type": "mesh", "file": "box.stl", "fingertip_radius": 0.006}, tmp_path)
    assert isinstance(s, OffsetMeshSurface) and s.describe()["fingertip_radius"] == 0.006
    plain = build_surface({"type": "mesh", "file": "box.stl", "fingertip_radius": 0}, tmp_path)
    assert isinstance(plain, MeshSurface) and "fingertip_radius" not in plain.describe()
    # "auto" (the default): the validation's fingertip without a hand, none with one
    auto = build_surface({"type": "mesh", "file": "box.stl"}, tmp_path)
    assert isinstance(auto, OffsetMeshSurface) and auto.radius == DEFAULT_FINGERTIP_RADIUS
    assert isinstance(
        build_surface({"type": "mesh", "file": "box.stl"}, tmp_path, True), MeshSurface
    )
    for bad in (-0.001, "x", 0.5):
        with pytest.raises(InputError, match="object.fingertip_radius"):
            build_surface({"type": "mesh", "file": "box.stl", "fingertip_radius": bad}, tmp_path)


def test_validation_reads_the_radius_and_the_facets_are_the_mesh():
    """The validation's fingertip radius is the result's; the facet prisms' union has the
    mesh as its outer surface (distance 0 on it, h at a point h above a face)."""
    from dexqp.validation import fingertip_radius
    from dexqp.validation.sim_object import SimObject, _convex_distance, facet_prisms

    assert fingertip_radius({"object": {"kind": "mesh", "fingertip_radius": 0.008}}) == 0.008
    assert fingertip_radius({"object": {"kind": "mesh"}}) == 0.0
    with pytest.raises(InputError, match="object.fingertip_radius"):
        fingertip_radius({"object": {"kind": "mesh", "fingertip_radius": -1}})
    box = trimesh.creation.box(extents=[0.04] * 3)
    parts = facet_prisms(box.vertices, box.faces)
    assert len(parts) == len(box.faces)
    pts = np.array([[0.005, 0.003, 0.02], [0.02, 0.02, 0.0], [0.0, 0.0, 0.025]])

    def dist(x):
        return np.min([_convex_distance(v, f, x) for v, f in parts], axis=0)

    np.testing.assert_allclose(dist(pts), [0.0, 0.0, 0.005], atol=1e-12)
    # the ball's normal at an edge: between the faces' normals (SimObject.contact_normals)
    obj = SimObject("mesh", (), "facets", 0.1, "default", np.zeros(3), np.eye(3), "", {}, box)
    u = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    n = obj.contact_normals(pts[1:2], u[None], radius=0.006)
    np.testing.assert_allclose(n[0], u, atol=1e-9)


def test_locate_sample_keeps_the_samples_normal(box):
    """The guidance locates sample points by (position, normal): an edge's sample keeps
    its normal (between the faces'), which locating the position alone would not."""
    sample = box.sample(400, seed=2)
    on_edge = np.sum(np.abs(sample.position) > HALF - 1e-12, axis=1) == 2
    assert on_edge.any()
    for p, n in zip(sample.position, sample.normal):
        s = box.locate_sample(p, n)
        np.testing.assert_allclose(s.normal, n, atol=1e-9)
        np.testing.assert_allclose(s.position, p, atol=1e-9)
    i = int(np.flatnonzero(on_edge & (np.max(np.abs(sample.normal), axis=1) < 0.99))[0])
    assert abs(box.locate(sample.position[i]).normal @ sample.normal[i]) < 0.999


def test_a_hand_plans_its_pads_on_the_mesh_offset_by_their_radius(tmp_path):
    """With a hand, ``fingertip_radius = "auto"`` is the site-making fingers' common pad
    radius (1 cm on the shipped Utah/MIT pads); a radius given, or a hand without pads,
    keeps what is asked."""
    from conftest import TASKS

    from dexqp.io.taskfile import load_task

    egg = load_task(TASKS / "utah_mit_mesh.toml")
    rho = set(egg.hand.hand.pad_radii.tolist())
    assert rho == {0.01}
    assert isinstance(egg.surface, OffsetMeshSurface) and egg.surface.radius == 0.01
    text = (TASKS / "utah_mit_mesh.toml").read_text()
    mesh = (TASKS.parent / "meshes" / "egg.stl").resolve()
    text = text.replace('file = "../meshes/egg.stl"', f'file = "{mesh.as_posix()}"')
    for given, kind, radius in ((0, MeshSurface, None), (0.004, OffsetMeshSurface, 0.004)):
        task = tmp_path / f"egg_{given}.toml"
        task.write_text(text.replace("[object]\n", f"[object]\nfingertip_radius = {given}\n", 1))
        surface = load_task(task).surface
        assert type(surface) is kind and getattr(surface, "radius", None) == radius
    # the pad centre p + rho n of a located site lies at distance rho from the facets
    site = egg.surface.locate(np.array([0.03, 0.0, 0.0]))
    centre = site.position + 0.01 * site.normal
    q, _, _ = egg.surface.base.closest(centre[None])
    assert np.linalg.norm(centre - q[0]) == pytest.approx(0.01, abs=1e-9)
