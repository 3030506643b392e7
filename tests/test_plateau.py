"""Gradients on plateaus: the surrogates of a zero support against finite differences and
their bounds, and the local migration where no site supports a deficient direction
(docs/planner.md, "Plateaus")."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import FIG31

import dexqp.planning.terms as terms
from dexqp import plan
from dexqp.geometry.analytic import Sphere
from dexqp.grasp.contact import wrenches_at
from dexqp.grasp.wrench_set import (
    DIRECTIONS,
    best_edges,
    nearest_edge_weights,
    site_supports,
    smoothed_site_supports,
)
from dexqp.io.taskfile import load_task
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task
from dexqp.planning.state import PlanContext, evaluate

MU, K, R = 0.5, 4, 0.04
CENTER = np.zeros(3)


def clustered_sites(surface, seed, cap_deg=20.0, n=4):
    """n points within cap_deg of +x: every normal force pushes in -x, and with mu = 0.5
    no edge reaches +x closer than 63.4 degrees from the pole (Fx+ has zero support)."""
    rng = np.random.default_rng(seed)
    cap = np.radians(cap_deg)
    pts = []
    for _ in range(n):
        a, b = cap * np.sqrt(rng.uniform()), rng.uniform(0.0, 2 * np.pi)
        u = np.array([np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)])
        pts.append(surface.locate(1.1 * R * u))
    return pts


def wrenches(pts, derivatives=False):
    return wrenches_at(pts, MU, K, CENTER, R, derivatives)


def moved(surface, pts, i, ds):
    out = list(pts)
    out[i] = surface.move(pts[i], ds)
    return out


# -- the surrogates ---------------------------------------------------------------------------
def test_best_edges_and_weights_against_their_definitions():
    pts = clustered_sites(Sphere(R), 0)
    W, _ = wrenches(pts)
    p, a = best_edges(W, DIRECTIONS)
    proj = np.array([[[d @ w for w in Wi] for Wi in W] for d in DIRECTIONS])
    np.testing.assert_allclose(p, proj.max(axis=2), rtol=1e-14)
    np.testing.assert_array_equal(a, proj.argmax(axis=2))
    np.testing.assert_allclose(np.maximum(p, 0.0), site_supports(W, DIRECTIONS), rtol=1e-14)
    assert np.all(p[0] < 0.0)  # Fx+: no site pushes along +x
    tau = np.linspace(0.01, 0.2, 12)
    lam = nearest_edge_weights(p, tau)
    e = np.exp(p / tau[:, None])
    np.testing.assert_allclose(lam, e / e.sum(axis=1, keepdims=True), rtol=1e-12)
    # a lower bound of the support with any weights in [0, 1]
    assert np.all((lam * p).sum(axis=1) <= site_supports(W, DIRECTIONS).sum(axis=1) + 1e-15)


@pytest.mark.parametrize("seed", [0, 3])
def test_nearest_surrogate_slope_against_central_differences(seed):
    """The plateau row's slope is the derivative of sum_i lambda_i p_i (weights held,
    active edges of the linearisation point) along every free site's tangent moves."""
    surface = Sphere(R)
    pts = clustered_sites(surface, seed)
    W, dW = wrenches(pts, True)
    p, a = best_edges(W, DIRECTIONS)
    lam = nearest_edge_weights(p, 0.05)
    eps = 1e-7
    for i in range(len(pts)):
        slope = np.einsum("jd,jda->ja", DIRECTIONS, dW[i, a[:, i]]) * lam[:, i, None]
        for ds in np.eye(2):
            Wp, _ = wrenches(moved(surface, pts, i, eps * ds))
            Wm, _ = wrenches(moved(surface, pts, i, -eps * ds))
            fp = np.einsum("jd,jd->j", DIRECTIONS, Wp[i][a[:, i]]) * lam[:, i]
            fm = np.einsum("jd,jd->j", DIRECTIONS, Wm[i][a[:, i]]) * lam[:, i]
            np.testing.assert_allclose((fp - fm) / (2 * eps), slope @ ds, atol=1e-6)


@pytest.mark.parametrize("tau", [0.02, 0.1, 0.5])
def test_smoothed_support_bounds_and_derivative(tau):
    surface = Sphere(R)
    pts = clustered_sites(surface, 1)
    W, dW = wrenches(pts, True)
    g, dg = smoothed_site_supports(W, DIRECTIONS, tau, dW)
    h = site_supports(W, DIRECTIONS)
    assert np.all(g >= h) and np.all(g <= h + tau * np.log(K + 1) + 1e-15)
    # the zero vertex only: g = tau log(1 + sum_k exp(p_k / tau)), here directly
    proj = np.einsum("jd,nkd->jnk", DIRECTIONS, W)
    np.testing.assert_allclose(g, tau * np.log1p(np.exp(proj / tau).sum(axis=2)), rtol=1e-12)
    eps = 1e-7
    for i in range(len(pts)):
        for c, ds in enumerate(np.eye(2)):
            Wp, _ = wrenches(moved(surface, pts, i, eps * ds))
            Wm, _ = wrenches(moved(surface, pts, i, -eps * ds))
            fd = (
                smoothed_site_supports(Wp, DIRECTIONS, tau)
                - smoothed_site_supports(Wm, DIRECTIONS, tau)
            ) / (2 * eps)
            np.testing.assert_allclose(fd[:, i], dg[:, i, c], atol=1e-5)
            others = np.delete(fd, i, axis=1)  # another site's support does not move
            np.testing.assert_allclose(others, 0.0, atol=1e-6)


