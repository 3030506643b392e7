"""The sampled augmented object model (dexqp.grasp.object_model.ObjectModel): contributions
against independent computations and closed forms, memoisation and the content cache."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dexqp.geometry.analytic import CappedCylinder, Ellipsoid, Sphere
from dexqp.geometry.mesh import MeshSurface
from dexqp.geometry.sampling import SurfaceSample
from dexqp.grasp import object_model
from dexqp.grasp.contact import primitive_wrenches
from dexqp.grasp.object_model import CACHE_STATS, DEFAULT_COUNT, ObjectModel
from dexqp.grasp.soft_contact import soft_primitive_wrenches
from dexqp.grasp.wrench_set import DIRECTIONS, support

MU, K = 0.5, 4
CENTER = np.array([0.002, -0.001, 0.003])


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    """Every test with its own empty disk cache and an empty memory cache."""
    monkeypatch.setenv("DEXQP_CACHE_DIR", str(tmp_path / "cache"))
    object_model.clear_memory_cache()
    yield
    object_model.clear_memory_cache()


def loop_contributions(W: np.ndarray) -> np.ndarray:
    """C[i, j] = max(0, max_e D_j . w_ie) by plain loops."""
    C = np.zeros((W.shape[0], 12))
    for i in range(W.shape[0]):
        for j in range(12):
            C[i, j] = max(0.0, max(float(DIRECTIONS[j] @ w) for w in W[i]))
    return C


@pytest.mark.parametrize(
    "surface",
    [Sphere(0.04), Ellipsoid([0.02, 0.03, 0.05]), CappedCylinder(0.02, 0.06)],
    ids=["sphere", "ellipsoid", "cylinder"],
)
def test_hard_contributions_equal_the_primitive_wrenches(surface):
    model = ObjectModel.build(surface, 300, seed=1)
    s = model.sample
    rho = surface.default_torque_scale(CENTER)
    C = model.contributions(MU, K, CENTER, rho)
    W = primitive_wrenches(s.position, s.normal, s.t1, s.t2, MU, K, CENTER, rho)
    assert C.shape == (300, 12)
    assert np.allclose(C, loop_contributions(W), atol=1e-14)
    # a set's support is the sum of its rows
    pick = [3, 77, 150, 299]
    assert np.allclose(C[pick].sum(axis=0), support(W[pick], DIRECTIONS), atol=1e-13)


def test_soft_contributions_equal_the_soft_wrenches():
    surface = Ellipsoid([0.02, 0.03, 0.05])
    model = ObjectModel.build(surface, 200, seed=2)
    s = model.sample
    rho, gamma = 0.05, 0.004
    C = model.contributions(MU, K, CENTER, rho, gamma=gamma)
    W = soft_primitive_wrenches(s.position, s.normal, s.t1, s.t2, MU, K, CENTER, rho, gamma)
    assert W.shape == (200, 2 * K, 6)
    assert np.allclose(C, loop_contributions(W), atol=1e-14)
    # torsion adds gamma / rho |n_j| to a moment column (both signs are present)
    hard = model.contributions(MU, K, CENTER, rho)
    assert np.all(C >= hard - 1e-15)
    assert np.any(C[:, 3:6] > hard[:, 3:6] + 0.5 * gamma / rho * np.abs(s.normal).max())


def test_sphere_closed_forms():
    """At (-R, 0, 0) (outward normal -x) every pyramid edge pushes along +x with unit normal
    component: C[Fx+] = 1, C[Fx-] = 0, and C[Fy+-] = C[Fz+-] = mu (k = 4 edges along
    +-t1, +-t2, which span y and z there). With rho = R and c the centre, the moment is
    R n x mu t / R = mu n x t: C[Mx] = 0 (n x t is perpendicular to n = -x)."""
    R = 0.05
    sphere = Sphere(R)
    point = sphere.locate([-R, 0.0, 0.0])
    sample = SurfaceSample.from_points([point], area=4 * np.pi * R**2, seed=0)
    C = ObjectModel.from_sample(sphere, sample).contributions(MU, K, np.zeros(3), R)
    assert C[0, 0] == pytest.approx(1.0, abs=1e-15)
    assert C[0, 6] == pytest.approx(0.0, abs=1e-15)
    for j in (1, 2, 7, 8):  # Fy+, Fz+, Fy-, Fz-
        assert C[0, j] == pytest.approx(MU, abs=1e-14)
    assert C[0, 3] == pytest.approx(0.0, abs=1e-15) and C[0, 9] == pytest.approx(0.0, abs=1e-15)
    for j in (4, 5, 10, 11):  # My, Mz: n x (+-mu t) = +-mu (the other tangent)
        assert C[0, j] == pytest.approx(MU, abs=1e-14)
    # over the whole sphere, C[Fx+] = max_e (-n_x + mu t_e . x) <= sqrt(1 + mu^2), with
    # equality where an edge points along +x (n_x = -1 / sqrt(1 + mu^2), t_e in the x-n plane)
    model = ObjectModel.build(sphere, 2000)
    Cs = model.contributions(MU, K, np.zeros(3), R)
    assert Cs[:, 0].max() <= np.sqrt(1 + MU**2) + 1e-12
    assert Cs[:, 0].max() == pytest.approx(np.sqrt(1 + MU**2), abs=1e-3)


def test_contributions_are_memoised_per_parameters():
    model = ObjectModel.build(Sphere(0.03), 100)
    C = model.contributions(MU, K, CENTER, 0.03)
    assert model.contributions(MU, K, tuple(CENTER), 0.03) is C
    assert model.contributions(MU, 6, CENTER, 0.03) is not C
    assert not np.allclose(model.contributions(0.8, K, CENTER, 0.03), C)
    with pytest.raises(ValueError):
        C[0, 0] = 1.0


def test_model_contacts_are_the_sample():
    model = ObjectModel.build(CappedCylinder(0.02, 0.05), 123, seed=4)
    assert len(model) == model.count == 123 == len(model.contacts)
    assert np.array_equal(model.contacts.positions, model.sample.position)
    assert np.array_equal(model.contacts.t1, model.sample.t1)
    assert model.contacts.orthonormality_error() < 1e-12
    assert model.build_s >= 0.0 and model.source == "built"


def test_default_count_gives_a_model():
    model = ObjectModel.build(Sphere(0.05))
    assert model.count == DEFAULT_COUNT
    assert model.sample.spacing == pytest.approx(np.sqrt(4 * np.pi * 0.05**2 / DEFAULT_COUNT))


def test_analytic_model_is_cached_in_memory_only(tmp_path):
    before = dict(CACHE_STATS)
    a = ObjectModel.build(Sphere(0.05), 400, seed=3)
    b = ObjectModel.build(Sphere(0.05), 400, seed=3)  # another instance, same content
    assert a.source == "built" and b.source == "memory"
    assert b.sample is a.sample
    assert CACHE_STATS["builds"] == before["builds"] + 1
    assert CACHE_STATS["memory_hits"] == before["memory_hits"] + 1
    assert ObjectModel.build(Sphere(0.05), 400, seed=4).source == "built"
    assert ObjectModel.build(Sphere(0.05), 401, seed=3).source == "built"
    assert ObjectModel.build(Sphere(0.051), 400, seed=3).source == "built"
    cache = tmp_path / "cache"
    assert not cache.exists() or not list(cache.glob("object-model-*"))


def test_mesh_model_is_cached_on_disk_by_content(tmp_path):
    mesh = trimesh.creation.annulus(r_min=0.01, r_max=0.03, height=0.02)
    a = ObjectModel.build(MeshSurface(mesh), 500, seed=1)
    assert a.source == "built"
    files = list((tmp_path / "cache").glob("object-model-*.npz"))
    assert len(files) == 1
    object_model.clear_memory_cache()
    before = dict(CACHE_STATS)
    b = ObjectModel.build(MeshSurface(mesh.copy()), 500, seed=1)  # same content, new instance
    assert b.source == "disk"
    assert CACHE_STATS["disk_hits"] == before["disk_hits"] + 1
    assert CACHE_STATS["builds"] == before["builds"]
    for name in ("position", "normal", "t1", "t2", "curvatures"):
        assert np.array_equal(getattr(a.sample, name), getattr(b.sample, name))
    assert (b.sample.spacing, b.sample.area, b.sample.seed) == (
        a.sample.spacing,
        a.sample.area,
        a.sample.seed,
    )
    assert np.array_equal(
        a.contributions(MU, K, CENTER, 0.03), b.contributions(MU, K, CENTER, 0.03)
    )
    # another count, seed or content is another entry
    assert ObjectModel.build(MeshSurface(mesh), 501, seed=1).source == "built"
    assert ObjectModel.build(MeshSurface(mesh), 500, seed=2).source == "built"
    scaled = MeshSurface(mesh, scale=1.1)
    assert ObjectModel.build(scaled, 500, seed=1).source == "built"
    assert len(list((tmp_path / "cache").glob("object-model-*.npz"))) == 4


def test_a_corrupt_cache_file_is_rebuilt(tmp_path):
    mesh = MeshSurface(trimesh.creation.icosphere(2, 0.03))
    a = ObjectModel.build(mesh, 200)
    (path,) = (tmp_path / "cache").glob("object-model-*.npz")
    path.write_bytes(b"not a cache file")
    object_model.clear_memory_cache()
    b = ObjectModel.build(mesh, 200)
    assert b.source == "built"
    assert np.array_equal(a.sample.position, b.sample.position)


def test_models_of_one_sample_share_their_wrenches_and_contributions():
    """Two builds of the same surface and sample share the contributions (the very
    array: computed once); another contact model or a cleared cache computes anew, and
    the values equal the plain loops'."""
    s = Ellipsoid((0.05, 0.04, 0.03))
    a = ObjectModel.build(s, 300, 0)
    b = ObjectModel.build(s, 300, 0)
    Ca = a.contributions(MU, K, CENTER, 0.04)
    assert b.contributions(MU, K, CENTER, 0.04) is Ca
    assert b.contributions(2 * MU, K, CENTER, 0.04) is not Ca
    memo = a.memo("epsilon", MU, K, CENTER, 0.04)
    memo[(1, 2, 3)] = 0.5
    assert b.memo("epsilon", MU, K, CENTER, 0.04) == {(1, 2, 3): 0.5}
    np.testing.assert_allclose(Ca, loop_contributions(a.wrenches(MU, K, CENTER, 0.04)))
    object_model.clear_memory_cache()
    assert ObjectModel.build(s, 300, 0).contributions(MU, K, CENTER, 0.04) is not Ca
