"""Surface samples (dexqp.geometry.sampling): area-uniform, on the surface, with locate's
frames, deterministic for a seed."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.integrate import quad

from dexqp.errors import InputError
from dexqp.geometry.analytic import CappedCylinder, Ellipsoid, InfiniteCylinder, Sphere
from dexqp.geometry.mesh import MeshSurface
from dexqp.geometry.sampling import SurfaceSample, kronecker_sequence, triangle_points

N = 2000
#: the Kolmogorov-Smirnov statistic of N independent uniforms stays below 1.36 / sqrt(N)
#: with probability 0.95; the low-discrepancy samples must do at least as well
KS_BOUND = 1.36 / np.sqrt(N)


def ks_statistic(x: np.ndarray, cdf) -> float:
    """sup |F_N - F| of the sample x against the distribution function cdf."""
    x = np.sort(x)
    F = cdf(x)
    i = np.arange(1, len(x) + 1)
    return float(max(np.max(i / len(x) - F), np.max(F - (i - 1) / len(x))))


def rotation(seed: int = 3) -> np.ndarray:
    Q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return Q * np.sign(np.linalg.det(Q))


def surfaces():
    return [
        Sphere(0.04, center=(0.01, -0.02, 0.03)),
        Ellipsoid([0.02, 0.035, 0.06], center=(0.0, 0.01, 0.0), rotation=rotation()),
        InfiniteCylinder(0.02, center=(0.0, 0.0, 0.01), axis=(1.0, 1.0, 0.0)),
        CappedCylinder(0.025, 0.08, center=(0.01, 0.0, 0.0), axis=(0.0, 1.0, 1.0)),
        MeshSurface(trimesh.creation.capsule(height=0.05, radius=0.02, count=[24, 24])),
    ]


def test_kronecker_sequence_is_uniform_in_each_coordinate_and_seeded():
    u = kronecker_sequence(N, 3, seed=5)
    assert u.shape == (N, 3) and u.min() >= 0.0 and u.max() < 1.0
    for j in range(3):
        assert ks_statistic(u[:, j], lambda x: x) < 0.2 * KS_BOUND
    assert np.array_equal(u, kronecker_sequence(N, 3, seed=5))
    assert not np.allclose(u, kronecker_sequence(N, 3, seed=6))
    # the prefix does not depend on the length (the ellipsoid's rejection relies on it)
    assert np.array_equal(kronecker_sequence(100, 3, seed=5), u[:100])


def test_triangle_points_are_area_uniform():
    u = kronecker_sequence(N, 2, seed=1)
    b = triangle_points(u[:, 0], u[:, 1])
    assert np.allclose(b.sum(axis=1), 1.0) and b.min() >= 0.0
    # in a triangle, P(b_0 >= t) = (1 - t)^2 (the similar sub-triangle at corner 0)
    assert ks_statistic(b[:, 0], lambda t: 1.0 - (1.0 - t) ** 2) < KS_BOUND
    assert ks_statistic(b[:, 1], lambda t: 1.0 - (1.0 - t) ** 2) < KS_BOUND


def test_sphere_height_and_azimuth_are_uniform():
    R, c = 0.04, np.array([0.01, -0.02, 0.03])
    s = Sphere(R, center=c).sample(N, seed=2)
    z = s.position[:, 2] - c[2]
    assert ks_statistic(z, lambda t: (t + R) / (2 * R)) < KS_BOUND
    az = np.arctan2(s.position[:, 1] - c[1], s.position[:, 0] - c[0])
    assert ks_statistic(az, lambda t: (t + np.pi) / (2 * np.pi)) < KS_BOUND
    assert s.area == pytest.approx(4 * np.pi * R**2, rel=1e-14)


def test_ellipsoid_area_matches_the_spheroid_closed_forms():
    a, c = 0.05, 0.02  # oblate: A = 2 pi a^2 (1 + (1 - e^2) / e atanh e), e^2 = 1 - c^2/a^2
    e = np.sqrt(1 - c**2 / a**2)
    oblate = 2 * np.pi * a**2 * (1 + (1 - e**2) / e * np.arctanh(e))
    assert Ellipsoid([a, a, c]).area() == pytest.approx(oblate, rel=1e-12)
    a, c = 0.02, 0.07  # prolate: A = 2 pi a^2 (1 + c / (a e) asin e), e^2 = 1 - a^2/c^2
    e = np.sqrt(1 - a**2 / c**2)
    prolate = 2 * np.pi * a**2 * (1 + c / (a * e) * np.arcsin(e))
    assert Ellipsoid([a, c, a], rotation=rotation(1)).area() == pytest.approx(prolate, rel=1e-12)


def test_ellipsoid_sample_is_area_uniform_in_bands():
    """A prolate spheroid's points per height band against the band's area, from the
    surface of revolution rho(z) = a sqrt(1 - z^2/c^2): dA = 2 pi rho sqrt(1 + rho'^2) dz."""
    a, c = 0.02, 0.07
    s = Ellipsoid([a, a, c]).sample(N, seed=4)
    edges = np.linspace(-c, c, 11)

    def dA(z):
        rho = a * np.sqrt(max(1 - z**2 / c**2, 0.0))
        drho = -(a**2) * z / (c**2 * rho) if rho > 0 else 0.0
        return 2 * np.pi * rho * np.sqrt(1 + drho**2)

    band = np.array([quad(dA, lo, hi, limit=200)[0] for lo, hi in zip(edges[:-1], edges[1:])])
    p = band / band.sum()
    counts = np.histogram(s.position[:, 2], bins=edges)[0]
    sigma = np.sqrt(N * p * (1 - p))
    assert np.all(np.abs(counts - N * p) < 4 * sigma)
    assert band.sum() == pytest.approx(s.area, rel=1e-6)


def test_capped_cylinder_cap_fraction_and_distributions():
    R, h = 0.025, 0.08
    cyl = CappedCylinder(R, h)
    s = cyl.sample(N, seed=7)
    z = s.position[:, 2]
    on_cap = np.abs(np.abs(z) - h / 2) < 1e-12 * h
    on_cap &= np.hypot(s.position[:, 0], s.position[:, 1]) < R * (1 - 1e-12)
    total = 2 * np.pi * R * h + 2 * np.pi * R**2
    assert s.area == pytest.approx(total, rel=1e-14)
    frac = 2 * np.pi * R**2 / total
    assert abs(on_cap.mean() - frac) < 3 * np.sqrt(frac * (1 - frac) / N)
    assert abs(np.sum(z[on_cap] > 0) - np.sum(z[on_cap] < 0)) <= 0.05 * on_cap.sum()
    assert ks_statistic(z[~on_cap], lambda t: (t + h / 2) / h) < KS_BOUND
    r = np.hypot(s.position[on_cap, 0], s.position[on_cap, 1])
    assert ks_statistic(r, lambda t: (t / R) ** 2) < 1.36 / np.sqrt(on_cap.sum())


def test_infinite_cylinder_band_of_one_length_scale():
    R = 0.02
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    c = np.array([0.0, 0.0, 0.01])
    s = InfiniteCylinder(R, center=c, axis=axis).sample(N, seed=1)
    along = (s.position - c) @ axis
    assert np.abs(along).max() <= R * (1 + 1e-12)
    assert ks_statistic(along, lambda t: (t + R) / (2 * R)) < KS_BOUND
    assert s.area == pytest.approx(4 * np.pi * R * R, rel=1e-14)


def test_mesh_sample_is_area_weighted_over_the_faces():
    """A box of extents 2 x 4 x 8 cm: the points on each pair of sides are in the
    proportion of their areas."""
    ext = np.array([0.02, 0.04, 0.08])
    m = MeshSurface(trimesh.creation.box(extents=ext))
    s = m.sample(N, seed=3)
    assert s.area == pytest.approx(2 * (ext[0] * ext[1] + ext[1] * ext[2] + ext[0] * ext[2]))
    on_side = np.abs(np.abs(s.position) - ext / 2) < 1e-12  # (N, 3): which pair of sides
    on_side &= np.sum(on_side, axis=1, keepdims=True) == 1  # not on an edge
    areas = np.array([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]])
    p = areas / areas.sum()
    assert np.all(np.abs(on_side.sum(axis=0) / on_side.sum() - p) < 3 * np.sqrt(p / N))