def test_plateau_model_uses_the_nearest_surrogate():
    """On the clustered start, Fx+ is a plateau row whose base and slope are the
    weighted best-edge projections of the free sites."""
    problem = clustered_problem(0)
    ctx = PlanContext.from_problem(problem)
    pts = [problem.surface.locate(np.array(s.start)) for s in problem.sites]
    state = evaluate(ctx, pts, None, ctx.thresholds, 0.01, "start").with_derivatives()
    idx = np.arange(len(pts))
    mask, base, slope, eps = terms.plateau_model(state, idx, state.supports, "nearest")
    assert mask[0] and state.supports[0] == 0.0
    p, a = best_edges(state.W, DIRECTIONS[mask])
    lam = nearest_edge_weights(p, terms.PLATEAU_TEMPERATURE * state.targets[mask])
    np.testing.assert_allclose(base[mask], (lam * p).sum(axis=1), rtol=1e-12)
    assert np.all(base[mask] < 0.0)
    dWa = state.dW[idx[None, :], a]
    expect = ctx.rho * lam[..., None] * np.einsum("md,mida->mia", DIRECTIONS[mask], dWa)
    np.testing.assert_allclose(slope[mask], expect.reshape(mask.sum(), -1), rtol=1e-12)
    np.testing.assert_array_equal(slope[~mask], 0.0)
    assert eps[mask].max() == 1.0


# -- the migration on a plateau ---------------------------------------------------------------
def clustered_problem(seed):
    surface = Sphere(R)
    sites = tuple(
        SiteSpec(f"s{i}", tuple(p.position)) for i, p in enumerate(clustered_sites(surface, seed))
    )
    return GraspProblem(
        surface=surface,
        task=Task(robustness=0.5, min_epsilon=0.0),  # the plateau alone
        contact=ContactModel(friction=MU, cone_edges=K),
        sites=sites,
        settings=PlannerSettings(guidance="off"),  # the local migration from these starts
    )


@pytest.fixture
def surrogate_off(monkeypatch):
    monkeypatch.setattr(terms, "PLATEAU_SURROGATE", "off")


def test_clustered_start_stalls_without_the_surrogate(surrogate_off):
    r = plan(clustered_problem(0), analyse=False)
    assert r.status == "stalled" and r.deficiency_plus[0] == pytest.approx(0.5)
    assert "Fx+" in r.message


def test_clustered_start_converges_with_the_surrogate():
    """Four sites within 20 degrees of +x (Fx+ unsupported): the plan now spreads them
    until some site pushes along +x and meets the task (before: stalled in 6 steps)."""
    problem = clustered_problem(0)
    r = plan(problem, analyse=False)
    assert r.status == "converged" and r.iterations <= 10
    W, _ = wrenches([problem.surface.locate(x) for x in r.positions()])
    h = site_supports(W, DIRECTIONS).sum(axis=1)  # independent of the planner
    assert np.all(h >= problem.task.thresholds - 1e-6)


# -- Figure 3-1 from starts around the cylinder -----------------------------------------------
def fig31_from(deg, z=0.04):
    problem = load_task(FIG31)
    a, rc = np.radians(deg), 0.05
    start = (rc * np.cos(a), rc * np.sin(a), z)
    return replace(problem, sites=(SiteSpec("site", start),))


def end_angle(r):
    p = r.positions()[0]
    return np.degrees(np.arctan2(p[1], p[0])) % 360.0


@pytest.mark.parametrize("deg", [60, 120])
def test_fig3_1_plateau_starts_reach_the_top(deg):
    """From the plateaus next to the top (Fx+ or Fx-, My+ or My- unsupported, every
    deficient term at its whole threshold) the site reaches the top (90 degrees)."""
    r = plan(fig31_from(deg), analyse=False)
    assert abs(end_angle(r) - 90.0) <= 2.0
    assert r.objective == pytest.approx(0.5, abs=1e-6)


@pytest.mark.parametrize("deg", [60, 120])
def test_fig3_1_plateau_starts_do_not_move_without_the_surrogate(deg, surrogate_off):
    r = plan(fig31_from(deg), analyse=False)
    assert end_angle(r) == pytest.approx(deg, abs=1e-6)


def fig31_objective(problem, deg, z):
    ctx = PlanContext.from_problem(problem)
    a = np.radians(deg)
    site = problem.surface.locate(np.array([0.05 * np.cos(a), 0.05 * np.sin(a), z]))
    return evaluate(ctx, [site], None, ctx.thresholds, 0.01, "start").objective


def test_fig3_1_bottom_is_a_local_minimum_of_the_true_objective():
    """Why the starts at 240-300 degrees end at the bottom (270) and not on top: the true
    objective has a strict local minimum there (1.25 against 0.5 on top), so no move that
    the planner accepts (the true merit must decrease) leaves it; reaching the top from
    there is global guidance's work. Checked on a ring of moves of 1-20 degrees and
    1-10 mm."""
    problem = load_task(FIG31)
    phi0 = fig31_objective(problem, 270.0, 0.05)
    assert phi0 == pytest.approx(1.25, abs=1e-9)
    for dd in (1.0, 5.0, 20.0):
        for dz in (-0.01, -0.001, 0.0, 0.001, 0.01):
            for s in (-1, 1):
                assert fig31_objective(problem, 270.0 + s * dd, 0.05 + dz) > phi0
    r = plan(fig31_from(270), analyse=False)
    assert abs(end_angle(r) - 270.0) <= 2.0 and r.objective == pytest.approx(phi0, abs=1e-6)
