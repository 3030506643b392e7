"""The signed L1 epsilon (dexqp.grasp.epsilon) and the planner's epsilon term
(task.min_epsilon): values against the metrics' epsilon, derivatives against finite
differences, the step QP's rows, a plan that meets it, its bound and the JSON keys."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import random_points

from dexqp.geometry.analytic import Ellipsoid, Sphere
from dexqp.grasp.contact import Contacts
from dexqp.grasp.epsilon import FacetStore, epsilon_bound, epsilon_model, signed_epsilon
from dexqp.grasp.metrics import epsilon_l1, force_closure
from dexqp.planning.planner import plan
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task
from dexqp.planning.state import PlanContext, evaluate
from dexqp.planning.step import build_step
from dexqp.planning.terms import EPSILON_BAND, EpsilonDeficiency, StepPoint

MU, K = 0.5, 4


def wrenches(pts, c, rho, derivatives=False):
    C = Contacts.from_points(pts, derivatives=derivatives)
    W = C.wrenches(MU, K, c, rho)
    return (W, C.wrench_derivatives(MU, K, c, rho)) if derivatives else W


def surfaces():
    """(surface, c, rho, points(seed)): an ellipsoid, and an icosphere mesh whose points
    are face interiors (a move across a face edge has no derivative)."""
    e = Ellipsoid((0.05, 0.04, 0.03))
    yield e, np.zeros(3), 0.05, lambda seed: random_points(e, 4, seed)
    trimesh = pytest.importorskip("trimesh")
    from dexqp.geometry.mesh import MeshSurface

    mesh = MeshSurface(trimesh.creation.icosphere(subdivisions=3, radius=0.04))
    c = mesh.default_center_of_mass()

    def interior(seed):
        rng = np.random.default_rng(seed)
        faces = rng.choice(len(mesh.faces), 4, replace=False)
        return [mesh.point_at(int(f), rng.dirichlet([4.0, 4.0, 4.0])) for f in faces]

    yield mesh, c, mesh.default_torque_scale(c), interior


def test_signed_epsilon_is_the_metric_in_closure_and_negative_outside():
    surface = Ellipsoid((0.05, 0.04, 0.03))
    inside = outside = 0
    for seed in range(12):
        W = wrenches(random_points(surface, 4, seed), np.zeros(3), 0.05)
        e = signed_epsilon(W)
        if force_closure(W, distance=False).force_closure:
            assert e == pytest.approx(epsilon_l1(W)[0], rel=1e-9, abs=1e-12)
            inside += 1
        else:
            assert e <= 1e-12
            outside += 1
    assert inside and outside
    # fewer than 7 wrenches (one site): no facets, e = 0
    assert signed_epsilon(wrenches(random_points(surface, 1, 0), np.zeros(3), 0.05)) == 0.0


@pytest.mark.parametrize("which", [0, 1])
def test_facet_slopes_against_finite_differences(which):
    surface, c, rho, points = list(surfaces())[which]
    rng = np.random.default_rng(5)
    checked = 0
    for seed in range(4):
        pts = points(seed)
        W, dW = wrenches(pts, c, rho, True)
        m = epsilon_model(W, dW)
        j = int(np.argmin(m.offsets))
        ds = rng.normal(size=(4, 2)) * 1e-7 * rho / 0.05
        plus = [surface.move(p, d) for p, d in zip(pts, ds)]
        minus = [surface.move(p, -d) for p, d in zip(pts, ds)]
        fd = (signed_epsilon(wrenches(plus, c, rho)) - signed_epsilon(wrenches(minus, c, rho))) / 2
        pred = float(np.einsum("na,na->", m.slopes[j], ds))
        assert fd == pytest.approx(pred, rel=1e-4, abs=1e-13)
        checked += 1
    assert checked == 4


def test_level_keeps_the_facets_below_it():
    W, dW = wrenches(random_points(Sphere(0.05), 4, 3), np.zeros(3), 0.05, True)
    full = epsilon_model(W, dW)
    part = epsilon_model(W, dW, level=full.value + 0.1)
    assert part.offsets.size == np.sum(full.offsets <= full.value + 0.1) < full.offsets.size
    assert part.value == full.value


def test_facet_bound_is_above_the_epsilon_and_tight_with_its_own_facets():
    """epsilon_bound: the support along unit directions bounds the signed epsilon from
    above (checked against each set's own hull, in closure and outside), reaches it with
    the set's own lowest facet among the directions, and with ``rest_support`` is the
    bound of the union (the rest's wrenches stacked in)."""
    surface = Ellipsoid((0.05, 0.04, 0.03))
    rng = np.random.default_rng(7)
    sets = [wrenches(random_points(surface, 4, seed), np.zeros(3), 0.05) for seed in range(16)]
    pool = np.concatenate([epsilon_model(W).normals for W in sets[8:]])
    random = rng.normal(size=(200, 6))
    random /= np.linalg.norm(random, axis=1, keepdims=True)
    signs = set()
    for W in sets[:8]:
        e = signed_epsilon(W)
        signs.add(e > 0)
        for normals in (pool, random, pool[:5]):
            assert epsilon_bound(W, normals) >= e - 1e-12
        own = epsilon_model(W)
        lowest = own.normals[np.argmin(own.offsets)][None]
        assert epsilon_bound(W, np.concatenate([random, lowest])) == pytest.approx(
            max(e, 0.0), rel=1e-9, abs=1e-12
        )
        V = W.reshape(-1, 6)
        rest, point = V[:12], V[12:]
        support = (rest @ pool.T).max(axis=0)
        assert epsilon_bound(point, pool, support) == pytest.approx(
            epsilon_bound(V, pool), rel=1e-12
        )
    assert signs == {True, False}  # sets in closure and not
    assert epsilon_bound(sets[0], np.zeros((0, 6))) == np.inf


def test_facet_store_keeps_the_most_recent_normals():
    store = FacetStore(limit=5)
    a = np.eye(6)
    store.add(a[:3])
    store.add(np.zeros((0, 6)))
    store.add(a[3:])
    np.testing.assert_array_equal(store.normals, a[1:])
    W = np.array([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [-1.0, 0.5, 0.0, 0.0, 0.0, 0.0]])
    assert store.bound(W) == pytest.approx(2.0)  # the least of the supports along e_2..e_6


def problem_of(pts, surface, min_epsilon, **settings):
    specs = tuple(SiteSpec(f"s{i}", p.position) for i, p in enumerate(pts))
    model = ContactModel(MU, K, torque_scale=0.05, center_of_mass=(0.0, 0.0, 0.0))
    return GraspProblem(
        surface,
        Task(0.5, min_epsilon=min_epsilon),
        model,
        specs,
        PlannerSettings(guidance="off", **settings),
    )


def test_epsilon_rows_of_the_step_qp():
    surface = Ellipsoid((0.05, 0.04, 0.03))
    pts = random_points(surface, 4, 1)
    problem = problem_of(pts, surface, 0.1)
    ctx = PlanContext.from_problem(problem)
    state = evaluate(ctx, pts, None, ctx.thresholds, 0.005, "start")
    assert state.epsilon == pytest.approx(signed_epsilon(wrenches(pts, np.zeros(3), 0.05)))
    assert state.epsilon_deficiency == pytest.approx(max(0.0, 0.1 - state.epsilon))
    assert not state.thresholds_met
    point = StepPoint.at(state)
    offsets, slope = point.epsilon_model
    assert np.all(offsets <= max(0.1, state.epsilon) + EPSILON_BAND * 0.1)
    assert offsets.min() == pytest.approx(state.epsilon)
    lay = point.layout
    assert lay.epsilon == 1 and lay.eps.stop == lay.nx and lay.sigma.stop == lay.eps.start
    c = EpsilonDeficiency(1.0, 0.1, 1e-4).contribute(point)
    np.testing.assert_array_equal(c.G[:, lay.y], -slope)
    np.testing.assert_array_equal(c.G[:, lay.eps][:, 0], -1.0)
    np.testing.assert_allclose(c.h, -(0.1 + 1e-4 - offsets))
    # the step's prediction adds w_e max(0, t_e - min_f(b_f + slope_f y))^2
    qp = build_step(state)
    assert "EpsilonDeficiency" in qp.terms
    y = np.random.default_rng(0).normal(size=2 * lay.n_free) * 1e-3
    ds = (0.05 * y).reshape(-1, 2)
    de = max(0.0, 0.1 - float((offsets + slope @ y).min()))
    no_eps = problem_of(pts, surface, 0.0)
    ctx0 = PlanContext.from_problem(no_eps)
    qp0 = build_step(evaluate(ctx0, pts, None, ctx0.thresholds, 0.005, "start"))
    assert qp.predicted_objective(ds) == pytest.approx(qp0.predicted_objective(ds) + de**2)


def test_a_plan_meets_min_epsilon_where_the_axes_stall():
    """From these starts the twelve axes are met without closure (stalled); with
    min_epsilon the plan converges to a grasp whose epsilon_l1 is at least the target."""
    surface = Ellipsoid((0.05, 0.04, 0.03))
    pts = random_points(surface, 4, 3)
    axes = plan(problem_of(pts, surface, 0.0), analyse=False)
    assert axes.status == "stalled"
    r = plan(problem_of(pts, surface, 0.12))
    assert r.converged, r.message
    assert r.metrics.epsilon_l1 >= 0.12 - 1e-6
    assert r.epsilon == pytest.approx(r.metrics.epsilon_l1, rel=1e-9)
    out = json.loads(json.dumps(r.to_json(), allow_nan=False))
    assert out["epsilon"]["target"] == 0.12 and out["epsilon"]["deficiency"] <= 1e-6
    assert out["task"]["min_epsilon"] == 0.12
    assert out["bounds"]["epsilon"]["exceeded"] is False
    assert "epsilon" in out["message"]
    assert axes.to_json()["epsilon"] is None


def test_min_epsilon_above_its_bound_is_infeasible():
    surface = Sphere(0.05)
    pts = random_points(surface, 4, 0)
    r = plan(problem_of(pts, surface, 5.0), analyse=False)
    assert r.status == "infeasible" and "epsilon is at most" in r.message
    b = r.bounds
    assert b.epsilon_exceeded and b.epsilon_upper < 5.0
    # E bounds every sampled 4-point grasp's epsilon
    for seed in range(10):
        W = wrenches(random_points(surface, 4, seed), np.zeros(3), 0.05)
        assert signed_epsilon(W) <= b.epsilon_upper + 1e-12


def test_a_hull_asked_again_is_the_one_built_for_the_same_points(monkeypatch):
    """_hull keeps its last answers by the points' bytes: the same points give the very
    hull built for them (qhull not run again), other points their own, and every value
    is that of a fresh build."""
    from dexqp.grasp import epsilon as ep

    rng = np.random.default_rng(9)
    sets = [rng.normal(size=(16, 6)) for _ in range(5)]
    builds = []
    build = ep._build_hull
    monkeypatch.setattr(ep, "_build_hull", lambda V: builds.append(1) or build(V))
    monkeypatch.setattr(ep, "_HULLS", type(ep._HULLS)())
    first = [ep.signed_epsilon(V[None]) for V in sets]
    again = [ep.signed_epsilon(V.copy()[None]) for V in sets]
    assert again == first and len(builds) == len(sets)
    for V, e in zip(sets, first):
        assert e == float((-build(V).equations[:, -1]).min())
        m = ep.epsilon_model(V[None])
        np.testing.assert_array_equal(m.normals, build(V).equations[:, :6])
    moved = sets[0].copy()
    moved[3, 2] += 1e-12  # one coordinate one ulp-scale apart: another input
    ep.signed_epsilon(moved[None])
    assert len(builds) == len(sets) + 1
    monkeypatch.setattr(ep, "HULL_MEMO_SIZE", 2)
    for V in sets:
        ep.signed_epsilon(-V[None])  # new points: the oldest answers make room
    assert len(ep._HULLS) == 2
