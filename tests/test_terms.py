"""Each term of the step QP alone: its values against its formula and its derivatives
against finite differences of the quantity it linearises."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TASKS
from test_state import RHO, sphere_state

from dexqp.grasp.wrench_set import DIRECTIONS
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import Planner
from dexqp.planning.starts import project_starts
from dexqp.planning.state import PlanContext, evaluate
from dexqp.planning.terms import (
    DAMPING,
    JOINT_STEP,
    PLATEAU_TEMPERATURE,
    PLATEAU_WEIGHT,
    TRACK_WEIGHT,
    FingertipCoupling,
    FrictionPyramid,
    HandDamping,
    JointLimits,
    ManipulabilityResidual,
    Regularisation,
    StepPoint,
    TaskDeficiency,
    TorqueLimits,
    TrustRegion,
    default_terms,
    plateau_model,
)

W12 = np.linspace(1.0, 2.0, 12)


def point_of(**kw):
    return StepPoint.at(sphere_state(**kw))


# -- the task -------------------------------------------------------------------------------
def test_task_deficiency_rows_costs_and_bounds():
    point = point_of(seed=1, weights=W12, free=[True, False, True])
    lay = point.layout
    term = TaskDeficiency(W12, margin=1e-3, kappa=0.7)
    c = term.contribute(point)
    base, slope = point.support_model
    plateau, p_base, p_slope, p_eps = point.plateau_model
    assert plateau.any() and not plateau.all()  # the case has rows of both kinds
    row_base = np.where(plateau, p_base, base)
    row_slope = np.where(plateau[:, None], p_slope, slope)
    w_row = np.where(plateau, PLATEAU_WEIGHT * p_eps, 1.0) * W12
    t = point.state.targets
    np.testing.assert_allclose(base, point.state.supports, rtol=1e-14)
    rng = np.random.default_rng(2)
    for _ in range(5):
        x = rng.normal(size=lay.nx)
        y, sigma = x[lay.y], x[lay.sigma]
        # G x <= h  <=>  sigma_j >= t_j + margin - (base_j + slope_j y), the surrogate's
        # base and slope on the plateau rows
        np.testing.assert_allclose(
            c.G @ x - c.h, t + 1e-3 - (row_base + row_slope @ y) - sigma, atol=1e-12
        )
        assert 0.5 * x @ (c.diagonal * x) + c.linear @ x == pytest.approx(
            w_row @ sigma**2 + 0.7 * w_row @ sigma, rel=1e-13
        )
    np.testing.assert_array_equal(c.lb[lay.sigma], 0.0)
    assert np.all(np.isinf(c.ub))  # keep_met off: no upper bound
    assert c.model["linear_weight"] == 0.7


def test_keep_met_bounds_keep_every_support():
    h = sphere_state(n=6, seed=1).supports
    t0 = float(np.median(h)) - 5e-3  # some supports within t + 10 margin, some above
    point = point_of(n=6, seed=1, robustness=t0)
    base, _ = point.support_model
    assert np.any(base < t0 + 1e-2) and np.any(base > t0 + 1e-2)
    t, m = point.state.targets, 1e-3
    c = TaskDeficiency(np.ones(12), margin=m, keep_met=True).contribute(point)
    ub = c.ub[point.layout.sigma]
    np.testing.assert_allclose(ub, np.maximum(0.0, t + m - np.minimum(base, t + 10 * m)))
    # with sigma at its bound the row asks h_j(y) >= min(h_j, t_j + margin)
    np.testing.assert_allclose(t + m - ub, np.minimum(base, t + m), rtol=1e-14)


def test_plateau_rows_are_the_directions_no_site_supports():
    """The mask is exactly h_j = 0 < t_j; the nearest plateau direction weighs 1, the
    others exp(-(gap in nearest projection) / tau); off: no plateau rows."""
    point = point_of(seed=1, weights=W12, free=[True, False, True])
    plateau, _, _, p_eps = point.plateau_model
    h, t = point.state.supports, point.state.targets
    np.testing.assert_array_equal(plateau, (h <= 0.0) & (t > 0.0))
    free = np.flatnonzero(point.context.free)
    near = np.einsum("jd,nkd->jnk", DIRECTIONS, point.state.W[free]).max(axis=(1, 2))
    tau = PLATEAU_TEMPERATURE * t
    top = near[plateau].max()
    np.testing.assert_allclose(p_eps[plateau], np.exp((near - top) / tau)[plateau], rtol=1e-12)
    np.testing.assert_array_equal(p_eps[~plateau], 1.0)
    off = plateau_model(point.state, point.free_index, point.support_model[0], "off")
    assert not off[0].any()
    with pytest.raises(ValueError):
        plateau_model(point.state, point.free_index, point.support_model[0], "soft")


def test_keep_met_leaves_plateau_slacks_unbounded():
    """A raised target on a direction no site supports: the row is the surrogate's, and
    its slack has no keep_met bound (the QP stays feasible at y = 0)."""
    met = sphere_state(seed=1, robustness=0.0)
    assert met.thresholds_met
    state = met.retargeted(np.full(12, 0.5), met.radius)
    point = StepPoint.at(state)
    plateau = point.plateau_model[0]
    assert plateau.any()
    c = TaskDeficiency(np.ones(12), margin=1e-4, keep_met=True).contribute(point)
    ub = c.ub[point.layout.sigma]
    assert np.all(np.isinf(ub[plateau])) and np.all(np.isfinite(ub[~plateau]))


def test_deficiency_slope_is_the_derivative_of_the_true_supports():
    """base + slope y against the supports after a small tangent move of every free site."""
    point = point_of(seed=4, free=[True, True, False])
    ctx, state = point.context, point.state
    _, slope = point.support_model
    rng = np.random.default_rng(3)
    eps = 1e-7
    for _ in range(4):
        y = rng.normal(size=point.layout.n_free * 2)
        ds = (RHO * y).reshape(-1, 2)
        hp = ctx.supports(ctx.move(state.sites, eps * ds))
        hm = ctx.supports(ctx.move(state.sites, -eps * ds))
        np.testing.assert_allclose((hp - hm) / (2 * eps), slope @ y, atol=1e-5)


def test_forces_rows_equal_support_rows_at_the_active_edges():
    point = point_of(seed=5, formulation="forces")
    lay = point.layout
    n, k = point.state.W.shape[:2]
    assert lay.n_lambda == 12 * n * k
    proj = point.projections
    lam = np.zeros((12, n, k))
    active = proj.argmax(axis=2)
    for j in range(12):
        for i in range(n):
            if proj[j, i, active[j, i]] > 0:
                lam[j, i, active[j, i]] = 1.0
    x = np.random.default_rng(4).normal(size=lay.nx)
    x[lay.lam] = lam.ravel()
    forces = TaskDeficiency(np.ones(12), 1e-4, forces=True).contribute(point)
    supp = TaskDeficiency(np.ones(12), 1e-4).contribute(point)
    np.testing.assert_allclose(forces.G @ x - forces.h, supp.G @ x - supp.h, atol=1e-12)


def test_friction_pyramid_rows_sum_the_edge_weights():
    point = point_of(seed=6, formulation="forces")
    lay = point.layout
    n, k = point.state.W.shape[:2]
    c = FrictionPyramid().contribute(point)
    x = np.random.default_rng(5).uniform(size=lay.nx)
    np.testing.assert_allclose(c.G @ x, x[lay.lam].reshape(12 * n, k).sum(axis=1))
    np.testing.assert_array_equal(c.h, 1.0)
    np.testing.assert_array_equal(c.lb[lay.lam], 0.0)
    assert FrictionPyramid().contribute(point_of(seed=6)).G is None  # support: no lambda


def test_regularisation_and_trust_region():
    point = point_of(seed=7, radius=0.003, free=[False, True, True])
    lay = point.layout
    x = np.random.default_rng(6).normal(size=lay.nx)
    c = Regularisation(1e-3).contribute(point)
    assert 0.5 * x @ (c.diagonal * x) == pytest.approx(1e-3 * x[lay.y] @ x[lay.y], rel=1e-14)
    box = TrustRegion().contribute(point)
    np.testing.assert_allclose(box.ub[lay.y], 0.003 / RHO)
    np.testing.assert_allclose(box.lb[lay.y], -0.003 / RHO)
    assert np.all(np.isinf(box.ub[lay.sigma]))


# -- the hand ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def hand_point():
    problem = load_task(TASKS / "utah_mit_sphere.toml")
    pts = project_starts(problem)
    q = Planner(problem).initial_configuration(pts)
    ctx = PlanContext.from_problem(problem)
    assert ctx.free.all()
    return StepPoint.at(evaluate(ctx, pts, q, ctx.thresholds, 0.004, "start"))


def moved(point, z, eps):
    """The sites and configuration after eps z (z = [y ; u])."""
    lay, ctx = point.layout, point.context
    y, u = z[lay.y], z[lay.u]
    q1 = ctx.hand.hand.integrate(point.state.q, eps * point.hand_scale * u)
    pts1 = ctx.move(point.state.sites, eps * point.rho * y.reshape(-1, 2))
    return q1, pts1


def central(point, f, z, eps=1e-6):
    """(f(+eps z) - f(-eps z)) / (2 eps) of f(q, sites)."""
    return (f(*moved(point, z, eps)) - f(*moved(point, z, -eps))) / (2 * eps)


def test_fingertip_coupling_against_finite_differences(hand_point):
    point, setup = hand_point, hand_point.context.hand
    c = FingertipCoupling().contribute(point)
    s_t = np.sqrt(TRACK_WEIGHT) / point.rho

    def residual(q, pts):  # s_t (c_f - p_i - rho_f n_i), stacked: the pads' centres
        centres = setup.hand.pad_centres(q)[setup.rows]
        radii = setup.hand.pad_radii[setup.rows]
        return np.concatenate(
            [s_t * (c - p.position - r * p.normal) for c, r, p in zip(centres, radii, pts)]
        )

    # the same sum in another order: roundoff of the 0.1 m positions, times s_t
    r0 = residual(point.state.q, point.state.sites)
    np.testing.assert_allclose(-c.b, r0, rtol=1e-12, atol=1e-13 * s_t)
    z = np.random.default_rng(7).normal(size=point.layout.nz)
    lin = c.A @ z
    np.testing.assert_allclose(
        central(point, residual, z), lin, rtol=1e-5, atol=1e-6 * abs(lin).max()
    )


def test_manipulability_residual_jacobian_against_finite_differences(hand_point):
    point, setup = hand_point, hand_point.context.hand
    lam = setup.manipulability_weight
    c = ManipulabilityResidual(lam).contribute(point)
    mu = point.context.mu

    def residual(q, pts):
        return np.sqrt(lam) * setup.manipulability(q, pts, mu).r

    np.testing.assert_allclose(-c.b, residual(point.state.q, point.state.sites), rtol=1e-12)
    rng = np.random.default_rng(8)
    lay = point.layout
    for part in (lay.u, lay.y):  # R_q alone (the joints), then R_y alone (the sites)
        z = np.zeros(lay.nz)
        z[part] = rng.normal(size=z[part].size)
        lin = c.A @ z
        fd = central(point, residual, z)
        np.testing.assert_allclose(fd, lin, rtol=1e-4, atol=1e-5 * abs(lin).max())
    assert ManipulabilityResidual(0.0).contribute(point).A is None


def test_hand_damping_is_the_weighted_norm_of_u(hand_point):
    c = HandDamping().contribute(hand_point)
    lay = hand_point.layout
    z = np.random.default_rng(9).normal(size=lay.nz)
    assert np.sum((c.A @ z) ** 2) == pytest.approx(DAMPING * z[lay.u] @ z[lay.u], rel=1e-12)
    np.testing.assert_array_equal(c.b, 0.0)


def test_joint_limits_reach_exactly_the_limits(hand_point):
    point, hand = hand_point, hand_point.context.hand.hand
    lay = point.layout
    c = JointLimits().contribute(point)
    theta = point.state.q[7:]
    lb, ub = c.lb[lay.u][6:], c.ub[lay.u][6:]
    inside = (theta > hand.lower) & (theta < hand.upper)
    assert inside.any()
    np.testing.assert_allclose((theta + lb)[inside], hand.lower[inside], atol=1e-15)
    np.testing.assert_allclose((theta + ub)[inside], hand.upper[inside], atol=1e-15)
    assert np.all(lb <= 0) and np.all(ub >= 0)
    assert np.all(np.isinf(c.lb[lay.u][:6]))  # free palm: no joint limit


def test_trust_region_of_the_hand(hand_point):
    lay = hand_point.layout
    box = TrustRegion().contribute(hand_point).ub[lay.u]
    np.testing.assert_allclose(box[:3] * hand_point.hand_scale[:3], 0.004)  # [m]
    np.testing.assert_allclose(box[3:], JOINT_STEP)  # [rad]


def test_torque_limits_against_finite_differences(hand_point):
    point, setup = hand_point, hand_point.context.hand
    F = setup.contact_force
    c = TorqueLimits(F).contribute(point)

    def torques(q, pts):  # -F J_f^T n_i, per finger
        return [
            -F * setup.hand.finger_jacobian(q, f).T @ p.normal for f, p in zip(setup.fingers, pts)
        ]

    tau0 = torques(point.state.q, point.state.sites)
    efforts = [setup.hand.effort[list(setup.hand.finger(f).joint_indices)] for f in setup.fingers]
    limit = [np.maximum(e, np.abs(t)) for e, t in zip(efforts, tau0)]
    assert all(np.isfinite(lim).all() for lim in limit)
    h = np.concatenate([np.r_[lim - t, lim + t] for lim, t in zip(limit, tau0)])
    np.testing.assert_allclose(c.h, h, rtol=1e-13)
    assert np.all(c.h >= 0)  # feasible at x = 0
    z = np.random.default_rng(10).normal(size=point.layout.nz)
    x = np.zeros(point.layout.nx)
    x[: point.layout.nz] = z
    d_tau = [
        (a - b) / 2e-6
        for a, b in zip(torques(*moved(point, z, 1e-6)), torques(*moved(point, z, -1e-6)))
    ]
    fd = np.concatenate([np.r_[d, -d] for d in d_tau])
    lin = c.G @ x
    np.testing.assert_allclose(fd, lin, rtol=1e-4, atol=1e-5 * abs(lin).max())


def test_default_terms_follow_the_settings(hand_point):
    names = [type(t).__name__ for t in default_terms(hand_point.state)]
    assert names == [
        "TaskDeficiency",
        "Regularisation",
        "TrustRegion",
        "FingertipCoupling",
        "ManipulabilityResidual",
        "HandDamping",
        "JointLimits",
        "TorqueLimits",
        "PadOrientation",
        "LinkClearance",
    ]
    forces = default_terms(sphere_state(formulation="forces"))
    assert [type(t).__name__ for t in forces] == [
        "TaskDeficiency",
        "FrictionPyramid",
        "Regularisation",
        "TrustRegion",
    ]


def test_joint_margin_residual_against_its_formula_and_finite_differences():
    """l_k = max(0, g - d_k) / g, d_k the distance to the nearer limit; dl/dtheta by central
    differences away from the kinks (d_k = g and the range's middle)."""
    from dexqp.hand.joint_margin import joint_margin_residual

    lower, upper, g = np.array([-1.0, 0.0, 0.0, -0.5]), np.array([1.0, 2.0, 1.0, 0.5]), 0.2
    theta = np.array([-0.95, 1.9, 0.5, 0.5])  # 0.05 off lower, 0.1 off upper, middle, at upper
    value, slope = joint_margin_residual(theta, lower, upper, g)
    np.testing.assert_allclose(value, [0.75, 0.5, 0.0, 1.0], rtol=1e-12)
    h = 1e-7
    fd = (
        joint_margin_residual(theta + h, lower, upper, g)[0]
        - joint_margin_residual(theta - h, lower, upper, g)[0]
    ) / (2 * h)
    np.testing.assert_allclose(slope[:3], fd[:3], rtol=1e-6, atol=1e-9)
    assert slope[3] == pytest.approx(1 / g)  # at the upper limit: grows towards it


def test_joint_margin_rows_in_the_manipulability_residual(hand_point):
    """With hand.joint_margin the finger's residual r gets the rows l of its joints: the
    term's rows match the residual, and their Jacobian matches finite differences."""
    from dataclasses import replace

    from dexqp.hand.joint_margin import joint_margin_residual

    point = hand_point
    base = point.context.hand
    hand = base.hand
    g = 0.6  # wide enough that the start's joints are inside the band (rows not all 0)
    setup = replace(base, joint_margin=g)
    mu = point.context.mu
    q, pts = point.state.q, list(point.state.sites)
    plain = base.finger_terms(q, pts, mu)
    terms = setup.finger_terms(q, pts, mu)
    theta = hand.joints(q)
    inside = 0
    for (_, _, r0), (_, _, r1), f in zip(plain, terms, setup.fingers):
        idx = list(hand.finger(f).joint_indices)
        expect, _ = joint_margin_residual(theta[idx], hand.lower[idx], hand.upper[idx], g)
        np.testing.assert_allclose(r1.r, np.concatenate([r0.r, expect]), rtol=1e-12)
        inside += int(np.count_nonzero(expect))
    assert inside > 0
    assert setup.error(q, pts, mu) == pytest.approx(
        base.error(q, pts, mu)
        + setup.manipulability_weight * sum(float(r.r[-4:] @ r.r[-4:]) for _, _, r in terms)
    )

    def rows(qq, pp):
        return np.concatenate([r.r for _, _, r in setup.finger_terms(qq, list(pp), mu)])

    dr = np.concatenate([r.dr_dq for _, _, r in terms])
    u = np.random.default_rng(11).normal(size=dr.shape[1])
    eps = 1e-6
    fd = (rows(hand.integrate(q, eps * u), pts) - rows(hand.integrate(q, -eps * u), pts)) / (
        2 * eps
    )
    np.testing.assert_allclose(fd, dr @ u, rtol=1e-4, atol=1e-5 * abs(dr @ u).max())
