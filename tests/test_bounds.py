"""The task's bounds: closed forms on a sphere, never below a plan's supports, infeasible."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from dexqp.errors import SolverFailure
from dexqp.geometry.analytic import CappedCylinder, Sphere
from dexqp.grasp.bounds import rotation_max_contributions, single_contact_bound
from dexqp.planning.planner import plan
from dexqp.planning.problem import ContactModel, GraspProblem, SiteSpec, Task

MU = 0.5


def test_sphere_single_contact_closed_form():
    """Sphere of radius R about c, rho = R: the best contact pushes sqrt(1 + mu^2) along each
    force axis (an edge along the axis) and mu along each moment axis (the tangential part
    of an edge at the equator of that axis, lever R, divided by rho = R)."""
    R = 0.05
    s = Sphere(R)
    exact = np.r_[[np.sqrt(1 + MU**2)] * 3, [MU] * 3] * np.ones((2, 1))
    exact = exact.reshape(-1)
    previous = None
    for count in (500, 4000, 20000):
        b = single_contact_bound(s, MU, [0, 0, 0], R, count=count)
        assert np.all(b.sampled <= exact + 1e-12)  # the sample never exceeds the sup
        assert np.all(b.best >= exact - 1e-12)  # the bound never falls below it
        np.testing.assert_allclose(b.sampled, exact, rtol=2e-2)
        if previous is not None:
            assert b.resolution.max() < previous  # the resolution term shrinks with N
        previous = b.resolution.max()
    np.testing.assert_allclose(b.best, exact, rtol=0.15)


def test_rotation_max_is_the_pyramid_with_an_aligned_edge():
    """c* equals the pyramid's contribution when an edge points along P_n g, and is never
    below it for any frame and k (random points and frames)."""
    rng = np.random.default_rng(0)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = rng.normal(size=(200, 3)) * 0.03
    t = np.cross(n, rng.normal(size=(200, 3)))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    from dexqp.grasp.contact import Contacts
    from dexqp.grasp.wrench_set import DIRECTIONS, site_supports

    cstar = rotation_max_contributions(p, n, MU, [0, 0, 0], 0.05, 0.01)
    for k in (3, 4, 8):
        W = Contacts(p, n, t, np.cross(n, t)).wrenches(MU, k, np.zeros(3), 0.05, 0.01)
        assert np.all(site_supports(W, DIRECTIONS).T <= cstar + 1e-12)
    W = Contacts(p, n, t, np.cross(n, t)).wrenches(MU, 720, np.zeros(3), 0.05, 0.01)
    np.testing.assert_allclose(site_supports(W, DIRECTIONS).T, cstar, atol=1e-4)


def test_capped_cylinder_force_along_axis_is_one():
    """A flat cap pushes exactly 1 along the axis (normal force 1); the side only mu."""
    s = CappedCylinder(0.03, 0.1)
    b = single_contact_bound(s, MU, [0, 0, 0], s.default_torque_scale(np.zeros(3)))
    np.testing.assert_allclose(b.best[[2, 8]], 1.0, atol=1e-12)


def test_mesh_bound_above_dense_sampling():
    """On an icosphere mesh the bound is above the contribution at every one of many
    located surface points (their actual frames and pyramids)."""
    trimesh = pytest.importorskip("trimesh")
    from dexqp.geometry.mesh import MeshSurface
    from dexqp.grasp.object_model import ObjectModel

    mesh = MeshSurface(trimesh.creation.icosphere(subdivisions=2, radius=0.04))
    c = mesh.default_center_of_mass()
    rho = mesh.default_torque_scale(c)
    b = single_contact_bound(mesh, MU, c, rho)
    C = ObjectModel.build(mesh, 20000, 3).contributions(MU, 4, c, rho)
    assert np.all(C.max(axis=0) <= b.best + 1e-12)
    assert np.all(b.resolution <= 0.05 * b.best)


def test_the_bound_is_computed_once_per_object_and_contact_model(tmp_path, monkeypatch):
    """In memory for the same (surface, contact model); for a mesh also on disk: a fresh
    process (an emptied memory) reads the same numbers back."""
    trimesh = pytest.importorskip("trimesh")
    import dexqp.grasp.bounds as B
    from dexqp.geometry.mesh import MeshSurface

    monkeypatch.setenv("DEXQP_CACHE_DIR", str(tmp_path))
    mesh = MeshSurface(trimesh.creation.box(extents=(0.04, 0.03, 0.02)))
    c = mesh.default_center_of_mass()
    rho = mesh.default_torque_scale(c)
    first = single_contact_bound(mesh, MU, c, rho)
    assert single_contact_bound(mesh, MU, c, rho) is first
    assert single_contact_bound(mesh, 2 * MU, c, rho) is not first  # another contact model
    assert len(list(tmp_path.glob("contact-bound-*.npz"))) == 2
    monkeypatch.setattr(B, "_MEMORY", type(B._MEMORY)())
    monkeypatch.setattr(B, "_single_contact_bound", lambda *a: pytest.fail("recomputed"))
    again = single_contact_bound(mesh, MU, c, rho)
    np.testing.assert_array_equal(again.best, first.best)
    assert (again.cells, again.method) == (first.cells, first.method)


def _sphere_problem(robustness, sites=2, **settings):
    s = Sphere(0.05)
    starts = [(0.05, 0, 0), (-0.05, 0, 0), (0, 0.05, 0), (0, -0.05, 0)][:sites]
    p = GraspProblem(
        surface=s,
        task=Task(robustness=robustness),
        contact=ContactModel(friction=MU),
        sites=tuple(SiteSpec(f"s{i}", x) for i, x in enumerate(starts)),
    )
    return p.with_settings(**settings) if settings else p


def test_infeasible_at_once():
    """Robustness 10 with 2 sites on a sphere: the bound (2 sqrt(1 + mu^2) on the force
    axes) is exceeded: "infeasible", no step, the message names the DOF."""
    r = plan(_sphere_problem(10.0))
    assert r.status == "infeasible" and r.iterations == 0 and not r.converged
    assert "the task must be relaxed: with 2 contacts Fx+ is at most" in r.message
    assert "asked 10" in r.message
    out = r.to_json()
    assert out["bounds"]["contacts"] == 2 and len(out["bounds"]["negative"]) == 6
    assert out["status"] == "infeasible" and out["converged"] is False
    assert r.metrics is not None  # the start sites are analysed
    json.dumps(out, allow_nan=False)


def test_cli_exit_one(tmp_path, capsys):
    from dexqp.io.cli import main

    task = tmp_path / "t.toml"
    task.write_text(
        '[object]\ntype = "sphere"\nradius = 0.05\n[task]\nrobustness = 10.0\n'
        '[[sites]]\nname = "a"\nstart = [0.05, 0, 0]\n'
        '[[sites]]\nname = "b"\nstart = [-0.05, 0, 0]\n'
    )
    assert main(["solve", str(task), "--json", str(tmp_path / "r.json")]) == 1
    assert "the task must be relaxed" in capsys.readouterr().out
    assert json.loads((tmp_path / "r.json").read_text())["status"] == "infeasible"
    assert main(["check", str(task)]) == 0
    assert "bound" in capsys.readouterr().out


def _random_mesh_problems():
    trimesh = pytest.importorskip("trimesh")
    from dexqp.geometry.mesh import MeshSurface

    rng = np.random.default_rng(7)
    meshes = [
        trimesh.creation.box(extents=(0.06, 0.04, 0.03)),
        trimesh.creation.capsule(height=0.05, radius=0.02),
        trimesh.creation.icosphere(subdivisions=2, radius=0.03),
    ]
    for m in meshes:
        surf = MeshSurface(m)
        for robustness in (0.5, 1.0):
            for n in (2, 3, 4):
                starts = surf.project(rng.normal(size=(n, 3)) * 0.05)
                yield GraspProblem(
                    surface=surf,
                    task=Task(robustness=robustness),
                    contact=ContactModel(friction=MU),
                    sites=tuple(SiteSpec(f"s{i}", x) for i, x in enumerate(starts)),
                )


def test_converged_plans_are_within_their_bounds():
    """No task any plan converges on is called infeasible: over the example tasks and
    seeded random tasks on trimesh.creation meshes at robustness 0.5 and 1.0, every
    converged plan's supports are below its bounds, and its bounds above its thresholds."""
    from pathlib import Path

    from dexqp.io.taskfile import load_task
    from dexqp.planning.state import PlanContext

    problems = []
    for f in sorted(Path(__file__).parents[1].glob("examples/tasks/*.toml")):
        p = load_task(f)
        if p.hand is None:
            problems.append(p)
    problems += list(_random_mesh_problems())
    converged = 0
    for p in problems:
        p = replace(p, settings=replace(p.settings, max_iterations=60))
        try:
            r = plan(p, analyse=False)
        except SolverFailure:  # a backend failure of the plan, not the bound's business
            continue
        assert r.bounds is not None
        if r.converged:
            converged += 1
            h = PlanContext.from_problem(p).supports(list(r.sites))
            assert np.all(h <= r.bounds.upper + 1e-9)
            assert not r.bounds.infeasible
    assert converged >= 3


