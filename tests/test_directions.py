"""The task's direction sets (issue 10): the sphere set, the ellipsoid thresholds, the
extra rows' slopes against finite differences, a grasp the axes accept and the sphere
rejects, the bounds of extra directions and the result JSON's keys."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from conftest import random_points

from dexqp.errors import InputError
from dexqp.geometry.analytic import Ellipsoid, Sphere
from dexqp.grasp.bounds import single_contact_bound
from dexqp.grasp.contact import Contacts
from dexqp.grasp.metrics import force_closure
from dexqp.grasp.object_model import ObjectModel
from dexqp.grasp.wrench_set import DIRECTIONS, direction_names, sphere_directions, support
from dexqp.io.taskfile import problem_from_table
from dexqp.planning.planner import plan
from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task
from dexqp.planning.state import PlanContext, evaluate
from dexqp.planning.terms import StepPoint, TaskDeficiency

MU, K, RHO = 0.5, 4, 0.05


# -- the sets ---------------------------------------------------------------------------------
def test_sphere_set_count_unit_symmetric():
    D = sphere_directions()
    assert D.shape == (72, 6)
    np.testing.assert_array_equal(D[:12], DIRECTIONS)
    np.testing.assert_allclose(np.linalg.norm(D, axis=1), 1.0, rtol=0, atol=1e-15)
    # symmetric: -d is in the set, and the 72 are distinct
    for d in D:
        assert np.sum(np.all(np.isclose(D, -d, atol=1e-15), axis=1)) == 1
    assert np.unique(np.round(D, 12), axis=0).shape[0] == 72
    # the 60 beyond the axes have exactly two components +-1/sqrt(2)
    extra = D[12:]
    assert np.all(np.sum(extra != 0, axis=1) == 2)
    np.testing.assert_allclose(np.abs(extra[extra != 0]), 1 / np.sqrt(2), rtol=1e-15)
    names = direction_names(D)
    assert names[:12] == direction_names() and names[12] == "Fx+Fy+" and len(set(names)) == 72


def test_sphere_set_covers_every_direction_within_its_angle():
    """No unit vector is farther than arccos(1 / sqrt(3)) from the set (its docstring);
    the diagonal ones / sqrt(6) attains it."""
    D = sphere_directions()
    u = np.random.default_rng(0).normal(size=(20000, 6))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    assert (u @ D.T).max(axis=1).min() >= 1 / np.sqrt(3) - 1e-12
    assert (D @ (np.ones(6) / np.sqrt(6))).max() == pytest.approx(1 / np.sqrt(3), rel=1e-12)


def test_task_thresholds_of_the_sets_and_the_ellipsoid():
    A = np.random.default_rng(1).normal(size=(6, 6))
    A = A @ A.T * 0.1
    t = Task(0.3, directions="sphere", direction_robustness=0.2, ellipsoid=A.tolist())
    U = sphere_directions()
    ell = np.sqrt(np.einsum("md,de,me->m", U, A, U))
    expect = np.maximum(np.r_[np.full(12, 0.3), np.full(60, 0.2)], ell)
    np.testing.assert_allclose(t.thresholds, expect, rtol=1e-13)
    np.testing.assert_allclose(t.t_plus, np.maximum(0.3, np.sqrt(np.diag(A))), rtol=1e-13)
    assert t.weights.shape == (72,)
    # the default keeps the twelve and their values
    np.testing.assert_array_equal(Task(0.5).thresholds, np.full(12, 0.5))
    np.testing.assert_array_equal(Task(0.7, directions="sphere").thresholds, np.full(72, 0.7))


@pytest.mark.parametrize(
    "task, key",
    [
        ({"directions": "cube"}, "task.directions"),
        ({"direction_robustness": -1.0}, "task.direction_robustness"),
        ({"ellipsoid": [[1.0] * 6] * 5}, "task.ellipsoid"),
        ({"ellipsoid": (np.eye(6) + np.triu(np.ones((6, 6)), 1)).tolist()}, "task.ellipsoid"),
        ({"ellipsoid": (-np.eye(6)).tolist()}, "task.ellipsoid"),
        ({"direction_weight": "x"}, "task.direction_weight"),
    ],
)
def test_bad_direction_keys(tmp_path, task, key):
    data = {
        "object": {"type": "sphere", "radius": 0.05},
        "task": task,
        "sites": [{"name": "a", "start": [0.05, 0, 0]}],
    }
    with pytest.raises(InputError) as err:
        problem_from_table(data, tmp_path)
    assert err.value.key.startswith(key)


# -- the step QP's rows ---------------------------------------------------------------------
def state_on(surface, pts, task, free=None, center=(0.0, 0.0, 0.0), rho=RHO):
    free = np.ones(len(pts), bool) if free is None else np.asarray(free, bool)
    problem = GraspProblem(
        surface,
        task,
        ContactModel(MU, K, torque_scale=rho, center_of_mass=tuple(center)),
        tuple(SiteSpec(f"s{i}", p.position, not f) for i, (p, f) in enumerate(zip(pts, free))),
        PlannerSettings(),
    )
    ctx = PlanContext.from_problem(problem)
    return evaluate(ctx, pts, None, ctx.thresholds, 0.01, "start")


def check_slopes(state, rho):
    point = StepPoint.at(state)
    ctx = point.context
    _, slope = point.support_model
    assert slope.shape == (72, 2 * point.layout.n_free)
    assert np.abs(slope[12:]).max() > 0  # the extra rows do move
    rng = np.random.default_rng(3)
    eps = 1e-7
    for _ in range(4):
        y = rng.normal(size=point.layout.n_free * 2)
        ds = (rho * y).reshape(-1, 2)
        hp = ctx.supports(ctx.move(state.sites, eps * ds))
        hm = ctx.supports(ctx.move(state.sites, -eps * ds))
        assert hp.shape == (72,)
        np.testing.assert_allclose((hp - hm) / (2 * eps), slope @ y, rtol=1e-5, atol=1e-7)
    # the rows of TaskDeficiency are these slopes, one per direction
    c = TaskDeficiency(ctx.weights, 1e-4).contribute(point)
    lay = point.layout
    assert c.G.shape == (72, lay.nx) and lay.sigma.stop - lay.sigma.start == 72
    np.testing.assert_array_equal(
        -c.G[:, lay.y][~point.plateau_model[0]], slope[~point.plateau_model[0]]
    )


def test_extra_rows_slopes_against_finite_differences_on_an_ellipsoid():
    surface = Ellipsoid((0.05, 0.04, 0.03))
    pts = random_points(surface, 4, 7)
    check_slopes(state_on(surface, pts, Task(0.5, directions="sphere"), [1, 1, 1, 0]), RHO)


def test_extra_rows_slopes_against_finite_differences_on_a_mesh():
    trimesh = pytest.importorskip("trimesh")
    from dexqp.geometry.mesh import MeshSurface

    mesh = MeshSurface(trimesh.creation.icosphere(subdivisions=3, radius=0.04))
    rng = np.random.default_rng(2)  # face interiors: a move across an edge has no derivative
    faces = rng.choice(len(mesh.faces), 4, replace=False)
    pts = [mesh.point_at(int(f), rng.dirichlet([4.0, 4.0, 4.0])) for f in faces]
    c = mesh.default_center_of_mass()
    rho = mesh.default_torque_scale(c)
    check_slopes(state_on(mesh, pts, Task(0.5, directions="sphere"), center=c, rho=rho), rho)


# -- the axes accept, the sphere rejects ------------------------------------------------------
def axes_only_grasp():
    """Four points on a sphere (seeded search) in force closure whose smallest axis support
    exceeds its smallest support over the sphere set by at least 20 %: (points, t) with
    t between the two."""
    surface = Sphere(0.05)
    for seed in range(400):
        pts = random_points(surface, 4, seed)
        W = Contacts.from_points(pts, derivatives=False).wrenches(MU, K, np.zeros(3), RHO)
        h = support(W, sphere_directions())
        axes, worst = h[:12].min(), h[12:].min()
        if axes > 0.3 and worst < 0.8 * axes and force_closure(W, distance=False).force_closure:
            return surface, pts, 0.9 * axes
    raise AssertionError("no grasp weak between the axes among 400 seeded sets")


def test_a_grasp_weak_between_the_axes_converges_under_axes_only():
    surface, pts, t = axes_only_grasp()
    # three sites fixed, the fourth free in a tiny trust region for two steps: the plan
    # judges the grasp and cannot move it far
    specs = tuple(SiteSpec(f"s{i}", p.position, i > 0) for i, p in enumerate(pts))
    model = ContactModel(MU, K, torque_scale=RHO, center_of_mass=(0.0, 0.0, 0.0))
    settings = PlannerSettings(
        guidance="off", max_iterations=2, trust_region=1e-5, trust_region_min=1e-6
    )
    # (no passive hold: the grasp's weakness between the axes is the point)
    axes = plan(GraspProblem(surface, Task(t, hold=0.0), model, specs, settings))
    sphere = plan(
        GraspProblem(surface, Task(t, directions="sphere", hold=0.0), model, specs, settings)
    )
    assert axes.converged and np.all(axes.deficiency == 0.0)
    assert not sphere.converged
    assert sphere.direction_deficiency.max() > 0.05 * t
    np.testing.assert_allclose(sphere.deficiency, axes.deficiency, atol=1e-12)
    worst = sphere.worst_direction()
    assert worst["deficiency"] == pytest.approx(sphere.direction_deficiency.max())
    assert any("+" in n[3:] or "-" in n[3:] for n in sphere.deficient())
    # evaluate() says the same
    for task, met in ((Task(t), True), (Task(t, directions="sphere"), False)):
        assert state_on(surface, pts, task).thresholds_met is met


def test_the_sphere_task_plans_to_a_grasp_meeting_every_direction():
    """From free starts the planner meets all 72 thresholds (the rows steer it)."""
    surface = Sphere(0.05)
    pts = random_points(surface, 4, 11)
    specs = tuple(SiteSpec(f"s{i}", p.position) for i, p in enumerate(pts))
    model = ContactModel(MU, K, torque_scale=RHO, center_of_mass=(0.0, 0.0, 0.0))
    task = Task(0.5, directions="sphere")
    r = plan(GraspProblem(surface, task, model, specs, PlannerSettings(guidance="off")))
    assert r.converged, r.message
    W = Contacts.from_points(list(r.sites), derivatives=False).wrenches(MU, K, np.zeros(3), RHO)
    assert support(W, sphere_directions()).min() >= 0.5 - 1e-6


# -- bounds -----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["sphere", "mesh"])
def test_bounds_of_extra_directions_are_upper_bounds(kind):
    D = sphere_directions()[12:]
    if kind == "sphere":
        surface, c, rho = Sphere(0.04), np.zeros(3), 0.04
    else:
        trimesh = pytest.importorskip("trimesh")
        from dexqp.geometry.mesh import MeshSurface

        surface = MeshSurface(trimesh.creation.box(extents=(0.05, 0.04, 0.03)))
        c = surface.default_center_of_mass()
        rho = surface.default_torque_scale(c)
    b = single_contact_bound(surface, MU, c, rho, directions=D, count=5000)
    C = ObjectModel.build(surface, 20000, 3).contributions(MU, K, c, rho, directions=D)
    assert b.best.shape == (60,)
    assert np.all(C.max(axis=0) <= b.best + 1e-12)
    assert np.all(b.sampled <= b.best)
    # the axes' bound is unchanged by the general-direction formula
    axes = single_contact_bound(surface, MU, c, rho, count=5000)
    gen = single_contact_bound(surface, MU, c, rho, count=5000, directions=DIRECTIONS + 0.0)
    np.testing.assert_allclose(gen.best, axes.best, rtol=1e-12)


def test_an_extra_threshold_above_its_bound_is_infeasible():
    surface = Sphere(0.04)
    pts = random_points(surface, 3, 1)
    specs = tuple(SiteSpec(f"s{i}", p.position) for i, p in enumerate(pts))
    model = ContactModel(MU, K, torque_scale=0.04, center_of_mass=(0.0, 0.0, 0.0))
    task = Task(0.1, directions="sphere", direction_robustness=50.0)
    r = plan(GraspProblem(surface, task, model, specs, PlannerSettings(guidance="off")))
    assert r.status == "infeasible"
    assert set(r.bounds.to_json()["exceeded"]) == set(direction_names(sphere_directions()[12:]))


# -- the result JSON ------------------------------------------------------------------------
def test_result_json_keys():
    surface = Sphere(0.05)
    pts = random_points(surface, 4, 11)
    specs = tuple(SiteSpec(f"s{i}", p.position) for i, p in enumerate(pts))
    model = ContactModel(MU, K, torque_scale=RHO, center_of_mass=(0.0, 0.0, 0.0))
    settings = PlannerSettings(guidance="off")
    out = plan(GraspProblem(surface, Task(0.5), model, specs, settings)).to_json()
    assert out["task"]["directions"] == "axes" and out["task"]["direction_count"] == 12
    assert out["task"]["direction_thresholds"] == [] and out["task"]["ellipsoid"] is None
    assert out["direction_deficiency"] == [] and out["worst_direction"] is None
    assert out["direction_support"] == []
    assert "directions" not in out["bounds"]
    A = np.diag([0.25] * 3 + [0.09] * 3)
    task = Task(0.5, directions="sphere", direction_robustness=0.4, ellipsoid=A.tolist())
    r = plan(GraspProblem(surface, task, model, specs, settings))
    out = json.loads(json.dumps(r.to_json(), allow_nan=False))
    assert out["task"]["directions"] == "sphere" and out["task"]["direction_count"] == 72
    np.testing.assert_allclose(out["task"]["direction_thresholds"], task.extra_thresholds)
    assert out["task"]["ellipsoid"] == A.tolist()
    assert len(out["direction_deficiency"]) == 60 and len(out["deficiency"]["positive"]) == 6
    assert set(out["worst_direction"]) == {
        "name",
        "direction",
        "threshold",
        "support",
        "deficiency",
    }
    h = np.asarray(out["direction_support"])
    W = Contacts.from_points(list(r.sites), derivatives=False).wrenches(MU, K, np.zeros(3), RHO)
    np.testing.assert_allclose(h, support(W, sphere_directions()[12:]), rtol=1e-12)
    j = int(np.argmin(h - task.extra_thresholds))
    assert out["worst_direction"]["support"] == h[j]
    assert len(out["bounds"]["directions"]["upper"]) == 60
    assert set(itertools.chain(out["deficient"])) <= set(direction_names(sphere_directions()))
