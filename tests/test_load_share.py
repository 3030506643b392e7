"""Load sharing of a squeezed grasp (dexqp.grasp.load_share) against hand computations."""

from __future__ import annotations

import numpy as np
import pytest

from dexqp.errors import InputError
from dexqp.grasp.load_share import load_capacity, load_share


def _tetrahedron(radius=0.05):
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) / np.sqrt(3)
    return radius * v, v


def test_equal_springs_share_a_load_equally_on_a_symmetric_grasp():
    """Four contacts at a regular tetrahedron's vertices on a sphere, each squeezing with
    1 N along its inward normal: a load w through the centre moves the object by w / (4 k)
    without turning it (the grasp is symmetric), each contact takes -w / 4."""
    p, n = _tetrahedron()
    f = -1.0 * n
    w = np.array([[0.4, 0.0, 0.0], [0.0, -0.2, 0.3]])
    out = load_share(p, n, f, 0.5, w)
    np.testing.assert_allclose(out.twists[:, :3], w / 4, atol=1e-12)
    np.testing.assert_allclose(out.twists[:, 3:], 0.0, atol=1e-12)
    np.testing.assert_allclose(out.forces, f[None] - w[:, None, :] / 4, atol=1e-12)
    # equilibrium: the loaded forces balance the load, their moments cancel
    np.testing.assert_allclose(out.forces.sum(axis=1), -w, atol=1e-12)
    moments = np.cross(p[None], out.forces).sum(axis=1)
    np.testing.assert_allclose(moments, 0.0, atol=1e-12)
    # the reserve of contact 0 under the first load, by hand
    g = out.forces[0, 0]
    fn = -g @ n[0]
    assert out.reserves[0, 0] == pytest.approx(0.5 * fn - np.linalg.norm(g + fn * n[0]))


def test_two_pairs_and_stiffness_ratios():
    """Two antipodal pairs on the x and z axes, the x pair squeezing 2 N, a tangential
    load W along y: with equal springs each contact takes W / 4 (the x pair's reserve
    mu 2 - W / 4, the unsqueezed z pair's -W / 4: it slips); only stiffness ratios
    matter; with the x pair three times stiffer the shares are 3:3:1:1."""
    p = np.array([[0.03, 0, 0], [-0.03, 0, 0], [0, 0, 0.03], [0, 0, -0.03]])
    n = p / 0.03
    f = np.array([[-2.0, 0, 0], [2.0, 0, 0], [0, 0, 0], [0, 0, 0]])
    w = np.array([[0.0, 0.8, 0.0]])
    equal = load_share(p, n, f, 0.5, w)
    np.testing.assert_allclose(equal.forces[0, :, 1], -0.2, atol=1e-12)
    np.testing.assert_allclose(equal.reserves[0], [0.8, 0.8, -0.2, -0.2], atol=1e-12)
    assert equal.held.tolist() == [False]
    K = np.tile(np.eye(3), (4, 1, 1))
    scaled = load_share(p, n, f, 0.5, w, stiffness=1e4 * K)
    np.testing.assert_allclose(scaled.forces, equal.forces, atol=1e-12)
    np.testing.assert_allclose(scaled.twists, equal.twists / 1e4, atol=1e-15)
    K[:2] *= 3.0
    stiff = load_share(p, n, f, 0.5, w, stiffness=K)
    np.testing.assert_allclose(stiff.forces[0, :, 1], [-0.3, -0.3, -0.1, -0.1], atol=1e-12)
    np.testing.assert_allclose(stiff.twists[0], [0, 0.1, 0, 0, 0, 0], atol=1e-12)


def test_contacts_that_leave_a_motion_free_raise():
    p = np.array([[0.03, 0, 0], [-0.03, 0, 0]])
    with pytest.raises(InputError, match="restrain every motion"):
        load_share(p, p / 0.03, np.zeros((2, 3)), 0.5, [[0, 0, 1.0]])


def test_capacity_is_where_the_first_reserve_reaches_zero():
    """Two squeezed pairs (x: 2 N, z: 1 N), equal springs. Along y every contact takes
    s / 4 tangentially: the z pair slips first, at mu 1 = s / 4, s = 2 N. Along x the
    z pair takes s / 4 tangentially too (2 N). Each capacity is checked against
    load_share just below and just above it, in every direction tried."""
    p = np.array([[0.03, 0, 0], [-0.03, 0, 0], [0, 0, 0.03], [0, 0, -0.03]])
    n = p / 0.03
    f = np.array([[-2.0, 0, 0], [2.0, 0, 0], [0, 0, -1.0], [0, 0, 1.0]])
    dirs = np.array([[0, 1.0, 0], [1.0, 0, 0], [0, 0, 1.0]])
    cap = load_capacity(p, n, f, 0.5, dirs)
    # along y: the z pair (1 N) slips first, at 0.5 * 1 = s / 4
    assert cap[0] == pytest.approx(2.0)
    for k, d in enumerate(dirs):
        below = load_share(p, n, f, 0.5, [0.999 * cap[k] * d])
        above = load_share(p, n, f, 0.5, [1.001 * cap[k] * d])
        assert below.held[0] and not above.held[0]
    # along x the z pair takes s / 4 tangentially (slips at s = 2 N as well) and the x
    # pair's normal forces change by s / 4 (the +x contact: 2 - s / 4)
    assert cap[1] == pytest.approx(2.0)
    # a squeeze outside its cone carries nothing
    bad = f.copy()
    bad[0, 1] = 1.5
    assert load_capacity(p, n, bad, 0.5, dirs)[0] == 0.0
