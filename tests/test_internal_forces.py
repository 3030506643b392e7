"""Internal (squeeze) forces of a grasp (dexqp.grasp.internal_forces) against analytic
answers; the zero net wrench checked with sums written out here, not the grasp matrix."""

from __future__ import annotations

import numpy as np
import pytest

from dexqp.errors import InputError
from dexqp.grasp.internal_forces import internal_forces

R = 0.03  # sphere radius [m]
GRIP = 3.0  # [N]


def net_wrench(positions, forces, center=(0.0, 0.0, 0.0)):
    """(sum f_i, sum (p_i - c) x f_i), written out per contact."""
    total_f, total_m = np.zeros(3), np.zeros(3)
    for p, f in zip(positions, forces):
        total_f += f
        total_m += np.cross(p - np.asarray(center), f)
    return total_f, total_m


def on_sphere(azimuth_deg, elevation_deg=0.0):
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    a, e = np.broadcast_arrays(a, e)
    n = np.column_stack([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
    return R * n, n


def test_antipodal_pair_squeezes_along_the_normals_with_no_friction_used():
    p, n = on_sphere([0.0, 180.0])
    s = internal_forces(p, n, 0.5, GRIP)
    assert s.status == "full" and s.active.all()
    np.testing.assert_allclose(s.forces, -GRIP * n, atol=1e-7)
    np.testing.assert_allclose(s.utilisation, 0.0, atol=1e-7)
    assert s.reserve == pytest.approx(0.5 * GRIP, rel=1e-6)  # mu f_n - 0
    f, m = net_wrench(p, s.forces)
    np.testing.assert_allclose(f, 0.0, atol=1e-7)
    np.testing.assert_allclose(m, 0.0, atol=1e-9)


@pytest.mark.parametrize("cone, apothem", [("soc", 1.0), ("pyramid", np.cos(np.pi / 4))])
def test_three_contacts_120_degrees_apart_on_the_equator(cone, apothem):
    p, n = on_sphere([10.0, 130.0, 250.0])
    s = internal_forces(p, n, 0.5, GRIP, cone=cone, cone_edges=4)
    np.testing.assert_allclose(s.forces, -GRIP * n, atol=1e-6)
    np.testing.assert_allclose(s.normal_forces, GRIP, atol=1e-6)
    assert s.reserve == pytest.approx(0.5 * apothem * GRIP, rel=1e-5)
    f, m = net_wrench(p, s.forces)
    assert np.linalg.norm(f) < 1e-6 and np.linalg.norm(m) < 1e-8


def test_three_contacts_above_the_equator_lean_on_friction_by_tan_elevation():
    """Normals at elevation e: each force needs a tangential part f_n tan(e) along its
    meridian to cancel the normal pushes' common z component; utilisation tan(e)/mu."""
    e, mu = 50.0, 2.0
    p, n = on_sphere([0.0, 120.0, 240.0], e)
    s = internal_forces(p, n, mu, GRIP)
    assert s.status == "full"
    np.testing.assert_allclose(s.utilisation, np.tan(np.radians(e)) / mu, rtol=1e-5)
    np.testing.assert_allclose(s.normal_forces, GRIP, rtol=1e-6)
    np.testing.assert_allclose(s.forces[:, 2], 0.0, atol=1e-6)
    assert s.reserve == pytest.approx(GRIP * (mu - np.tan(np.radians(e))), rel=1e-5)
    f, m = net_wrench(p, s.forces)
    assert np.linalg.norm(f) < 1e-6 and np.linalg.norm(m) < 1e-8


def test_a_third_contact_shares_the_squeeze_through_the_pair_s_friction():
    """A pair on the x axis and a third contact on top: the top push f_t is carried by
    tangential forces f_t / 2 at the pair; with the pair's normal forces 1 the smallest
    reserve min(mu f_t, mu - f_t / 2) is largest at f_t = mu / (mu + 1/2): for mu = 0.5,
    f_t = 1/2 and reserve 1/4, times the grip."""
    p = R * np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0]])
    s = internal_forces(p, p / R, 0.5, GRIP)
    np.testing.assert_allclose(s.normal_forces, [GRIP, GRIP, GRIP / 2], rtol=1e-4)
    assert s.reserve == pytest.approx(GRIP / 4, rel=1e-4)
    np.testing.assert_allclose(s.forces[:2, 2], GRIP / 4, rtol=1e-4)


@pytest.mark.parametrize(
    "case",
    ["single", "two on one side", "three in a hemisphere"],
)
def test_grasps_without_a_squeeze_are_reported_not_raised(case):
    if case == "single":
        p, n = on_sphere([0.0])
    elif case == "two on one side":
        p, n = on_sphere([0.0, 40.0])
    else:  # elevation 50 deg: tan 50 = 1.19 > mu = 0.5, every force points down
        p, n = on_sphere([0.0, 120.0, 240.0], 50.0)
    s = internal_forces(p, n, 0.5, GRIP)
    assert s.status == "none" and not s.exists
    assert not s.active.any()
    np.testing.assert_array_equal(s.forces, 0.0)
    assert "no internal force" in s.message


def test_a_contact_that_cannot_squeeze_is_idle_and_the_rest_still_squeeze():
    """A pair on the x axis and a push along -z at (0, R, 0): its moment about x cannot be
    cancelled (the pair's forces all pass through the x axis), so it must carry nothing."""
    p = np.array([[R, 0, 0], [-R, 0, 0], [0, R, 0]])
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0]])
    s = internal_forces(p, n, 0.5, GRIP)
    assert s.status == "partial"
    np.testing.assert_array_equal(s.active, [True, True, False])
    np.testing.assert_allclose(s.forces[2], 0.0)
    np.testing.assert_allclose(s.forces[:2], -GRIP * n[:2], atol=1e-6)


def test_forces_lie_in_their_cones_with_the_largest_normal_force_the_grip():
    rng = np.random.default_rng(4)
    for _ in range(5):
        n = rng.normal(size=(4, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        p = R * n
        s = internal_forces(p, n, 0.6, GRIP)
        if not s.exists:
            continue
        fn = -(s.forces * n).sum(axis=1)
        tang = np.linalg.norm(s.forces + fn[:, None] * n, axis=1)
        assert fn.max() == pytest.approx(GRIP, rel=1e-6)
        assert np.all(tang <= 0.6 * fn + 1e-6)
        f, m = net_wrench(p, s.forces)
        assert np.linalg.norm(f) < 1e-5 and np.linalg.norm(m) < 1e-7


@pytest.mark.parametrize(
    "kwargs, key",
    [({"grip": 0.0}, "grip"), ({"friction": -1.0}, "friction"), ({"cone": "cube"}, "cone")],
)
def test_bad_arguments_are_input_errors(kwargs, key):
    p, n = on_sphere([0.0, 180.0])
    args = {"friction": 0.5, "grip": GRIP, **kwargs}
    with pytest.raises(InputError, match=key):
        internal_forces(p, n, **args)
