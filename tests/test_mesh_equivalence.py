"""A finely tessellated sphere plans like the analytic sphere from the same start."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dexqp.geometry.analytic import Sphere
from dexqp.geometry.mesh import MeshSurface
from dexqp.planning.planner import plan
from dexqp.planning.problem import ContactModel, GraspProblem, SiteSpec, Task

R = 0.04


def on_sphere(az, el):
    az, el = np.radians(az), np.radians(el)
    return R * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


@pytest.fixture(scope="module")
def mesh():
    return MeshSurface(trimesh.creation.icosphere(subdivisions=5, radius=R))


CASES = {
    "four free sites": (
        [on_sphere(0, 30), on_sphere(60, -30), on_sphere(120, 30), on_sphere(180, -30)],
        [False] * 4,
        1.4,
    ),
    "fixed and migrating": (
        [on_sphere(0, 0), on_sphere(100, 20), on_sphere(200, -35)],
        [True, False, False],
        0.8,
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_mesh_and_analytic_sphere_agree(mesh, case):
    starts, fixed, robustness = CASES[case]
    results = []
    for surface in (Sphere(R), mesh):
        # c and rho given, so that both use the same normalisation; no passive hold,
        # which may raise the targets (the closure phase) differently on the two
        problem = GraspProblem(
            surface,
            Task(robustness, hold=0.0),
            ContactModel(0.5, 4, torque_scale=R, center_of_mass=(0, 0, 0)),
            tuple(SiteSpec(f"s{i}", tuple(x), f) for i, (x, f) in enumerate(zip(starts, fixed))),
        )
        # the same migration from the same starts: the local planner alone
        results.append(plan(problem.with_settings(guidance="off")))
    a, m = results
    assert a.converged and m.converged, (a.message, m.message)
    moved = np.max(np.linalg.norm(a.positions() - np.array(starts), axis=1))
    assert moved > 1e-3  # the sites migrated
    assert np.max(np.linalg.norm(a.positions() - m.positions(), axis=1)) < 1e-3
    for p in m.positions():
        assert mesh.distance(p[None])[0] < 1e-6
