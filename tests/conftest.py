"""Shared fixtures: the analytic surfaces of the tests and the installed QP backends."""

from __future__ import annotations

import numpy as np
import pytest

from dexqp.geometry.analytic import CappedCylinder, Ellipsoid, InfiniteCylinder, Sphere
from dexqp.solvers import available_solvers

# backends that solve the step QPs (ECOS and SCS are conic solvers reached through
# qpsolvers' conversion: kept, with their own tolerances in test_backends)
BACKENDS = available_solvers()


def analytic_surfaces():
    rot = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1
    return {
        "sphere": Sphere(0.05, center=(0.01, -0.02, 0.005)),
        "ellipsoid": Ellipsoid([0.05, 0.035, 0.02], center=(0.0, 0.01, 0.0), rotation=rot),
        "infinite_cylinder": InfiniteCylinder(0.04, center=(0.0, 0.0, 0.01), axis=(1, 1, 0)),
        "cylinder": CappedCylinder(0.03, 0.1, center=(0.0, 0.0, 0.0), axis=(0, 0, 1)),
    }


@pytest.fixture(params=sorted(analytic_surfaces()))
def surface(request):
    return analytic_surfaces()[request.param]


def random_points(surface, m, seed=0):
    """m surface points from projections of random points around the surface."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(m, 3)) * surface.length_scale
    c = getattr(surface, "center", np.zeros(3))
    return [surface.locate(c + xi) for xi in x]
