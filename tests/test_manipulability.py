"""Manipulability: ellipsoids, measures, transmission ratios, the error and its derivatives."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import THREE_FINGER_URDF, random_configuration

from dexqp.errors import InputError, SingularJacobian
from dexqp.hand.manipulability import (
    FingerDemand,
    ellipsoids,
    force_ratio,
    force_ratio_gradient,
    hand_manipulability,
    manipulability_residual,
    velocity_ratio,
    velocity_ratio_gradient,
    yoshikawa,
    yoshikawa_gradient,
)
from dexqp.hand.model import FingerDescription, HandDescription, load_hand

MARGIN = 0.15  # [rad] random configurations keep this far from the joint limits


def frame(n):
    """A unit normal n and tangents t1, t2 with t1 x t2 = n."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t1 = np.cross(a, n)
    t1 /= np.linalg.norm(t1)
    return n, t1, np.cross(n, t1)


def unit(rng, k=None):
    v = rng.normal(size=(3,) if k is None else (k, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ------------------------------------------------------------------ ellipsoids


@pytest.mark.parametrize("m", [3, 4, 6])
def test_ellipsoid_identities(m):
    rng = np.random.default_rng(m)
    J = rng.normal(scale=0.05, size=(3, m))
    el = ellipsoids(J)
    s, U, V = el.singular_values, el.U, el.V
    assert np.all(np.diff(s) <= 0) and s[-1] > 0
    # product of singular values = sqrt(det J J^T) = Yoshikawa's w
    assert np.prod(s) == pytest.approx(np.sqrt(np.linalg.det(J @ J.T)), rel=1e-12)
    assert yoshikawa(J) == pytest.approx(np.prod(s), rel=1e-12)
    assert el.yoshikawa == pytest.approx(np.prod(s), rel=1e-12)
    for i in range(3):
        # a unit joint velocity along v_i maps to the axis s_i u_i
        np.testing.assert_allclose(J @ V[:, i], el.velocity_axes[:, i], atol=1e-14)
        np.testing.assert_allclose(el.velocity_axes[:, i], s[i] * U[:, i])
        # alpha(u_i) = s_i, beta(u_i) = 1 / s_i
        assert velocity_ratio(J, U[:, i]) == pytest.approx(s[i], rel=1e-10)
        assert force_ratio(J, U[:, i]) == pytest.approx(1 / s[i], rel=1e-10)
        # the force axis u_i / s_i lies on the boundary |J^T f| = 1
        assert np.linalg.norm(J.T @ el.force_axes[:, i]) == pytest.approx(1.0, rel=1e-10)
    # along any direction, alpha d and beta d lie on the ellipsoids' boundaries
    G = np.linalg.inv(J @ J.T)
    for d in unit(rng, 5):
        a, b = velocity_ratio(J, d), force_ratio(J, d)
        assert (a * d) @ G @ (a * d) == pytest.approx(1.0, rel=1e-10)
        assert np.linalg.norm(J.T @ (b * d)) == pytest.approx(1.0, rel=1e-10)
        assert s[-1] - 1e-12 <= a <= s[0] + 1e-12
    # alpha(d) is the largest speed along d reachable with |w| <= 1
    d = unit(rng)
    w = np.linalg.pinv(J) @ d
    assert velocity_ratio(J, d) == pytest.approx(1 / np.linalg.norm(w), rel=1e-10)


def test_directions_are_normalised():
    J = np.random.default_rng(0).normal(size=(3, 4))
    d = np.array([0.3, -1.0, 2.0])
    assert velocity_ratio(J, 5 * d) == pytest.approx(velocity_ratio(J, d))
    assert force_ratio(J, 5 * d) == pytest.approx(force_ratio(J, d))
    with pytest.raises(InputError):
        velocity_ratio(J, np.zeros(3))
    with pytest.raises(InputError):
        yoshikawa(np.zeros((2, 4)))


def test_singular_jacobians():
    J = np.array([[1.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.5], [0.0, 0.0, 0.0, 0.0]])
    assert yoshikawa(J) == 0.0
    with pytest.raises(SingularJacobian, match="J J\\^T invertible"):
        velocity_ratio(J, [1.0, 0, 0])
    with pytest.raises(SingularJacobian):
        yoshikawa_gradient(J, np.zeros((3, 4, 2)))
    with pytest.raises(SingularJacobian):
        _ = ellipsoids(J).force_axes
    # no joint takes a load from a force along z: beta is infinite
    assert force_ratio(J, [0, 0, 1.0]) == np.inf
    assert force_ratio(J, [1.0, 0, 0]) == pytest.approx(1 / np.hypot(1.0, 0.5))
    with pytest.raises(SingularJacobian):
        force_ratio_gradient(J, np.zeros((3, 4, 2)), [0, 0, 1.0])
    # fewer than three joints: J J^T is always singular
    with pytest.raises(SingularJacobian):
        velocity_ratio(np.eye(3)[:, :2], [1.0, 0, 0])


# ------------------------------------------------------------------ derivatives of the measures


def _fd(hand, q, finger, fn, eps=1e-6):
    out = []
    for e in np.eye(hand.nv) * eps:
        plus = fn(hand.finger_jacobian(hand.integrate(q, e), finger))
        minus = fn(hand.finger_jacobian(hand.integrate(q, -e), finger))
        out.append((plus - minus) / (2 * eps))
    return np.array(out)


@pytest.mark.parametrize("finger", ["index", "thumb"])
def test_measure_gradients_match_finite_differences(hand, finger):
    rng = np.random.default_rng(5)
    q = random_configuration(hand, rng, MARGIN)
    J = hand.finger_jacobian(q, finger)
    dJ = hand.finger_jacobian_derivative(q, finger)
    d = unit(rng)
    cases = [
        (yoshikawa, yoshikawa_gradient(J, dJ)),
        (lambda A: velocity_ratio(A, d), velocity_ratio_gradient(J, dJ, d)),
        (lambda A: force_ratio(A, d), force_ratio_gradient(J, dJ, d)),
    ]
    for fn, grad in cases:
        assert grad.shape == (hand.nv,)
        fd = _fd(hand, q, finger, fn)
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
        assert np.abs(grad[6:]).max() > 0  # the finger's joints matter
    # palm translation changes no Jacobian; palm rotation turns it (alpha, beta change)
    np.testing.assert_allclose(cases[1][1][:3], 0.0, atol=1e-12)
    assert np.abs(cases[1][1][3:6]).max() > 1e-6


# ------------------------------------------------------------------ the error


def _demand(rng, K=2, force=3.0, mu=0.6):
    n, t1, t2 = frame(rng.normal(size=3))
    E = unit(rng, K)
    return FingerDemand(n, t1, t2, mu, force=force, velocity_directions=E, speeds=[0.05, 0.2][:K])


def test_residual_matches_the_documented_formula():
    """E = sum_k (w_k F / beta_T(d_k))^2 + sum_j (s_j / alpha_V(e_j))^2, as in the docstring."""
    rng = np.random.default_rng(6)
    J = rng.normal(scale=0.05, size=(3, 4))
    tau = np.array([0.8, 1.2, 0.8, 0.4])
    qdot = np.array([10.0, 8.0, 6.0, 4.0])
    dem = _demand(rng)
    res = manipulability_residual(J, dem, torque_limits=tau, velocity_limits=qdot)
    JT = J / tau  # J T^-1
    JV = J * qdot  # J Q
    dirs = [-dem.normal, dem.t1, dem.t2]
    weights = [1.0, dem.mu, dem.mu]
    E = sum((w * dem.force / force_ratio(JT, d)) ** 2 for w, d in zip(weights, dirs, strict=True))
    E += sum(
        (s / velocity_ratio(JV, e)) ** 2
        for s, e in zip(dem.speeds, dem.velocity_directions, strict=True)
    )
    assert res.error == pytest.approx(E, rel=1e-12)
    assert res.r.shape == ((3 + 2) * 4,)
    # rho_k are the joint torques (as fractions of tau_max) that apply w_k F along d_k
    for k, (w, d) in enumerate(zip(weights, dirs, strict=True)):
        np.testing.assert_allclose(res.r[4 * k : 4 * k + 4], w * dem.force * (J.T @ d) / tau)
        assert res.force_utilisation[k] == pytest.approx(w * dem.force / force_ratio(JT, d))
    # nu_j are the least joint rates (as fractions of qdot_max) giving speed s_j along e_j
    for j, (s, e) in enumerate(zip(dem.speeds, dem.velocity_directions, strict=True)):
        x = res.r[12 + 4 * j : 16 + 4 * j]
        np.testing.assert_allclose(JV @ x, s * e, atol=1e-12)
        np.testing.assert_allclose(x, s * np.linalg.pinv(JV) @ e, atol=1e-10)
        assert res.velocity_utilisation[j] == pytest.approx(s / velocity_ratio(JV, e))


def test_known_answer_on_the_straight_index_finger(hand):
    """Straight finger, its tip frame on the end sphere at (x, z) = (0.175 + 0.01 / sqrt 2,
    0.01 / sqrt 2): torques are the force times the levers."""
    x_tip, z_tip = 0.175 + 0.01 / np.sqrt(2), 0.01 / np.sqrt(2)  # [m]
    q = hand.neutral()
    J = hand.finger_jacobian(q, "index")
    F = 4.0
    tau = hand.effort[:4]
    # outward normal -x: the finger pushes along its own axis (+x); only the pad's
    # offset z_tip from the flexion axes makes a (negative) flexion torque
    along = FingerDemand([-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0], mu=0.5, force=F)
    res = manipulability_residual(J, along, torque_limits=tau)
    np.testing.assert_allclose(res.r[:4], np.r_[0.0, -F * z_tip / tau[1:]], atol=1e-12)
    # the tangents: t1 = +y loads only the abduction joint (at x = 0.05), t2 = -z
    np.testing.assert_allclose(res.r[4:8], [0.5 * F * (x_tip - 0.05) / tau[0], 0, 0, 0], atol=1e-12)
    # outward normal -z: the pad pushes along +z; flexion joints at x = 0.06, 0.11, 0.145
    across = FingerDemand([0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0], mu=0.5, force=F)
    res = manipulability_residual(J, across, torque_limits=tau)
    levers = x_tip - np.array([0.06, 0.11, 0.145])  # [m]
    np.testing.assert_allclose(res.r[:4], np.r_[0.0, F * levers / tau[1:]], atol=1e-12)


def test_residual_derivatives_match_finite_differences(hand, three):
    rng = np.random.default_rng(7)
    for h, fingers in ((hand, ("index", "thumb")), (three, ("a", "c"))):
        q = random_configuration(h, rng, MARGIN)
        demands = {f: _demand(rng) for f in fingers}
        hm = hand_manipulability(h, q, demands)
        assert hm.dr_dq.shape == (hm.r.size, h.nv)
        eps = 1e-6
        fd = np.zeros_like(hm.dr_dq)
        for l, e in enumerate(np.eye(h.nv) * eps):
            plus = hand_manipulability(h, h.integrate(q, e), demands, derivatives=False).r
            minus = hand_manipulability(h, h.integrate(q, -e), demands, derivatives=False).r
            fd[:, l] = (plus - minus) / (2 * eps)
        np.testing.assert_allclose(hm.dr_dq, fd, atol=1e-7 * np.abs(fd).max() + 1e-10)
        # the error's gradient
        res = hm.residuals[0]
        np.testing.assert_allclose(res.error_gradient, 2 * res.r @ res.dr_dq)
        # linearisation for the step QP: second-order accurate
        dq = rng.normal(size=h.nv)
        for t in (1e-2, 1e-3):
            r1 = hand_manipulability(h, h.integrate(q, t * dq), demands, derivatives=False).r
            gap = np.linalg.norm(r1 - (hm.r + hm.dr_dq @ (t * dq)))
            assert gap < 50 * t**2 * np.linalg.norm(hm.dr_dq @ dq)


def test_residual_derivatives_with_respect_to_the_site_directions():
    rng = np.random.default_rng(8)
    J = rng.normal(scale=0.05, size=(3, 4))
    dem = _demand(rng)
    res = manipulability_residual(J, dem, torque_limits=[1, 2, 3, 4.0])
    eps = 1e-6
    for name, grad in (("normal", res.dr_dn), ("t1", res.dr_dt1), ("t2", res.dr_dt2)):
        base = getattr(dem, name)
        for delta in unit(rng, 2):
            delta = delta - (delta @ base) * base  # stay (to first order) unit

            def r_at(x, name=name, base=base, delta=delta):
                fields = {k: getattr(dem, k) for k in ("normal", "t1", "t2")}
                fields[name] = base + x * delta
                d = FingerDemand(
                    **fields,
                    mu=dem.mu,
                    force=dem.force,
                    velocity_directions=dem.velocity_directions,
                    speeds=dem.speeds,
                )
                return manipulability_residual(J, d, torque_limits=[1, 2, 3, 4.0]).r

            fd = (r_at(eps) - r_at(-eps)) / (2 * eps)
            assert np.abs(fd).max() > 1e-3
            np.testing.assert_allclose(grad @ delta, fd, atol=1e-8)


def test_sufficiency_and_units(hand):
    q = hand.configuration(joints={"index_flex1": 0.5, "index_flex2": 0.6, "index_flex3": 0.4})
    J = hand.finger_jacobian(q, "index")
    n, t1, t2 = frame([0.0, 0.3, -1.0])
    light = hand_manipulability(hand, q, {"index": FingerDemand(n, t1, t2, 0.5, force=1.0)})
    heavy = hand_manipulability(hand, q, {"index": FingerDemand(n, t1, t2, 0.5, force=1e3)})
    assert light.sufficient and not heavy.sufficient
    # the error scales with F^2
    assert heavy.error == pytest.approx(1e6 * light.error, rel=1e-9)
    # without limits the torques are in N m
    res = manipulability_residual(J, FingerDemand(n, t1, t2, 0.5, force=2.0))
    np.testing.assert_allclose(res.r[:4], 2.0 * J.T @ -n)


def test_hand_level_stacking_and_errors(hand):
    rng = np.random.default_rng(9)
    q = random_configuration(hand, rng, MARGIN)
    demands = {"thumb": _demand(rng), "index": _demand(rng, K=0)}
    hm = hand_manipulability(hand, q, demands)
    assert hm.fingers == ("index", "thumb")  # the hand's order
    assert hm.r[hm.slices["index"]].size == 3 * 4 and hm.r[hm.slices["thumb"]].size == 5 * 4
    assert hm.error == pytest.approx(sum(r.error for r in hm.residuals))
    with pytest.raises(InputError, match="finger names"):
        hand_manipulability(hand, q, {"pinky": _demand(rng)})
    # a velocity demand on a two-joint finger (J J^T singular) names the finger
    two = load_hand(
        HandDescription(
            urdf=THREE_FINGER_URDF,
            fingers=[FingerDescription("a", "a_pad", ["a_flex_inner", "a_flex_outer"])],
        )
    )
    q2 = two.configuration(joints=np.full(two.m, 0.3))
    with pytest.raises(SingularJacobian, match="finger a: .*J J\\^T invertible"):
        hand_manipulability(two, q2, {"a": _demand(rng)})
    assert hand_manipulability(two, q2, {"a": _demand(rng, K=0)}).r.size == 3 * 2
    with pytest.raises(InputError):
        FingerDemand([0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0], mu=0.5, force=-1.0)
    with pytest.raises(InputError):
        FingerDemand([0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0], mu=0.5, speeds=[1.0])
