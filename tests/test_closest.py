"""Tests of dexqp.geometry.closest (the mesh closest-point query and the outside bound)
and of the cutoff of dexqp.hand.clearance.signed_distance, against independent
brute-force computations over every triangle."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dexqp.geometry.closest import bound_directions
from dexqp.geometry.mesh import MeshSurface
from dexqp.hand.clearance import signed_distance


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXQP_CACHE_DIR", str(tmp_path / "cache"))


def _bumpy_mesh() -> MeshSurface:
    """A closed, non-convex star-shaped solid (3 cm ball with 30 % bumps and dents)."""
    tm = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v = tm.vertices
    bump = 1.0 + 0.3 * np.sin(3.0 * v[:, 0]) * np.cos(4.0 * v[:, 1]) + 0.1 * v[:, 2] ** 3
    tm.vertices = 0.03 * v * bump[:, None] + np.array([0.01, -0.005, 0.02])
    return MeshSurface(tm)


def _segment_distance(x, p0, p1):
    """(m, F) distances of points x (m, 3) to segments p0-p1 (F, 3)."""
    e = p1 - p0
    t = np.einsum("mfx,fx->mf", x[:, None] - p0[None], e) / np.einsum("fx,fx->f", e, e)
    t = np.clip(t, 0.0, 1.0)
    foot = p0[None] + t[..., None] * e[None]
    return np.linalg.norm(x[:, None] - foot, axis=2)


def _brute_distance(V, F, x):
    """(m, F) exact point-triangle distances by another route than the module's: the
    plane's foot counts when the three edge cross products agree with the face normal,
    else the nearest of the three segments."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    h = np.einsum("mfx,fx->mf", x[:, None] - a[None], n)
    foot = x[:, None] - h[..., None] * n[None]
    inside = np.ones(h.shape, bool)
    for p, q in ((a, b), (b, c), (c, a)):
        side = np.einsum("mfx,fx->mf", np.cross(q - p, foot - p[None]), n)
        inside &= side >= 0.0
    edges = np.minimum.reduce(
        [_segment_distance(x, a, b), _segment_distance(x, b, c), _segment_distance(x, c, a)]
    )
    return np.where(inside, np.abs(h), edges)


def _winding_number(V, F, x):
    """(m,) generalised winding numbers (1 inside a closed outward mesh, 0 outside): the
    solid angles of the triangles seen from x over 4 pi (Van Oosterom and Strackee)."""
    a = V[F[:, 0]][None] - x[:, None]
    b = V[F[:, 1]][None] - x[:, None]
    c = V[F[:, 2]][None] - x[:, None]
    la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
    num = np.einsum("mfx,mfx->mf", a, np.cross(b, c))
    den = (
        la * lb * lc
        + np.einsum("mfx,mfx->mf", a, b) * lc
        + np.einsum("mfx,mfx->mf", b, c) * la
        + np.einsum("mfx,mfx->mf", c, a) * lb
    )
    return (2.0 * np.arctan2(num, den)).sum(axis=1) / (4.0 * np.pi)


