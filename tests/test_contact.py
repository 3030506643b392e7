"""Friction pyramid, primitive wrenches and their derivatives."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_points

from dexqp.errors import InputError
from dexqp.grasp.contact import (
    Contacts,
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


# ----------------------------------------------------------------------------- Contacts


def _frames_of(normals):
    """Tangents t1 = a x n / |a x n| (a = e_z, or e_x near the poles), t2 = n x t1."""
    n = np.asarray(normals, dtype=float)
    a = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t1 = np.cross(a, n)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return n, t1, np.cross(n, t1)


def test_contacts_reject_bad_shapes_and_non_finite_entries():
    P = np.array([[0.0, 0, 1], [0, 0, -1]])
    N, T1, T2 = _frames_of(P)
    cases = [
        (P[:1], N, T1, T2),  # different numbers of sites
        (P[:, :2], N[:, :2], T1[:, :2], T2[:, :2]),  # not 3-vectors
        (np.zeros((0, 3)),) * 4,  # no site
        (P.ravel(), N, T1, T2),  # flat array
    ]
    for args in cases:
        with pytest.raises(InputError, match="sites"):
            Contacts(*args)
    bad = P.copy()
    bad[1, 2] = np.nan
    with pytest.raises(InputError, match="finite"):
        Contacts(bad, N, T1, T2)
    with pytest.raises(InputError, match="finite"):
        Contacts(P, N, T1 + np.inf, T2)
    d = np.zeros((2, 3, 2))
    with pytest.raises(InputError, match="derivative"):
        Contacts(P, N, T1, T2, dp=d)  # only some derivative frames
    with pytest.raises(InputError, match="derivative"):
        Contacts(P, N, T1, T2, d, d, d, np.zeros((2, 2, 3)))
    inf = d.copy()
    inf[0, 0, 0] = np.inf
    with pytest.raises(InputError, match="finite derivative"):
        Contacts(P, N, T1, T2, d, inf, d, d)
    with pytest.raises(InputError, match="at least one"):
        Contacts.from_points([])
    with pytest.raises(InputError, match="derivative"):
        Contacts(P, N, T1, T2).wrench_derivatives(0.5, 4, np.zeros(3), 1.0)


def test_contacts_single_site_and_read_only_views():
    p, n = np.array([0.0, 0.0, 0.1]), np.array([0.0, 0.0, 1.0])
    c = Contacts(p, n, [1.0, 0, 0], [0, 1.0, 0])
    assert c.positions.shape == (1, 3) and len(c) == c.n == 1 and not c.has_derivatives
    with pytest.raises(ValueError):
        c.positions[0, 0] = 1.0
    assert p.flags.writeable  # the caller's array keeps its flags
    np.testing.assert_array_equal(c.frames[0], [[0, 1, 0], [0, 0, 1], [-1, 0, 0]])
    assert c.orthonormality_error() == 0.0
    assert Contacts(p, n, [2.0, 0, 0], [0, 1.0, 0]).orthonormality_error() == pytest.approx(3.0)


def test_contacts_from_points_round_trip(surface):
    pts = random_points(surface, 6, seed=2)
    c = Contacts.from_points(pts)
    assert c.n == 6 and c.has_derivatives
    fields = {
        "positions": "position",
        "normals": "normal",
        "t1": "t1",
        "t2": "t2",
        "dp": "dp",
        "dn": "dn",
        "dt1": "dt1",
        "dt2": "dt2",
    }
    for mine, theirs in fields.items():
        for i, q in enumerate(pts):
            np.testing.assert_array_equal(getattr(c, mine)[i], getattr(q, theirs))
    arrays = {theirs: getattr(c, mine) for mine, theirs in fields.items()}
    again = Contacts.from_arrays(arrays)
    for mine in fields:
        np.testing.assert_array_equal(getattr(again, mine), getattr(c, mine))
    bare = Contacts.from_points(pts, derivatives=False)
    assert not bare.has_derivatives
    np.testing.assert_array_equal(bare.t2, c.t2)


@pytest.mark.parametrize("gamma", [None, 0.004])
def test_contacts_wrenches_equal_the_array_functions(surface, gamma):
    mu, k, rho = 0.4, 6, 0.06
    center = np.array([0.002, -0.001, 0.003])
    pts = random_points(surface, 5, seed=9)
    c = Contacts.from_points(pts)
    arrays = (c.positions, c.normals, c.t1, c.t2)
    W = primitive_wrenches(*arrays, mu, k, center, rho)
    dW = primitive_wrench_derivatives(*arrays, c.dp, c.dn, c.dt1, c.dt2, mu, k, center, rho)
    if gamma is None:
        np.testing.assert_array_equal(c.wrenches(mu, k, center, rho), W)
        np.testing.assert_array_equal(c.wrench_derivatives(mu, k, center, rho), dW)
        np.testing.assert_array_equal(c.edges(mu, k), pyramid_edges(*arrays[1:], mu, k))
        return
    # soft fingers: every hard wrench twice, with +-gamma n / rho added to the moment
    Ws = c.wrenches(mu, k, center, rho, gamma)
    dWs = c.wrench_derivatives(mu, k, center, rho, gamma)
    assert Ws.shape == (5, 2 * k, 6) and dWs.shape == (5, 2 * k, 6, 2)
    for s, sl in ((1.0, slice(0, None, 2)), (-1.0, slice(1, None, 2))):
        np.testing.assert_array_equal(Ws[:, sl, :3], W[..., :3])
        np.testing.assert_allclose(
            Ws[:, sl, 3:], W[..., 3:] + s * gamma * c.normals[:, None, :] / rho, atol=1e-15
        )
        np.testing.assert_allclose(
            dWs[:, sl, 3:], dW[:, :, 3:] + s * gamma * c.dn[:, None] / rho, atol=1e-12
        )
    # and wrenches_at on the SurfacePoints is the same computation
    Wa, dWa = wrenches_at(pts, mu, k, center, rho, True, gamma)
    np.testing.assert_array_equal(Wa, Ws)
    np.testing.assert_array_equal(dWa, dWs)


def test_grasp_matrix_of_an_antipodal_pair_on_a_sphere():
    """Sites p_1,2 = c +- R e_x with torque scale rho: G_i = [I ; [p_i - c]x / rho], so
    G = [[I, I], [R/rho [e_x]x, -R/rho [e_x]x]]; G G^T = diag(2, 2, 2, 0, 2 s^2, 2 s^2)
    with s = R / rho, and the soft columns add (0, n_i) = (0, +-e_x)."""
    R, rho, c = 0.05, 0.1, np.array([0.01, -0.02, 0.03])
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    N, T1, T2 = _frames_of(n)
    contacts = Contacts(c + R * n, N, T1, T2)
    ex = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)  # [e_x]x
    s = R / rho
    expected = np.block([[np.eye(3), np.eye(3)], [s * ex, -s * ex]])
    G = contacts.grasp_matrix(c, rho)
    np.testing.assert_allclose(G, expected, atol=1e-15)
    np.testing.assert_allclose(G @ G.T, np.diag([2, 2, 2, 0, 2 * s**2, 2 * s**2]), atol=1e-14)
    Gs = contacts.grasp_matrix(c, rho, soft=True)  # (6, 8): columns f_1, m_1, f_2, m_2
    assert Gs.shape == (6, 8)
    np.testing.assert_allclose(Gs[:, [0, 1, 2, 4, 5, 6]], expected, atol=1e-15)
    np.testing.assert_allclose(Gs[:, 3], [0, 0, 0, 1, 0, 0])
    np.testing.assert_allclose(Gs[:, 7], [0, 0, 0, -1, 0, 0])
    # the squeeze f_1 = -f_2 = -e_x (both pressing inward) is internal: G x = 0
    np.testing.assert_allclose(G @ np.r_[-1.0, 0, 0, 1.0, 0, 0], 0.0, atol=1e-15)
