"""Analytic surfaces: projection, frames, curvature, derivatives and retraction."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_points

from dexqp.errors import InputError
from dexqp.geometry.analytic import CappedCylinder, Ellipsoid, InfiniteCylinder, Sphere

FIELDS = {"position": "dp", "normal": "dn", "t1": "dt1", "t2": "dt2"}


def on_surface_residual(surface, p):
    """Independent distance-to-surface check by the implicit equation of each type."""
    if isinstance(surface, Sphere):
        return abs(np.linalg.norm(p - surface.center) - surface.radius)
    if isinstance(surface, Ellipsoid):
        y = (p - surface.center) @ surface.R
        # algebraic residual -> distance to first order: |F| / |grad F|
        F = np.sum((y / surface.radii) ** 2) - 1.0
        return abs(F) / np.linalg.norm(2 * y / surface.radii**2)
    if isinstance(surface, InfiniteCylinder):
        r = p - surface.center
        return abs(np.linalg.norm(r - (r @ surface.axis) * surface.axis) - surface.radius)
    y = (p - surface.center) @ surface.R
    rxy, z, R, h2 = np.hypot(y[0], y[1]), y[2], surface.radius, surface.height / 2
    if abs(abs(z) - h2) < 1e-12:
        return max(0.0, rxy - R)
    return abs(rxy - R) + max(0.0, abs(z) - h2)


def test_frames_are_right_handed_and_on_surface(surface):
    for sp in random_points(surface, 40):
        assert on_surface_residual(surface, sp.position) < 1e-12
        n, t1, t2 = sp.normal, sp.t1, sp.t2
        np.testing.assert_allclose(np.cross(t1, t2), n, atol=1e-12)
        for v in (n, t1, t2):
            assert abs(np.linalg.norm(v) - 1) < 1e-12
        assert sp.curvatures[0] >= sp.curvatures[1]


def test_projection_is_closest_point(surface):
    """The projection's offset is along the normal, and nearby surface points are farther."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = surface.center + rng.normal(size=3) * surface.length_scale
        sp = surface.locate(x)
        d = np.linalg.norm(x - sp.position)
        for ds in 1e-3 * surface.length_scale * rng.normal(size=(8, 2)):
            q = surface.move(sp, ds).position
            assert np.linalg.norm(x - q) >= d - 1e-12


def test_derivatives_match_finite_differences(surface):
    h = 1e-6 * surface.length_scale
    for sp in random_points(surface, 30, seed=2):
        for a in range(2):
            e = np.zeros(2)
            e[a] = h
            fwd, bwd = surface.move(sp, e), surface.move(sp, -e)
            if fwd.patch != bwd.patch or fwd.patch != sp.patch:
                continue  # a rim of the capped cylinder between the samples
            for f, df in FIELDS.items():
                fd = (getattr(fwd, f) - getattr(bwd, f)) / (2 * h)
                scale = 1.0 if f == "position" else 1.0 / surface.length_scale
                np.testing.assert_allclose(
                    fd,
                    getattr(sp, df)[:, a],
                    atol=2e-5 * scale,
                    err_msg=f"{surface.kind} d{f}/ds{a}",
                )


def test_sphere_curvature_and_reference_frame():
    s = Sphere(0.04)
    sp = s.locate([0.03, 0.01, 0.02])
    np.testing.assert_allclose(sp.curvatures, [25.0, 25.0])
    # umbilic: t1 is the projection of e_z onto the tangent plane
    pz = np.array([0, 0, 1.0]) - sp.normal[2] * sp.normal
    np.testing.assert_allclose(sp.t1, pz / np.linalg.norm(pz), atol=1e-12)
    # shape operator of docs/definitions.md: dn = -S ds, S = -I / R for an outward normal
    np.testing.assert_allclose(sp.shape_operator, -np.eye(2) / 0.04, atol=1e-9)