def _fx_both_ways(t: float):
    """One free site on a sphere (R 5 cm, rho = R), a task of t [N] along Fx+ and Fx-."""
    return GraspProblem(
        surface=Sphere(0.05),
        task=Task(robustness=0.0, positive=(t, 0, 0, 0, 0, 0), negative=(t, 0, 0, 0, 0, 0)),
        contact=ContactModel(friction=MU, torque_scale=0.05, center_of_mass=(0, 0, 0)),
        sites=(SiteSpec("s0", (0.05, 0.0, 0.0)),),
    )


def test_joint_bound_of_one_contact_pushing_both_ways():
    """On a sphere one contact with normal n pushes at most c+ = -n_x + mu s along +x and
    c- = n_x + mu s along -x (s = |P_n x|): both positive only where their sum is 2 mu s
    <= 2 mu, else one of them alone, at most sqrt(1 + mu^2). So with mu = 0.5
    max (c+ + c-) = sqrt(1 + mu^2): with t = 0.8 each axis alone is within its bound
    (sqrt(1 + mu^2) = 1.118) but the weights (1/2, 1/2) give at most sqrt(1 + mu^2) / 1.6
    = 0.699 < 1: no placement meets both."""
    from dexqp.grasp.object_model import ObjectModel
    from dexqp.planning.bounds import joint_bound, task_bounds
    from dexqp.planning.starts import prepare

    p = _fx_both_ways(0.8)
    assert not task_bounds(p, prepare(p)).infeasible  # each axis alone: not excluded
    C = ObjectModel.build(p.surface, 2000, 0).contributions(MU, 4, p.center, p.rho)
    jb = joint_bound(p, C, np.zeros(12), 1)
    np.testing.assert_allclose(jb.weights[[0, 6]], 0.5, atol=1e-3)  # by symmetry (sampled)
    # with weights (w, 1 - w) the largest w c+ / t + (1 - w) c- / t is max(w, 1 - w) times
    # sqrt(1 + mu^2) / t (one of them alone; both positive gives 2 mu s <= 1 < 1.118)
    exact = jb.weights[[0, 6]].max() * np.sqrt(1 + MU**2) / 0.8
    assert exact <= jb.bound <= 1.1 * exact and exact * (1 - 1e-3) <= jb.reached <= exact
    assert jb.certified and jb.needed == pytest.approx(1.0, abs=1e-4)
    feasible = joint_bound(_fx_both_ways(0.5), C, np.zeros(12), 1)
    assert not feasible.certified  # 2 mu s = 1 at the equator: t = 0.5 is met there


def test_joint_bound_ends_a_guided_plan():
    """The guided plan of the task above stops as "infeasible" with the joint bound in
    its message and its bounds; a task of 0.45 is met (at the equator c+ = c- = mu; one
    site is never in force closure, so closure is not asked)."""
    r = plan(_fx_both_ways(0.8))
    assert r.status == "infeasible" and r.iterations == 0
    assert "no placement meets every axis at once" in r.message
    joint = r.to_json()["bounds"]["joint"]
    assert joint["certified"] and joint["bound"] < joint["needed"]
    assert joint["weights"]["Fx+"] == pytest.approx(0.5, abs=1e-3)
    met = plan(_fx_both_ways(0.45).with_settings(require_force_closure=False))
    assert met.converged and met.bounds.joint is None
