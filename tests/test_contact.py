"""Friction pyramid, primitive wrenches and their derivatives."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_points

from dexqp.errors import InputError
from dexqp.grasp.contact import (
    primitive_wrench_derivatives,
    primitive_wrenches,
    pyramid_edges,
    wrenches_at,
)


@pytest.mark.parametrize("k", [3, 4, 8, 16])
@pytest.mark.parametrize("mu", [0.2, 0.5, 1.3])
def test_edges_have_unit_normal_part_and_tangential_norm_mu(k, mu):
    rng = np.random.default_rng(k)
    n = rng.normal(size=(5, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t1 = np.cross(n, rng.normal(size=(5, 3)))
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    F = pyramid_edges(n, t1, t2, mu, k)  # (5, k, 3)
    normal_part = np.einsum("nkd,nd->nk", F, -n)
    np.testing.assert_allclose(normal_part, 1.0)
    tang = F + n[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(tang, axis=2), mu)
    # the edges are evenly spread: their tangential parts sum to zero
    np.testing.assert_allclose(tang.sum(axis=1), 0.0, atol=1e-12)


def test_wrench_hand_computed():
    """Site on top of a cylinder of radius R: p = (0, R, z), n = +y, t1 = -x, t2 = +z."""
    R, z, mu = 0.05, 0.02, 0.5
    W = primitive_wrenches(
        [[0, R, z]], [[0, 1.0, 0]], [[-1.0, 0, 0]], [[0, 0, 1.0]], mu, 4, [0, 0, 0], R
    )[0]
    # edge 0: f = -n + mu t1 = (-0.5, -1, 0); m = p x f / R
    f0 = np.array([-0.5, -1.0, 0.0])
    m0 = np.cross([0, R, z], f0) / R
    np.testing.assert_allclose(W[0], np.r_[f0, m0], atol=1e-15)
    np.testing.assert_allclose(m0, [z / R, -0.5 * z / R, 0.5 * 1.0], atol=1e-15)
    # edge 1: f = -n + mu t2 = (0, -1, 0.5)
    np.testing.assert_allclose(W[1, :3], [0, -1.0, 0.5], atol=1e-15)


def test_wrench_derivatives_match_finite_differences(surface):
    mu, k, rho = 0.6, 5, 0.07
    c = np.array([0.003, -0.002, 0.001])
    h = 1e-6 * surface.length_scale
    pts = random_points(surface, 12, seed=5)
    W, dW = wrenches_at(pts, mu, k, c, rho)
    for i, sp in enumerate(pts):
        for a in range(2):
            e = np.zeros(2)
            e[a] = h
            f, b = surface.move(sp, e), surface.move(sp, -e)
            if f.patch != sp.patch or b.patch != sp.patch:
                continue
            Wf, _ = wrenches_at([f], mu, k, c, rho, derivatives=False)
            Wb, _ = wrenches_at([b], mu, k, c, rho, derivatives=False)
            fd = (Wf[0] - Wb[0]) / (2 * h)
            np.testing.assert_allclose(
                fd,
                dW[i, :, :, a],
                atol=5e-5 / surface.length_scale,
                err_msg=f"{surface.kind} site {i} coordinate {a}",
            )


def test_wrench_derivatives_on_a_mesh_match_finite_differences():
    """The same check on a curved, non-umbilic mesh (an icosphere stretched to an
    ellipsoid), within face interiors."""
    import trimesh

    from dexqp.geometry.mesh import MeshSurface

    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    mesh = MeshSurface(trimesh.Trimesh(m.vertices * [0.05, 0.035, 0.025], m.faces))
    mu, k, rho, c = 0.6, 5, 0.07, np.zeros(3)
    h = 1e-7
    checked = 0
    faces = np.random.default_rng(8).choice(len(mesh.faces), 20, replace=False)
    for sp in (mesh.point_at(f, [0.3, 0.3, 0.4]) for f in faces):  # face interiors
        W, dW = wrenches_at([sp], mu, k, c, rho)
        for a in range(2):
            e = np.zeros(2)
            e[a] = h
            f, b = mesh.move(sp, e), mesh.move(sp, -e)
            if f.patch[0] != sp.patch[0] or b.patch[0] != sp.patch[0]:
                continue  # the step crossed an edge: one-sided derivatives differ
            Wf, _ = wrenches_at([f], mu, k, c, rho, derivatives=False)
            Wb, _ = wrenches_at([b], mu, k, c, rho, derivatives=False)
            np.testing.assert_allclose((Wf - Wb) / (2 * h), dW[..., a], atol=1e-4)
            checked += 1
    assert checked == 40


def test_derivative_function_formula_direct():
    """d w for a pure translation (dn = dt = 0) is [0 ; dp x f / rho]."""
    n, t1, t2 = np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]])
    dp = np.zeros((1, 3, 2))
    dp[0, :, 0] = t1[0]
    dp[0, :, 1] = t2[0]
    zero = np.zeros((1, 3, 2))
    dW = primitive_wrench_derivatives(
        [[0, 0, 0.1]], n, t1, t2, dp, zero, zero, zero, 0.5, 4, np.zeros(3), 0.2
    )
    F = pyramid_edges(n, t1, t2, 0.5, 4)[0]
    for j in range(4):
        np.testing.assert_allclose(dW[0, j, :3, :], 0.0)
        np.testing.assert_allclose(dW[0, j, 3:, 0], np.cross(t1[0], F[j]) / 0.2)
        np.testing.assert_allclose(dW[0, j, 3:, 1], np.cross(t2[0], F[j]) / 0.2)


@pytest.mark.parametrize(
    "mu,k,rho",
    [(0.0, 4, 1.0), (-1.0, 4, 1.0), (0.5, 2, 1.0), (0.5, 4, 0.0), (float("nan"), 4, 1.0)],
)
def test_bad_model(mu, k, rho):
    with pytest.raises(InputError):
        primitive_wrenches(
            [[0, 0, 1.0]], [[0, 0, 1.0]], [[1.0, 0, 0]], [[0, 1.0, 0]], mu, k, np.zeros(3), rho
        )
