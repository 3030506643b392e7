"""Support function, deficiency and the paper's residual against hand-computed cases."""

from __future__ import annotations

import numpy as np

from dexqp.grasp.contact import primitive_wrenches
from dexqp.grasp.residual import paper_residual, wrench_basis
from dexqp.grasp.wrench_set import DIRECTIONS, deficiency, support

R, MU = 0.05, 0.5


def top_site(z=0.0):
    """One site on top of the cylinder of Figure 3-1: p = (0, R, z), n = +y, t1 = -x, t2 = z."""
    return primitive_wrenches(
        [[0, R, z]], [[0, 1.0, 0]], [[-1.0, 0, 0]], [[0, 0, 1.0]], MU, 4, np.zeros(3), R
    )


def test_support_of_one_contact():
    W = top_site()
    # pushing down (-y) with the full normal force; pulling (+y) impossible
    assert support(W, [0, -1, 0, 0, 0, 0]) == 1.0
    assert support(W, [0, 1, 0, 0, 0, 0]) == 0.0
    # friction: +-mu along x and z; moments: p x f / R with p = (0, R, 0)
    for d in ([1, 0, 0, 0, 0, 0], [-1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]):
        assert abs(support(W, d) - MU) < 1e-15
    assert abs(support(W, [0, 0, 0, 1, 0, 0]) - MU) < 1e-15  # Mx = fz
    assert support(W, [0, 0, 0, 0, 1, 0]) == 0.0  # My = 0 at z = 0
    assert abs(support(W, [0, 0, 0, 0, 0, 1]) - MU) < 1e-15  # Mz = -fx
    # a general direction: max over edges of d . w, clipped at 0
    d = np.array([0.3, -0.2, 0.1, 0.5, -0.4, 0.2])
    assert abs(support(W, d) - max(0.0, float(np.max(W[0] @ d)))) < 1e-15


def test_support_is_additive_over_sites():
    W1, W2 = top_site(0.0), top_site(0.03)
    W = np.concatenate([W1, W2])
    d = np.random.default_rng(0).normal(size=(20, 6))
    np.testing.assert_allclose(support(W, d), support(W1, d) + support(W2, d))


def test_deficiency_of_figure_3_1_task_at_the_top():
    """t+ = 0.5, t- = 0.5 except Fy- = 1.0: at the top only Fy+ and My+- fall short."""
    W = top_site()
    tp = np.full(6, 0.5)
    tm = np.full(6, 0.5)
    tm[1] = 1.0
    dp, dm = deficiency(W, tp, tm)
    np.testing.assert_allclose(dp, [0, 0.5, 0, 0, 0.5, 0], atol=1e-15)
    np.testing.assert_allclose(dm, [0, 0, 0, 0, 0.5, 0], atol=1e-15)


def test_deficiency_raised_site():
    """At height z the normal force adds Mx = z / R; My = +-mu z / R (hand-computed)."""
    z = R / 3
    dp, dm = deficiency(top_site(z), np.full(6, 0.5), np.r_[0.5, 1.0, 0.5, 0.5, 0.5, 0.5])
    zeta = z / R
    np.testing.assert_allclose(dp[4], 0.5 - MU * zeta, atol=1e-15)
    np.testing.assert_allclose(dm[4], 0.5 - MU * zeta, atol=1e-15)
    np.testing.assert_allclose(dm[3], zeta, atol=1e-15)  # h(-Mx) = 0.5 - zeta
    np.testing.assert_allclose(dp[3], 0.0, atol=1e-15)


def test_paper_residual_hand_computed():
    # wrenches spanning only the Fx axis: E removes what the contact can supply along it
    W = np.zeros((1, 2, 6))
    W[0, 0, 0] = 2.0
    W[0, 1, 0] = -0.5
    T = np.array([1.0, 0.3, 0, 0, 0, 0])
    np.testing.assert_allclose(paper_residual(W, T), [0, 0.3, 0, 0, 0, 0], atol=1e-15)
    T = np.array([3.0, 0, 0, 0, 0, 0])  # above the magnitude 2 in +x
    np.testing.assert_allclose(paper_residual(W, T), [1.0, 0, 0, 0, 0, 0], atol=1e-15)
    T = np.array([-1.0, 0, 0, 0, 0, 0])  # the negative sense only reaches -0.5
    np.testing.assert_allclose(paper_residual(W, T), [-0.5, 0, 0, 0, 0, 0], atol=1e-15)


def test_paper_residual_basis_and_rank():
    W = top_site()
    B = wrench_basis(W)
    np.testing.assert_allclose(B @ B.T, np.eye(B.shape[0]), atol=1e-12)
    A = W.reshape(-1, 6)
    assert B.shape[0] == np.linalg.matrix_rank(A)
    # a task inside the span and within the magnitudes leaves no residual
    T = 0.01 * A[0]
    assert np.linalg.norm(paper_residual(W, T)) < 1e-12


def test_directions_order():
    np.testing.assert_array_equal(DIRECTIONS[:6], np.eye(6))
    np.testing.assert_array_equal(DIRECTIONS[6:], -np.eye(6))
