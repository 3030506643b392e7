"""The paper's residual E(T) (dexqp.grasp.residual): the canonical basis against its
definition, the full-rank reduction to the per-axis deficiencies, the derivatives against
finite differences on a cylinder, an ellipsoid and a mesh, and the planner's
paper-residual objective (its merit, its step term, Figure 3-2)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import example_task, random_points

from dexqp.errors import InputError
from dexqp.geometry.analytic import CappedCylinder, Ellipsoid, InfiniteCylinder
from dexqp.grasp.contact import Contacts
from dexqp.grasp.residual import (
    canonical_basis,
    paper_residual,
    residual_model,
    residual_parts,
)
from dexqp.grasp.wrench_set import deficiency
from dexqp.planning.planner import Planner, plan
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task
from dexqp.planning.state import PlanContext, evaluate
from dexqp.planning.step import build_step
from dexqp.planning.terms import PaperResidual, StepPoint

MU, K = 0.5, 4


def wrenches(pts, c, rho, derivatives=False):
    C = Contacts.from_points(pts, derivatives=derivatives)
    W = C.wrenches(MU, K, c, rho)
    return (W, C.wrench_derivatives(MU, K, c, rho)) if derivatives else W


def cases():
    """(name, surface, c, rho, points(seed, n)): a cylinder, an ellipsoid and a mesh (face
    interiors: a move across a face edge has no derivative)."""
    cyl = InfiniteCylinder(0.04, center=(0.0, 0.0, 0.01), axis=(1, 1, 0))
    yield "cylinder", cyl, np.array([0.0, 0.0, 0.01]), 0.04, lambda s, n: random_points(cyl, n, s)
    e = Ellipsoid((0.05, 0.04, 0.03))
    yield "ellipsoid", e, np.zeros(3), 0.05, lambda s, n: random_points(e, n, s)
    trimesh = pytest.importorskip("trimesh")
    from dexqp.geometry.mesh import MeshSurface

    mesh = MeshSurface(trimesh.creation.icosphere(subdivisions=3, radius=0.04))
    c = mesh.default_center_of_mass()

    def interior(seed, n):
        rng = np.random.default_rng(seed)
        faces = rng.choice(len(mesh.faces), n, replace=False)
        return [mesh.point_at(int(f), rng.dirichlet([4.0, 4.0, 4.0])) for f in faces]

    yield "mesh", mesh, c, mesh.default_torque_scale(c), interior


# -- the canonical basis -----------------------------------------------------------------
def test_full_rank_basis_is_the_axes_and_E_is_the_deficiencies():
    """At rank 6 B = I and E(T+) = delta+, E(T-) = -delta- (T- = -t-), per axis."""
    e = Ellipsoid((0.05, 0.04, 0.03))
    rng = np.random.default_rng(0)
    checked = 0
    for seed in range(6):
        W = wrenches(random_points(e, 4, seed), np.zeros(3), 0.05)
        basis = canonical_basis(W)
        assert basis.rank == 6
        np.testing.assert_array_equal(basis.B, np.eye(6))
        tp, tm = rng.uniform(0.1, 1.5, 6), rng.uniform(0.1, 1.5, 6)
        dp, dm = deficiency(W, tp, tm)
        np.testing.assert_allclose(paper_residual(W, tp), dp, atol=1e-14)
        np.testing.assert_allclose(paper_residual(W, -tm), -dm, atol=1e-14)
        checked += int(np.any(dp > 0) and np.any(dp == 0))  # both branches of MAG
    assert checked >= 2


@pytest.mark.parametrize("n", [1, 2])
def test_basis_below_full_rank_is_the_procrustes_basis(n):
    """B is orthonormal in the span, the same for any ordering of the wrenches, equals
    Q polar(Q^T E_J) for an independent orthonormal Q, and no rotation of it within the
    span is closer to the axes J."""
    e = Ellipsoid((0.05, 0.04, 0.03))
    rng = np.random.default_rng(1)
    for seed in range(4):
        W = wrenches(random_points(e, n, seed), np.zeros(3), 0.05)
        basis = canonical_basis(W)
        B, J, r = basis.B, basis.axes, basis.rank
        A = W.reshape(-1, 6)
        assert r == np.linalg.matrix_rank(A) < 6
        np.testing.assert_allclose(B.T @ B, np.eye(r), atol=1e-12)
        Q = np.linalg.qr(A.T @ rng.normal(size=(A.shape[0], r)))[0]  # another basis of it
        np.testing.assert_allclose(Q @ (Q.T @ B), B, atol=1e-12)  # inside the span
        U, _, Vt = np.linalg.svd(Q.T[:, J])
        np.testing.assert_allclose(Q @ U @ Vt, B, atol=1e-10)
        shuffled = A[rng.permutation(A.shape[0])] * rng.uniform(0.5, 2.0, (A.shape[0], 1))
        np.testing.assert_allclose(canonical_basis(shuffled.reshape(1, -1, 6)).B, B, atol=1e-10)
        target = np.eye(6)[:, J]
        for _ in range(5):
            R = np.linalg.qr(rng.normal(size=(r, r)))[0]
            assert np.linalg.norm(B @ R - target) >= np.linalg.norm(B - target) - 1e-12
        # J maximises det P_JJ over the r-subsets of the axes
        P = basis.P
        best = np.linalg.det(P[np.ix_(J, J)])
        from itertools import combinations

        for S in combinations(range(6), r):
            assert np.linalg.det(P[np.ix_(S, S)]) <= best * (1 + 1e-9)


def test_decomposition_of_the_squared_residual():
    """|E|^2 = |(I - P) T|^2 + sum of the squared deficiencies along +-b."""
    e = Ellipsoid((0.05, 0.04, 0.03))
    rng = np.random.default_rng(2)
    for n in (1, 2, 3):
        W = wrenches(random_points(e, n, n), np.zeros(3), 0.05)
        T = rng.normal(size=6)
        E, d = residual_parts(W, T)
        P = canonical_basis(W).P
        out = T - P @ T
        assert E @ E == pytest.approx(out @ out + d @ d, rel=1e-12)
        np.testing.assert_allclose(E, paper_residual(W, T), atol=1e-15)


# -- the derivatives ---------------------------------------------------------------------
@pytest.mark.parametrize("name", ["cylinder", "ellipsoid", "mesh"])
@pytest.mark.parametrize("n", [2, 3])
def test_derivatives_against_finite_differences(name, n):
    """dE, d((I - P) T), d(sigma T . b) and dh(sigma b) along each site's tangent
    coordinates against central differences of moved sites (two hard sites: rank 5, the
    basis moves; three: rank 6)."""
    surface, c, rho, points = next((s, c, r, p) for nm, s, c, r, p in cases() if nm == name)
    rng = np.random.default_rng(4)
    eps = 1e-7
    tested = 0
    for seed in range(3):
        pts = points(seed, n)
        W, dW = wrenches(pts, c, rho, derivatives=True)
        T = rng.uniform(0.2, 1.0, 6) * rng.choice([-1.0, 1.0], 6)
        model = residual_model(W, dW, T)
        for i in range(n):
            for a in range(2):
                d = np.zeros(2)
                d[a] = eps
                plus, minus = list(pts), list(pts)
                plus[i], minus[i] = surface.move(pts[i], d), surface.move(pts[i], -d)
                mp = residual_model(wrenches(plus, c, rho), dW, T)
                mm = residual_model(wrenches(minus, c, rho), dW, T)
                if mp.basis.rank != model.basis.rank or not np.array_equal(
                    mp.basis.axes, mm.basis.axes
                ):
                    continue  # a kink of the rank or of J
                for got, fp, fm in (
                    (model.dE[:, i, a], mp.E, mm.E),
                    (model.d_outside[:, i, a], mp.outside, mm.outside),
                    (model.d_targets[:, i, a], mp.targets, mm.targets),
                    (model.d_supports[:, i, a], mp.supports, mm.supports),
                ):
                    fd = (fp - fm) / (2 * eps)
                    np.testing.assert_allclose(got, fd, atol=2e-5 * max(1.0, np.abs(fd).max()))
                tested += 1
    assert tested >= 3 * n


# -- the planner's objective --------------------------------------------------------------
def two_site_problem(objective="paper_residual", **task):
    surface = CappedCylinder(0.03, 0.1)
    pts = random_points(surface, 2, 3)
    return GraspProblem(
        surface,
        Task(0.5, min_epsilon=0.0, **task),
        ContactModel(MU, K, torque_scale=0.03, center_of_mass=(0.0, 0.0, 0.0)),
        tuple(SiteSpec(f"s{i}", p.position) for i, p in enumerate(pts)),
        PlannerSettings(objective=objective, guidance="off"),
    )


def test_merit_is_the_weighted_residual_and_the_deficiency_one_at_full_rank():
    problem = two_site_problem(weights_positive=(2.0,) * 6, weights_negative=(0.5,) * 6)
    ctx = PlanContext.from_problem(problem)
    sites = [problem.surface.locate(np.asarray(s.start)) for s in problem.sites]
    state = evaluate(ctx, sites, None, ctx.thresholds, 0.01, "start")
    W = ctx.wrenches(sites)[0]
    Ep, Em = paper_residual(W, np.full(6, 0.5)), paper_residual(W, -np.full(6, 0.5))
    assert state.merit == pytest.approx(2.0 * Ep @ Ep + 0.5 * Em @ Em, rel=1e-12)
    # four sites of an ellipsoid: rank 6, the merit equals the deficiency objective
    e = Ellipsoid((0.05, 0.04, 0.03))
    pts = random_points(e, 4, 7)
    specs = tuple(SiteSpec(f"s{i}", p.position) for i, p in enumerate(pts))
    merits = []
    for objective in ("deficiency", "paper_residual"):
        p = GraspProblem(e, Task(1.5, min_epsilon=0.0), ContactModel(MU, K), specs,
                         PlannerSettings(objective=objective))  # fmt: skip
        c = PlanContext.from_problem(p)
        merits.append(evaluate(c, pts, None, c.thresholds, 0.01, "start").merit)
    assert merits[0] > 0 and merits[1] == pytest.approx(merits[0], rel=1e-12)


def test_step_term_rows_and_its_prediction_at_zero_is_the_merit():
    problem = two_site_problem()
    ctx = PlanContext.from_problem(problem)
    sites = [problem.surface.locate(np.asarray(s.start)) for s in problem.sites]
    state = evaluate(ctx, sites, None, ctx.thresholds, 0.01, "start")
    point = StepPoint.at(state)
    lay = point.layout
    models = point.residual_models
    r = models[0].basis.rank
    assert lay.directions == 4 * r
    c = PaperResidual((1.0, 1.0), 1e-3).contribute(point)
    tau = np.concatenate([m.targets for m in models])
    h = np.concatenate([m.supports for m in models])
    slope = point.support_model[1]
    x = np.random.default_rng(5).normal(size=lay.nx)
    y, sigma = x[lay.y], x[lay.sigma]
    np.testing.assert_allclose(c.G @ x - c.h, tau + 1e-3 - (h + slope @ y) - sigma, atol=1e-12)
    out = np.concatenate([m.outside for m in models])
    d_out = [m.d_outside[:, point.free_index].reshape(6, -1) @ y for m in models]
    lin = out + point.rho * np.concatenate(d_out)
    np.testing.assert_allclose(c.A[:, lay.y] @ y - c.b, lin, atol=1e-12)
    qp = build_step(state)
    assert qp.terms[0] == "PaperResidual"
    assert qp.predicted_objective(np.zeros((2, 2))) == pytest.approx(state.merit, rel=1e-12)


def test_figure_3_2_paper_residual_ends_below_the_deficiency_objective():
    """From the example start the paper's objective ends with a smaller |E(T+)|^2 +
    |E(T-)|^2 than the deficiency objective (which meets the twelve thresholds)."""
    problem = example_task("fig3_2_two_sites.toml")
    out = {}
    for objective in ("deficiency", "paper_residual"):
        res = plan(problem.with_settings(objective=objective), analyse=False)
        j = res.to_json()
        assert j["planner_objective"] == objective
        assert j["paper_residual"]["rank"] == 5
        out[objective] = (res, j["paper_residual"]["squared_norm"])
    res_d, e_d = out["deficiency"]
    res_p, e_p = out["paper_residual"]
    assert res_d.converged and e_d > 0.1
    assert e_p < e_d
    # E vanished with a deficiency left: stalled, and the message says why
    assert res_p.status == "stalled" and "paper's residual is zero" in res_p.message
    assert e_p <= 1e-12 and res_p.deficient()
    Ep, Em = res_p.paper_residual_plus, res_p.paper_residual_minus
    assert e_p == pytest.approx(Ep @ Ep + Em @ Em)


def test_a_vanished_residual_with_only_epsilon_left_goes_on():
    """E = 0 (rank 6, the twelve met) but the epsilon target not: the plan goes on."""
    e = Ellipsoid((0.05, 0.04, 0.03))
    pts = random_points(e, 4, 7)
    specs = tuple(SiteSpec(f"s{i}", p.position) for i, p in enumerate(pts))
    problem = GraspProblem(e, Task(0.05, min_epsilon=0.5), ContactModel(MU, K), specs,
                           PlannerSettings(objective="paper_residual", guidance="off"))  # fmt: skip
    planner = Planner(problem)
    state = planner.start(pts)
    assert state.residual == 0.0 and np.all(state.deficiency == 0.0)
    assert state.epsilon_deficiency > 0 and not planner.residual_vanished(state)


def test_paper_residual_input_errors():
    with pytest.raises(InputError, match="planner.objective"):
        PlannerSettings(objective="residual")
    with pytest.raises(InputError, match="task.directions"):
        two_site_problem(directions="sphere")
    with pytest.raises(InputError, match="task.weights_positive"):
        two_site_problem(weights_positive=(1.0, 2.0, 1.0, 1.0, 1.0, 1.0))
    with pytest.raises(InputError, match="planner.formulation"):
        p = two_site_problem("deficiency")
        p.with_settings(objective="paper_residual", formulation="forces")
