"""Grasp metrics: force closure, Ferrari-Canny epsilon, hull volume, grasp matrix, soft fingers.

Known answers (antipodal pairs, the 6-simplex, cross-polytope, cube) and independent
computations (epsilon as the minimum of the support function over the unit sphere, found by
dense sampling and a constrained local solver, with no convex hull).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from dexqp.grasp import metrics as M
from dexqp.grasp.contact import Contacts, primitive_wrenches
from dexqp.grasp.soft_contact import soft_generators, soft_primitive_wrenches
from dexqp.grasp.wrench_set import deficiency, support


def frames(normals):
    """Tangents with t1 x t2 = n for each outward normal (rows)."""
    N = np.asarray(normals, dtype=float)
    N = N / np.linalg.norm(N, axis=1, keepdims=True)
    T1 = []
    for n in N:
        a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        t = np.cross(a, n)
        T1.append(t / np.linalg.norm(t))
    T1 = np.array(T1)
    T2 = np.cross(N, T1)
    return N, T1, T2


def sphere_sites(directions, radius=1.0, center=(0.0, 0.0, 0.0)):
    """Sites on a sphere along the given directions: (positions, normals, t1, t2)."""
    N, T1, T2 = frames(directions)
    P = np.asarray(center, dtype=float) + radius * N
    return P, N, T1, T2


def pair_on_circle(alpha_deg, radius=1.0):
    """Two sites on a unit circle in the xy plane whose chord makes the angle alpha with the
    inward normal at both sites (antipodal: alpha = 0)."""
    a = math.radians(alpha_deg)
    # sites at angles +-(pi/2 - a) from the -y axis: the chord (along x) is at angle a
    phi = math.pi / 2 - a
    d = np.array([[math.sin(phi), -math.cos(phi), 0.0], [-math.sin(phi), -math.cos(phi), 0.0]])
    return sphere_sites(d, radius)


TETRA = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
OCTA = np.vstack([np.eye(3), -np.eye(3)])


# --------------------------------------------------------------------------- contact models


def test_cone_edges_unit_normal_tangential_norm_mu():
    mu, k, gamma, rho = 0.7, 8, 0.02, 0.5
    P, N, T1, T2 = sphere_sites(TETRA, 0.1, center=(0.01, 0.02, -0.03))
    c = np.array([0.01, 0.02, -0.03])
    g = soft_generators(N, T1, T2, mu, k, gamma)  # (n, 2k, 4)
    f = g[..., :3]
    fn = -np.einsum("nkd,nd->nk", f, N)
    ft = f + fn[..., None] * N[:, None, :]
    np.testing.assert_allclose(fn, 1.0, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(ft, axis=2), mu, atol=1e-14)
    np.testing.assert_allclose(g[..., 3], np.tile([gamma, -gamma], k)[None, :].repeat(4, 0))
    # soft primitive wrenches: torque * rho = r x f + s gamma n
    w = soft_primitive_wrenches(P, N, T1, T2, mu, k, c, rho, gamma)  # (n, 2k, 6)
    r = P - c
    expected = np.cross(r[:, None, :], f) + g[..., 3:4] * N[:, None, :]
    np.testing.assert_allclose(w[..., 3:] * rho, expected, atol=1e-15)
    # the even generators are the hard pyramid's wrenches plus +gamma n / rho
    hard = primitive_wrenches(P, N, T1, T2, mu, k, c, rho)
    np.testing.assert_allclose(w[:, 0::2, :3], hard[..., :3])
    np.testing.assert_allclose(
        w[:, 0::2, 3:], hard[..., 3:] + gamma * N[:, None, :] / rho, atol=1e-15
    )


def test_grasp_matrix_matches_documented_formula():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(3, 3))
    N, _, _ = frames(rng.normal(size=(3, 3)))
    c, rho = rng.normal(size=3), 0.3
    G = M.grasp_matrix(P, c, rho, soft_normals=N)  # (6, 12)
    assert G.shape == (6, 12)
    x = rng.normal(size=(3, 4))  # per site (f [N], m [N m])
    force = x[:, :3].sum(axis=0)
    torque = (np.cross(P - c, x[:, :3]) + x[:, 3:4] * N).sum(axis=0) / rho
    xs = x.copy()
    xs[:, 3] /= rho  # the documented variable is m / rho
    np.testing.assert_allclose(G @ xs.reshape(-1), np.concatenate([force, torque]), atol=1e-13)
    G3 = M.grasp_matrix(P, c, rho)
    np.testing.assert_allclose(
        G3 @ x[:, :3].reshape(-1),
        np.concatenate([force, np.cross(P - c, x[:, :3]).sum(axis=0) / rho]),
        atol=1e-13,
    )


# --------------------------------------------------------------------------- force closure


def test_soft_antipodal_pair_is_in_force_closure():
    P, N, T1, T2 = pair_on_circle(0.0)
    m = M.grasp_metrics(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 1.0, gamma=0.05)
    assert m.force_closure and m.rank == 6
    # the torsion about the pinch axis is the binding direction: h1(e_Mx) = gamma / rho
    assert m.epsilon_l1 == pytest.approx(0.05, rel=1e-9)
    assert m.epsilon_linf >= m.epsilon_l1 > 0 and m.volume > 0


def test_hard_antipodal_pair_is_not_in_force_closure():
    P, N, T1, T2 = pair_on_circle(0.0)
    m = M.grasp_metrics(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 1.0)
    assert not m.force_closure
    assert m.rank == 5  # no moment about the line through the contacts
    # but the origin is a uniform combination: the uniform weights balance exactly
    assert m.closure_margin == pytest.approx(1.0, abs=1e-9)
    assert m.epsilon_l1 == 0 and m.epsilon_linf == 0 and m.volume == 0
    assert m.min_singular_value == 0 and m.isotropy == 0


@pytest.mark.parametrize(
    "alpha, closed", [(10.0, True), (20.0, True), (30.0, False), (45.0, False)]
)
def test_soft_pair_closure_iff_chord_inside_both_cones(alpha, closed):
    """mu = 0.5: cone half-angle 26.6 deg, the 8-edge pyramid contains 24.8 deg."""
    P, N, T1, T2 = pair_on_circle(alpha)
    m = M.grasp_metrics(Contacts(P, N, T1, T2), 0.5, 8, np.zeros(3), 1.0, gamma=0.02, linf=False)
    assert m.force_closure is closed
    assert (m.epsilon_l1 > 0) is closed
    if not closed:
        assert m.closure_distance > 0 and m.closure_margin == 0


def test_closure_margin_on_known_sets():
    simplex = np.vstack([np.eye(6), -np.ones((1, 6))])  # (1/7) sum = 0: uniform weights
    assert M.closure_margin(simplex) == pytest.approx(1.0, abs=1e-9)
    c = M.force_closure(simplex)
    assert c.force_closure and c.rank == 6 and c.distance == 0
    shifted = simplex + np.array([2.0, 0, 0, 0, 0, 0])  # the origin is now outside
    c = M.force_closure(shifted)
    assert not c.force_closure and c.margin == 0
    assert c.distance == pytest.approx(np.linalg.norm(M.min_norm_point(shifted)))
    assert c.distance > 0


def test_closure_verdict_without_the_distance_skips_the_min_norm_qp(monkeypatch):
    shifted = np.vstack([np.eye(6), -np.ones((1, 6))]) + np.array([2.0, 0, 0, 0, 0, 0])
    monkeypatch.setattr(M, "min_norm_point", lambda V: pytest.fail("min-norm QP solved"))
    c = M.force_closure(shifted, distance=False)
    assert not c.force_closure and c.margin == 0 and c.distance is None


def test_min_norm_point_retries_at_the_step_tolerance(monkeypatch):
    """A backend that fails at 1e-12 ("AlmostSolved") is retried at 1e-9; the answer is
    the exact min-norm point of a segment: the foot of the perpendicular from 0."""
    from dexqp.errors import SolverFailure
    from dexqp.solvers import TOLERANCES

    real, asked = M.solve_qp, []

    def flaky(*args, tol=None, **kwargs):
        asked.append(tol)
        if tol is TOLERANCES["min_norm"]:
            raise SolverFailure("QP backend clarabel found no solution (status AlmostSolved)")
        return real(*args, tol=tol, **kwargs)

    monkeypatch.setattr(M, "solve_qp", flaky)
    seg = np.array([[1.0, -1.0, 0.0], [1.0, 3.0, 0.0]])
    np.testing.assert_allclose(M.min_norm_point(seg), [1.0, 0.0, 0.0], atol=1e-9)
    assert asked == [TOLERANCES["min_norm"], TOLERANCES["step"]]


def test_single_contact_is_degenerate_not_an_error():
    P, N, T1, T2 = sphere_sites([[0, 0, 1.0]])
    m = M.grasp_metrics(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 1.0)
    assert not m.force_closure and m.rank == 3
    assert (m.epsilon_l1, m.epsilon_linf, m.volume, m.min_singular_value) == (0, 0, 0, 0)


# --------------------------------------------------------------------------- min-norm point


def test_min_norm_point_of_the_6_simplex():
    x = M.min_norm_point(np.eye(6))
    np.testing.assert_allclose(x, np.full(6, 1 / 6), atol=1e-12)


def test_min_norm_point_known_answers():
    np.testing.assert_allclose(M.min_norm_point([[1.0, 1.0], [1.0, -1.0]]), [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(
        M.min_norm_point([[2.0, 1.0], [3.0, 5.0]]), [2.0, 1.0], atol=1e-9
    )  # a vertex
    cross = np.vstack([np.eye(6), -np.eye(6)])
    np.testing.assert_allclose(M.min_norm_point(cross), np.zeros(6), atol=1e-9)


# --------------------------------------------------------------------------- epsilon


def test_hull_epsilon_and_volume_of_known_polytopes():
    cross = np.vstack([np.eye(6), -np.eye(6)])
    eps, vol = M.hull_epsilon(cross)
    assert eps == pytest.approx(1 / math.sqrt(6), rel=1e-12)
    assert vol == pytest.approx(2**6 / math.factorial(6), rel=1e-12)
    cube = np.array(np.meshgrid(*[[-1.0, 1.0]] * 6)).reshape(6, -1).T
    eps, vol = M.hull_epsilon(cube)
    assert eps == pytest.approx(1.0, rel=1e-12) and vol == pytest.approx(64.0, rel=1e-12)
    assert M.hull_epsilon(cube + 3.0)[0] == 0.0  # origin outside
    assert M.hull_epsilon(np.eye(6)[:5].repeat(3, axis=0)) == (0.0, 0.0)  # rank 5


def _sphere_min(W, kind, n_samples=20000, n_starts=12, seed=0):
    """min over unit u of the support function h(u), without any convex hull.

    Returns (refined minimum, smallest sampled value, all sampled values)."""
    rng = np.random.default_rng(seed)
    U = rng.normal(size=(n_samples, 6))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    V = W.reshape(-1, 6)
    if kind == "l1":
        h = (U @ V.T).max(axis=1)
    else:
        h = np.maximum(np.einsum("qa,ija->qij", U, W).max(axis=2), 0).sum(axis=1)
    n, m, _ = W.shape
    sel = np.kron(np.eye(n), np.ones((m, 1)))  # (n m, n): picks s_i for every w_ij
    best = np.inf
    for u0 in U[np.argsort(h)[:n_starts]]:
        if kind == "l1":  # z = (u, t): min t, t >= u . v, |u| = 1
            z0 = np.r_[u0, (V @ u0).max()]
            cons = [
                {
                    "type": "ineq",
                    "fun": lambda z: z[6] - V @ z[:6],
                    "jac": lambda z: np.hstack([-V, np.ones((V.shape[0], 1))]),
                }
            ]

            def obj(z):
                return z[6]

            def grad(z):
                return np.r_[np.zeros(6), 1.0]
        else:  # z = (u, s_1..s_n): min sum s, s_i >= u . w_ij, s_i >= 0, |u| = 1
            z0 = np.r_[u0, np.maximum((W @ u0).max(axis=1), 0)]
            cons = [
                {
                    "type": "ineq",
                    "fun": lambda z: sel @ z[6:] - V @ z[:6],
                    "jac": lambda z: np.hstack([-V, sel]),
                }
            ]

            def obj(z):
                return z[6:].sum()

            def grad(z):
                return np.r_[np.zeros(6), np.ones(n)]

            cons.append(
                {
                    "type": "ineq",
                    "fun": lambda z: z[6:],
                    "jac": lambda z: np.hstack([np.zeros((n, 6)), np.eye(n)]),
                }
            )
        cons.append(
            {
                "type": "eq",
                "fun": lambda z: z[:6] @ z[:6] - 1.0,
                "jac": lambda z: np.r_[2 * z[:6], np.zeros(z.size - 6)],
            }
        )
        res = minimize(
            obj,
            z0,
            jac=grad,
            constraints=cons,
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        u = res.x[:6] / np.linalg.norm(res.x[:6])
        best = min(best, float(M.support_l1(W, u) if kind == "l1" else support(W, u)))
    return best, float(h.min()), h


def test_epsilon_l1_of_six_contacts_on_a_sphere_matches_sphere_minimum():
    P, N, T1, T2 = sphere_sites(OCTA, 0.05)
    W = M.wrench_points(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 0.05)
    eps, _ = M.epsilon_l1(W)
    refined, sampled, h = _sphere_min(W, "l1")
    assert eps > 0
    assert np.all(h >= eps * (1 - 1e-12))  # the ball of radius eps is inside
    assert refined == pytest.approx(eps, rel=1e-7)  # and it touches the boundary


def test_epsilon_linf_of_four_contacts_on_a_sphere_matches_sphere_minimum():
    P, N, T1, T2 = sphere_sites(TETRA, 0.05)
    W = M.wrench_points(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 0.05)
    eps, _ = M.epsilon_linf(W)
    refined, sampled, h = _sphere_min(W, "linf")
    assert eps > 0
    assert np.all(h >= eps * (1 - 1e-12))
    assert refined == pytest.approx(eps, rel=1e-7)


def test_linf_set_contains_l1_set():
    P, N, T1, T2 = sphere_sites(TETRA, 1.0)
    m = M.grasp_metrics(Contacts(P, N, T1, T2), 0.4, 4, np.zeros(3), 1.0)
    assert m.force_closure
    assert m.epsilon_linf >= m.epsilon_l1 > 0
    assert m.volume_linf >= m.volume > 0


def test_epsilon_linf_without_origin_is_not_larger():
    """Ferrari & Canny's sum of {w_ij} (normal forces exactly 1) is a subset of W
    (docs/definitions.md)."""
    P, N, T1, T2 = sphere_sites(TETRA, 1.0)
    W = M.wrench_points(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 1.0)
    with_zero = M.hull_epsilon(M.minkowski_points(W, include_origin=True))[0]
    without = M.hull_epsilon(M.minkowski_points(W, include_origin=False))[0]
    assert with_zero >= without >= 0


def _generic_grasp():
    d = np.array([[1.0, 0.2, 0.1], [-0.8, 0.6, -0.2], [0.1, -0.9, 0.5], [-0.2, -0.3, -1.0]])
    return sphere_sites(d, 0.04, center=(0.01, 0.0, 0.02))


@pytest.mark.parametrize("gamma", [None, 0.004])
def test_metrics_invariant_under_rigid_motion(gamma):
    P, N, T1, T2 = _generic_grasp()
    c, rho, mu = np.array([0.012, -0.003, 0.018]), 0.05, 0.6
    linf = gamma is None  # the soft L-infinity hull ((2k+1)^n points) is slow: L1 only
    m0 = M.grasp_metrics(Contacts(P, N, T1, T2), mu, 4, c, rho, gamma=gamma, linf=linf)
    R = Rotation.from_euler("xyz", [0.7, -1.1, 2.3]).as_matrix()
    tr = np.array([0.3, -1.2, 0.5])
    m1 = M.grasp_metrics(
        Contacts(P @ R.T + tr, N @ R.T, T1 @ R.T, T2 @ R.T),
        mu,
        4,
        R @ c + tr,
        rho,
        gamma=gamma,
        linf=linf,
    )
    assert m0.force_closure and m1.force_closure
    keys = ["epsilon_l1", "volume", "min_singular_value", "isotropy", "closure_margin"]
    if linf:
        keys += ["epsilon_linf", "volume_linf"]
    for key in keys:
        a, b = getattr(m0, key), getattr(m1, key)
        assert a > 0
        assert b == pytest.approx(a, rel=1e-9), key
    np.testing.assert_allclose(m1.singular_values, m0.singular_values, rtol=1e-9)


def test_closure_agrees_with_epsilon_on_random_grasps():
    rng = np.random.default_rng(7)
    seen = set()
    for _ in range(12):
        P, N, T1, T2 = sphere_sites(rng.normal(size=(3, 3)), 0.05)
        m = M.grasp_metrics(Contacts(P, N, T1, T2), 0.5, 6, np.zeros(3), 0.05, linf=False)
        assert m.force_closure == (m.epsilon_l1 > 0)
        assert m.force_closure == (m.closure_distance == 0 and m.rank == 6 and m.closure_margin > 0)
        seen.add(m.force_closure)
    assert seen == {True, False}  # both outcomes exercised


def test_grasp_matrix_singular_values_of_the_octahedral_grasp():
    """Six sites on a sphere of radius rho along +-axes: G G^T = diag(6, 6, 6, 4, 4, 4)."""
    P, N, T1, T2 = sphere_sites(OCTA, 0.05)
    m = M.grasp_metrics(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 0.05, linf=False)
    np.testing.assert_allclose(m.singular_values, np.sqrt([6, 6, 6, 4, 4, 4]), rtol=1e-12)
    assert m.min_singular_value == pytest.approx(2.0)
    assert m.isotropy == pytest.approx(2 / math.sqrt(6))


def test_task_deficiency_and_json():
    P, N, T1, T2 = sphere_sites(TETRA, 1.0)
    W = M.wrench_points(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 1.0)
    tp = np.array([0.5, 1.0, 0.5, 0.5, 0.5, 0.5]) * 3
    tn = np.full(6, 0.1)
    m = M.grasp_metrics(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 1.0, task=(tp, tn))
    dp, dn = deficiency(W, tp, tn)
    np.testing.assert_allclose(m.deficiency_positive, dp)
    np.testing.assert_allclose(m.deficiency_negative, dn)
    np.testing.assert_allclose(m.deficiency_positive, np.maximum(0, tp - support(W, np.eye(6))))
    assert np.all(np.array(m.deficiency_negative) == 0) and np.any(dp > 0)
    out = json.loads(json.dumps(m.to_json()))
    for key in (
        "force_closure",
        "epsilon_l1",
        "epsilon_linf",
        "volume",
        "min_singular_value",
        "isotropy",
    ):
        assert key in out
    assert out["force_closure"] is True and out["deficiency"]["positive"] == list(dp)


def test_bad_input_raises_input_error():
    from dexqp.errors import InputError

    P, N, T1, T2 = sphere_sites(TETRA, 1.0)
    with pytest.raises(InputError):
        M.grasp_metrics(Contacts(P[:3], N, T1, T2), 0.5, 4, np.zeros(3), 1.0)
    with pytest.raises(InputError):
        M.grasp_metrics(Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 1.0, gamma=-1.0)
    with pytest.raises(InputError):
        M.grasp_metrics(
            Contacts(P, N, T1, T2), 0.5, 4, np.zeros(3), 1.0, task=(np.ones(5), np.ones(6))
        )


def test_closure_margin_of_a_rank_deficient_set():
    """A 5-D simplex in 6-D, rotated, with rounding noise in the null direction: the
    margin is 1 (uniform weights), the same on the 5 independent rows of the LP."""
    rng = np.random.default_rng(7)
    simplex5 = np.vstack([np.eye(5), -np.ones((1, 5))])
    Q = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    V = np.hstack([simplex5, 1e-17 * rng.normal(size=(6, 1))]) @ Q.T
    assert M.closure_margin(V) == pytest.approx(1.0, abs=1e-9)
    c = M.force_closure(V)
    assert not c.force_closure and c.rank == 5


def test_closure_margin_of_the_infinite_cylinder_pair_solves():
    """The fuzzed case: two sites of an infinite cylinder (radius 0.125 m, mu 0.375, k 7)
    where a 3-step plan stopped; their 14 wrenches have rank 5 and the 6-row LP ended
    with HiGHS status 4."""
    from dexqp.geometry.analytic import InfiniteCylinder

    cyl = InfiniteCylinder(0.125)
    ends = (
        [0.08910588443747001, -0.08766493802322706, -2.4700070687861326e-11],
        [-0.0738648364624148, 0.10084138998635789, -2.511367597099863e-11],
    )
    pts = [cyl.locate(p) for p in ends]
    V = Contacts.from_points(pts, derivatives=False).wrenches(0.375, 7, np.zeros(3), 0.125)
    c = M.force_closure(np.asarray(V).reshape(-1, 6))
    assert c.rank == 5 and not c.force_closure and 0.0 <= c.margin <= 1.0


def test_a_positive_epsilon_proves_closure_as_the_lp_does():
    """Random grasps of 3-4 sites on a sphere: whenever the signed epsilon proves closure
    (epsilon_proves_closure) the LP test agrees; every grasp with e > 0 is proved; e <= 0
    proves nothing. The margin the proof gives (alpha = e / (e + |mean w|)) is never
    above the LP's."""
    from dexqp.grasp.epsilon import signed_epsilon

    rng = np.random.default_rng(3)
    proved = 0
    for _ in range(60):
        n = rng.integers(3, 5)
        nrm = rng.normal(size=(n, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        t1 = np.cross(nrm, rng.normal(size=(n, 3)))
        t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
        W = Contacts(0.05 * nrm, nrm, t1, np.cross(nrm, t1)).wrenches(0.5, 4, np.zeros(3), 0.05)
        e = signed_epsilon(W)
        fc = M.force_closure(W, distance=False)
        claim = M.epsilon_proves_closure(W, e)
        assert claim == (e > 0)
        if claim:
            proved += 1
            assert fc.force_closure
            alpha = e / (e + np.linalg.norm(W.reshape(-1, 6).mean(axis=0)))
            assert alpha <= fc.margin + 1e-9
    assert 5 <= proved <= 55  # both cases occur


def test_closure_margin_memo_gives_the_fresh_answers():
    """closure_margin memoised on the wrenches' numbers: repeated and interleaved calls
    (random sets, some in closure, some not, and a tolerance of its own) equal the LP
    solved fresh (memo cleared), and a set changed in place after a call is solved anew."""
    rng = np.random.default_rng(3)
    sets = [rng.normal(size=(int(rng.integers(7, 16)), 6)) for _ in range(6)]
    sets.append(np.abs(rng.normal(size=(8, 6))))  # all in one orthant: margin 0
    loose = M.MetricTolerances(lp_feasibility=1e-7)

    def fresh(V, tol=M.TOL):
        M._CLOSURE_MEMO.clear()
        return M.closure_margin(V.copy(), tol)

    ref = [fresh(V) for V in sets]
    assert any(r > 0 for r in ref) and ref[-1] == 0.0
    for i in [0, 1, 0, 2, 6, 1, 3, 4, 5, 0, 6, 2]:
        assert M.closure_margin(sets[i]) == ref[i]
        assert M.closure_margin(sets[i], loose) == fresh(sets[i], loose)
        assert M.force_closure(sets[i]).margin == ref[i]
    V = sets[0].copy()
    M.closure_margin(V)
    V[0] = -V[1:].sum(axis=0)  # changed in place: another set
    assert M.closure_margin(V) == fresh(V)
