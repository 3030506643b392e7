"""Projection of the hand onto an object, and inverse kinematics as a sequence of QPs."""

from __future__ import annotations

import numpy as np
import pytest

from dexqp.errors import InputError, SolverNotFound, UnreachableSite
from dexqp.hand.ik import project_hand, solve_ik

SOLVERS = ["daqp", "clarabel"]


def sphere_projector(centre, radius):
    centre = np.asarray(centre, float)

    def project(points):
        v = points - centre
        return centre + radius * v / np.linalg.norm(v, axis=1, keepdims=True)

    return project


def reachable_case(hand, rng, spread=0.4):
    """Targets from a configuration within limits, and a start near it."""
    target_q = hand.configuration(joints=rng.uniform(hand.lower, hand.upper))
    start = hand.configuration(
        joints=np.clip(
            hand.joints(target_q) + rng.normal(scale=spread, size=hand.m), hand.lower, hand.upper
        )
    )
    return hand.fingertip_positions(target_q), start


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("palm", ["fixed", "free"])
def test_ik_reaches_reachable_targets_within_limits(hand, solver, palm):
    rng = np.random.default_rng(10)
    for _ in range(3):
        X, q0 = reachable_case(hand, rng)
        res = solve_ik(hand, q0, X, palm=palm, solver=solver)
        assert res.converged, res.residuals
        assert res.residuals.max() < 1e-4
        np.testing.assert_allclose(
            np.linalg.norm(hand.fingertip_positions(res.q) - X, axis=1), res.residuals
        )
        assert hand.within_limits(res.q)
        assert res.unreachable == ()
        res.raise_if_unreachable()  # no error
        if palm == "fixed":
            np.testing.assert_array_equal(res.q[:7], q0[:7])


def test_ik_with_some_fingers_only(hand):
    rng = np.random.default_rng(11)
    X, q0 = reachable_case(hand, rng)
    res = solve_ik(hand, q0, {"thumb": X[3], "index": X[0]}, palm="fixed")
    assert res.converged and res.fingers == ("index", "thumb")
    # the fingers without targets are not moved (damping only)
    np.testing.assert_allclose(res.q[11:19], q0[11:19], atol=1e-6)


def test_ik_keeps_limits_when_the_target_needs_more(hand):
    """A target that needs index_flex2 beyond its upper limit: the limit holds."""
    over = hand.configuration(joints={"index_flex1": 0.4, "index_flex2": 2.3, "index_flex3": 0.5})
    target = hand.fingertip_position(over, "index")
    start = hand.configuration(joints={"index_flex1": 0.2, "index_flex2": 1.0})
    res = solve_ik(hand, start, {"index": target}, palm="fixed", max_iterations=60)
    assert hand.within_limits(res.q)
    theta = hand.joints(res.q)
    assert np.all(theta >= hand.lower) and np.all(theta <= hand.upper)


def test_unreachable_target_is_reported(hand):
    far = np.array([0.6, 0.0, 0.0])  # [m] the finger is 0.175 m long
    res = solve_ik(
        hand, hand.neutral(), {"index": far}, palm="fixed", max_iterations=40, sites={"index": "s7"}
    )
    assert not res.converged
    assert res.unreachable == ("index",)
    assert hand.within_limits(res.q)
    # the closest the finger gets: it points at the target from its abduction axis at
    # (0.05, -0.03, 0), with its tip frame, (0.182, -0.03, 0.007) when straight, turned
    # about the first flexion axis, 0.01 further along, onto the line
    tip = hand.fingertip_position(hand.neutral(), "index")
    reach = 0.01 + np.linalg.norm(tip - np.array([0.06, -0.03, 0.0]))
    best = np.linalg.norm(far - np.array([0.05, -0.03, 0.0])) - reach
    assert res.residual("index") == pytest.approx(best, abs=2e-3)
    with pytest.raises(UnreachableSite, match=r"site s7 \(finger index\).* m away") as info:
        res.raise_if_unreachable()
    assert "\n" not in str(info.value)
    assert f"{res.residual('index'):.3g} m" in str(info.value)


def test_incompatible_targets_with_a_free_palm(hand):
    """Index and thumb sites 0.5 m apart: no palm pose reaches both."""
    targets = {"index": [0.25, 0.0, 0.0], "thumb": [-0.25, 0.0, 0.0]}
    res = solve_ik(hand, hand.neutral(), targets, palm="free", max_iterations=60)
    assert not res.converged and hand.within_limits(res.q)
    assert res.unreachable == ("index", "thumb")
    # together they stay at least 0.5 m minus the largest index-thumb spread apart
    # (bounded by both digits' lengths, 0.13 m each, plus their bases' 0.09 m)
    assert res.residuals.sum() > 0.5 - 0.35
    with pytest.raises(UnreachableSite, match="unreachable"):
        res.raise_if_unreachable()


def test_projection_onto_a_sphere_then_ik(hand):
    """Paper Fig. 1-1: approach pose + preshape -> fingertips -> projected sites -> IK."""
    centre, radius = np.array([0.09, -0.01, 0.07]), 0.035
    pre = {f"{d}_flex{k}": 0.6 for d in ("index", "middle", "ring") for k in (1, 2, 3)}
    pre.update({"thumb_flex1": 0.5, "thumb_flex2": 0.5, "thumb_flex3": 0.3})
    proj = project_hand(hand, (0, 0, 0), (0, 0, 0, 1), pre, sphere_projector(centre, radius))
    assert proj.fingers == hand.finger_names
    np.testing.assert_allclose(proj.fingertips, hand.fingertip_positions(proj.q))
    np.testing.assert_allclose(np.linalg.norm(proj.sites - centre, axis=1), radius)
    assert np.all(proj.distances > 1e-3)  # the preshape did not touch the sphere
    for palm in ("fixed", "free"):
        res = solve_ik(hand, proj.q, proj.targets(), palm=palm)
        assert res.converged and res.residuals.max() < 1e-4
        assert hand.within_limits(res.q)
        tips = hand.fingertip_positions(res.q)
        np.testing.assert_allclose(np.linalg.norm(tips - centre, axis=1), radius, atol=1e-4)