@pytest.mark.parametrize("index", range(5))
def test_points_lie_on_the_surface_with_locates_frames(index):
    surf = surfaces()[index]
    s = surf.sample(N, seed=11)
    assert len(s) == s.count == N
    scale = surf.length_scale
    assert surf.distance(s.position).max() < 1e-12 * scale
    assert s.spacing == pytest.approx(np.sqrt(s.area / N))
    for i in range(0, N, 7):
        q = surf.locate(s.position[i])
        assert np.allclose(q.position, s.position[i], atol=1e-12 * scale)
        for name in ("normal", "t1", "t2"):
            assert np.allclose(getattr(q, name), getattr(s, name)[i], atol=1e-9), (i, name)
        assert np.allclose(q.curvatures, s.curvatures[i], atol=1e-9 / scale)
    assert np.allclose(np.cross(s.t1, s.t2), s.normal, atol=1e-12)


@pytest.mark.parametrize("index", range(5))
def test_samples_are_deterministic_for_a_seed(index):
    surf = surfaces()[index]
    a, b, c = surf.sample(300, seed=1), surf.sample(300, seed=1), surf.sample(300, seed=2)
    for name in ("position", "normal", "t1", "t2", "curvatures"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert not np.allclose(a.position, c.position)
    assert a.seed == 1 and c.seed == 2


def test_sample_arrays_are_checked_and_read_only():
    s = Sphere(0.05).sample(10)
    with pytest.raises(ValueError):
        s.position[0, 0] = 1.0
    with pytest.raises(InputError):
        Sphere(0.05).sample(0)
    with pytest.raises(InputError):
        SurfaceSample(
            position=np.zeros((2, 3)),
            normal=np.zeros((2, 3)),
            t1=np.zeros((2, 3)),
            t2=np.zeros((2, 3)),
            curvatures=np.zeros((2, 2)),
            spacing=1.0,
            area=1.0,
            seed=0,
        )