def test_cylinder_principal_directions():
    c = InfiniteCylinder(0.05)
    th = 0.7
    sp = c.locate([0.05 * np.cos(th), 0.05 * np.sin(th), 0.3])
    np.testing.assert_allclose(sp.curvatures, [20.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(sp.t1, [-np.sin(th), np.cos(th), 0.0], atol=1e-12)
    np.testing.assert_allclose(sp.t2, [0.0, 0.0, 1.0], atol=1e-12)


def test_ellipsoid_curvatures_at_axis_points():
    """At (a, 0, 0) the normal curvatures along y and z are a / b^2 and a / c^2."""
    a, b, c = 0.05, 0.03, 0.02
    e = Ellipsoid([a, b, c])
    sp = e.locate([0.2, 0.0, 0.0])
    np.testing.assert_allclose(sp.position, [a, 0, 0], atol=1e-15)
    np.testing.assert_allclose(sp.curvatures, [a / c**2, a / b**2], rtol=1e-10)
    assert abs(abs(sp.t1 @ [0, 0, 1.0]) - 1) < 1e-12  # larger curvature along z


def test_ellipsoid_projection_from_inside_and_far():
    e = Ellipsoid([0.05, 0.03, 0.02])
    for x in ([0.001, 0.002, 0.0005], [1.0, -2.0, 0.5], [0.0, 0.0, 0.0], [0.01, 0.0, 0.0]):
        p = e.project(np.array([x]))[0]
        assert abs(np.sum((p / e.radii) ** 2) - 1) < 1e-12


def test_geodesic_retraction_lengths():
    s = Sphere(0.05)
    sp = s.locate([0.05, 0, 0])
    q = s.move(sp, [0.05 * np.pi / 2, 0.0])  # a quarter great circle
    assert abs(q.position @ sp.position) < 1e-12
    c = InfiniteCylinder(0.05)
    sp = c.locate([0.05, 0, 0])
    q = c.move(sp, [0.05 * np.pi, 0.02])  # half way round and 2 cm along
    np.testing.assert_allclose(q.position, [-0.05, 0.0, 0.02], atol=1e-12)


def test_capped_cylinder_walk_crosses_rims():
    cyl = CappedCylinder(0.03, 0.1)
    sp = cyl.locate([0.03, 0.0, 0.04])  # on the side, 1 cm below the top rim
    assert sp.patch == "side"
    q = cyl.move(sp, [0.0, 0.03])  # 1 cm to the rim, then 2 cm across the cap
    assert q.patch == "top"
    np.testing.assert_allclose(q.position, [0.01, 0.0, 0.05], atol=1e-12)
    np.testing.assert_allclose(q.normal, [0, 0, 1.0])
    # all the way over the cap and down the far side: 1 + 6 + 1 cm
    r = cyl.move(sp, [0.0, 0.08])
    assert r.patch == "side"
    np.testing.assert_allclose(r.position, [-0.03, 0.0, 0.04], atol=1e-12)
    # many 1 mm steps (up the side, then towards -x on the cap) never get stuck at the rim
    p = sp
    for _ in range(40):
        if p.patch == "side":
            ds = np.array([0.0, 0.001])
        else:
            d = np.array([-0.001, 0.0, 0.0])
            ds = np.array([d @ p.t1, d @ p.t2])
        p = cyl.move(p, ds)
    # 10 mm up to the rim, then 30 mm across the cap: at its centre
    assert p.patch == "top"
    np.testing.assert_allclose(p.position, [0.0, 0.0, 0.05], atol=1e-12)


def test_capped_cylinder_default_torque_scale():
    cyl = CappedCylinder(0.03, 0.08)
    assert cyl.default_torque_scale(np.zeros(3)) == pytest.approx(np.hypot(0.03, 0.04))


@pytest.mark.parametrize(
    "make",
    [
        lambda: Sphere(-1.0),
        lambda: Sphere(float("nan")),
        lambda: Ellipsoid([0.1, 0.0, 0.1]),
        lambda: InfiniteCylinder(0.1, axis=(0, 0, 0)),
        lambda: CappedCylinder(0.1, float("inf")),
    ],
)
def test_bad_parameters(make):
    with pytest.raises(InputError):
        make()