def test_projection_with_a_moved_palm_and_no_projector(hand):
    rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # palm turned 90 deg about z
    proj = project_hand(hand, (0.1, 0.2, 0.3), preshape=None, palm_rotation=rot, fingers=["ring"])
    np.testing.assert_allclose(proj.sites, proj.fingertips)
    x, z = 0.175 + 0.01 / np.sqrt(2), 0.01 / np.sqrt(2)  # the straight ring's tip frame
    np.testing.assert_allclose(proj.sites[0], [0.1 - 0.03, 0.2 + x, 0.3 + z], atol=1e-12)
    with pytest.raises(InputError, match="project"):
        project_hand(hand, (0, 0, 0), project=lambda p: p[:1])
    with pytest.raises(InputError, match="preshape"):
        project_hand(hand, (0, 0, 0), preshape={"index_flex2": -1.0})


def test_three_finger_hand_ik(three):
    rng = np.random.default_rng(12)
    for palm in ("fixed", "free"):
        X, q0 = reachable_case(three, rng)
        res = solve_ik(three, q0, X, palm=palm)
        assert res.converged and res.residuals.max() < 1e-4
        assert three.within_limits(res.q)


def test_ik_input_errors(hand):
    q0 = hand.neutral()
    with pytest.raises(InputError, match="palm"):
        solve_ik(hand, q0, {"index": [0.1, 0, 0]}, palm="loose")
    with pytest.raises(InputError, match="targets"):
        solve_ik(hand, q0, {"pinky": [0.1, 0, 0]})
    with pytest.raises(InputError, match="targets"):
        solve_ik(hand, q0, np.zeros((2, 3)))
    with pytest.raises(InputError, match="q0"):
        solve_ik(hand, q0[:5], {"index": [0.1, 0, 0]})
    with pytest.raises(SolverNotFound, match="solver"):
        solve_ik(hand, q0, {"index": [0.1, 0, 0.05]}, solver="no_such_solver")


def test_start_outside_limits_is_clipped(hand):
    q0 = hand.configuration(joints={"index_flex2": -0.5})
    target = hand.fingertip_position(hand.neutral(), "index")
    res = solve_ik(hand, q0, {"index": target}, palm="fixed")
    assert hand.within_limits(res.q) and res.converged


def test_unreachable_targets_stop_early_at_the_same_distance(hand, monkeypatch):
    """A relaxation that cannot reach its targets gives up once its trust region has
    shrunk below MIN_TRUST_SCALE without a step that lowers the merit, at the distance it
    would reach if it went on: the same residuals as with the former limit (1e-6), in
    fewer iterations."""
    import dexqp.hand.ik as ik

    cases = [
        (hand.neutral(), {"index": [0.6, 0.0, 0.0]}, "fixed"),
        (hand.neutral(), {"index": [0.25, 0.0, 0.0], "thumb": [-0.25, 0.0, 0.0]}, "free"),
    ]
    early = [solve_ik(hand, q, t, palm=palm, max_iterations=100) for q, t, palm in cases]
    monkeypatch.setattr(ik, "MIN_TRUST_SCALE", 1e-6)
    full = [solve_ik(hand, q, t, palm=palm, max_iterations=100) for q, t, palm in cases]
    for a, b in zip(early, full, strict=True):
        assert not a.converged and not b.converged
        assert a.iterations + 5 <= b.iterations
        # the merit (sum of squares) to 1e-6; its split between two fingers that pull the
        # free palm apart lies along a flat valley, so each residual to 1 um only
        assert np.sum(a.residuals**2) == pytest.approx(np.sum(b.residuals**2), rel=1e-6)
        np.testing.assert_allclose(a.residuals, b.residuals, atol=1e-6)


def test_moving_columns_memo_gives_the_fresh_answers(hand):
    """The IK's moving columns memoised per hand on (fingers, palm): solves of other
    finger sets and palm modes, interleaved, give the answers of solves with the memo
    cleared (the same q, bit for bit), and a caller changing the columns it was handed
    does not change the next solve's."""
    from dexqp.hand import ik

    rng = np.random.default_rng(12)
    X, q0 = reachable_case(hand, rng)
    cases = [
        ({"thumb": X[3], "index": X[0]}, "fixed"),
        ({f: X[i] for i, f in enumerate(hand.finger_names)}, "free"),
        ({"middle": X[1]}, "fixed"),
    ]

    def fresh(targets, palm):
        hand.__dict__.pop("_moving_columns_memo", None)
        return solve_ik(hand, q0, targets, palm=palm).q

    ref = [fresh(*c) for c in cases]
    for i in [0, 1, 2, 0, 2, 1]:
        np.testing.assert_array_equal(solve_ik(hand, q0, cases[i][0], palm=cases[i][1]).q, ref[i])
    cols = ik._moving_columns(hand, ("index", "thumb"), "fixed")
    expected = cols.copy()
    cols[:] = 0
    np.testing.assert_array_equal(ik._moving_columns(hand, ("index", "thumb"), "fixed"), expected)