def _points(m: MeshSurface, rng) -> np.ndarray:
    """Points just off the surface (both sides), inside, far away, and on vertices,
    edge midpoints and face centroids (ties between faces)."""
    V, F = m.vertices, m.faces
    centre = V.mean(axis=0)
    sample = m.sample(60, seed=3)
    near = sample.position + rng.normal(scale=0.004, size=(60, 1)) * sample.normal
    inside = centre + rng.normal(scale=0.008, size=(40, 3))
    direction = rng.normal(size=(40, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    far = centre + rng.uniform(0.05, 0.5, size=(40, 1)) * direction
    on = np.vstack([V[:20], 0.5 * (V[F[:20, 0]] + V[F[:20, 1]]), V[F[:20]].mean(axis=1)])
    return np.vstack([near, inside, far, on, rng.uniform(-0.06, 0.08, size=(100, 3))])


def test_closest_matches_brute_force_over_every_triangle():
    m = _bumpy_mesh()
    x = _points(m, np.random.default_rng(0))
    q, face, bary = m.closest(x)
    brute = _brute_distance(m.vertices, m.faces, x)
    dist = np.linalg.norm(x - q, axis=1)
    np.testing.assert_allclose(dist, brute.min(axis=1), rtol=0, atol=1e-12)
    # the answer lies on the face it names, at its barycentric coordinates
    assert np.all(bary >= 0.0) and np.allclose(bary.sum(axis=1), 1.0)
    tri = m.vertices[m.faces[face]]
    np.testing.assert_allclose(np.einsum("mk,mkx->mx", bary, tri), q, atol=1e-15)
    np.testing.assert_allclose(brute[np.arange(len(x)), face], dist, atol=1e-12)


def test_signed_distance_sign_is_inside_outside_by_winding_number():
    m = _bumpy_mesh()
    x = _points(m, np.random.default_rng(1))
    d, grad = signed_distance(m, x)
    brute = _brute_distance(m.vertices, m.faces, x).min(axis=1)
    np.testing.assert_allclose(np.abs(d), brute, atol=1e-12)
    w = _winding_number(m.vertices, m.faces, x)
    off = brute > 1e-6  # the sign of a point on the surface is either
    assert np.all((np.abs(w[off]) < 1e-6) | (np.abs(w[off] - 1.0) < 1e-6))
    np.testing.assert_array_equal((d < 0)[off], (w > 0.5)[off])
    assert (d < -0.005).sum() >= 30 and (d > 0.04).sum() >= 30  # deep inside, far outside
    np.testing.assert_allclose(np.linalg.norm(grad, axis=1), 1.0, atol=1e-12)


def test_outside_bound_is_a_lower_bound_of_the_signed_distance():
    m = _bumpy_mesh()
    x = _points(m, np.random.default_rng(2))
    d, _ = signed_distance(m, x)
    beta = m.outside_bound(x)
    out = beta > 0
    assert out.sum() >= 40
    assert np.all(beta[out] <= d[out] + 1e-12)
    # the half-spaces hold the mesh: no vertex is outside them
    assert m.outside_bound(m.vertices).max() <= 1e-15
    # and for a far point the bound is close: the Fibonacci directions are ~13 deg apart
    far = d > 0.1
    assert np.all(d[far] - beta[far] < 0.02 * (d[far] + 0.03))
    a = bound_directions()
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0)


def test_cutoff_leaves_every_needed_distance_exact():
    m = _bumpy_mesh()
    x = _points(m, np.random.default_rng(3))
    exact, grad = signed_distance(m, x)
    beyond = np.random.default_rng(4).uniform(0.0, 0.05, size=len(x))
    d, g = signed_distance(m, x, beyond)
    skipped = np.isinf(d)
    assert skipped.sum() >= 20 and (~skipped).sum() >= 100
    # the located points are bit for bit the exact query's ...
    np.testing.assert_array_equal(d[~skipped], exact[~skipped])
    np.testing.assert_array_equal(g[~skipped], grad[~skipped])
    # ... every point within its beyond (or inside) is among them ...
    assert not np.any(skipped & (exact <= beyond))
    # ... and the skipped ones are outside (winding number 0), farther than beyond
    w = _winding_number(m.vertices, m.faces, x[skipped])
    assert np.all(np.abs(w) < 1e-6) and np.all(d[skipped] > 0)
    assert np.all(g[skipped] == 0.0)


def test_an_open_mesh_has_no_outside_bound():
    tm = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    keep = tm.triangles_center[:, 2] < 0.01  # a bowl: the cap cut off
    m = MeshSurface.from_arrays(tm.vertices, tm.faces[keep])
    assert not m.watertight
    x = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.02]])
    assert np.all(m.outside_bound(x) == -np.inf)
    d, _ = signed_distance(m, x, np.zeros(2))
    np.testing.assert_array_equal(d, signed_distance(m, x)[0])  # no cutoff: exact
