"""Grasp force optimisation: SOC (clarabel direct, cvxpy) and pyramid (qpsolvers) routes.

Known answers for an antipodal pinch, checks written independently of the module (the
equilibrium and the cones from the forces and the site geometry alone), the pyramid's
convergence to the cone, and infeasible loads with verified Farkas certificates.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import qpsolvers

from dexqp.errors import InputError, SolverFailure
from dexqp.grasp import forces as F
from dexqp.grasp.contact import Contacts, primitive_wrenches

G0 = 9.81
MASS = 0.2  # [kg]
MU = 0.5
R = 0.05  # [m]


def pinch():
    """Antipodal pinch along x at +-R, each with an edge direction t1 = +z."""
    P = np.array([[R, 0, 0], [-R, 0, 0]], dtype=float)
    N = np.array([[1, 0, 0], [-1, 0, 0]], dtype=float)
    T1 = np.array([[0, 0, 1], [0, 0, 1]], dtype=float)
    T2 = np.cross(N, T1)
    return P, N, T1, T2


def tripod():
    """Three sites on a sphere of radius R (a generic, asymmetric grasp)."""
    d = np.array([[1.0, 0.1, -0.2], [-0.5, 0.85, 0.1], [-0.45, -0.8, -0.3]])
    N = d / np.linalg.norm(d, axis=1, keepdims=True)
    a = np.array([0.0, 0.0, 1.0])
    T1 = np.cross(a, N)
    T1 /= np.linalg.norm(T1, axis=1, keepdims=True)
    T2 = np.cross(N, T1)
    return R * N, N, T1, T2


TRIPOD_LOAD = F.external_wrench(
    MASS, (0.1, -0.2, -1.0), task_wrench=[0.3, 0.0, 0.1, 0.004, -0.002, 0.003]
)


def check_independently(sol, P, N, c, w_ext, mu, tol=1e-8, gamma=None, model="decoupled"):
    """Equilibrium and cone from the forces alone (no module code)."""
    f = np.asarray(sol.forces)
    m = np.zeros(len(P)) if sol.moments is None else np.asarray(sol.moments)
    force = f.sum(axis=0) + w_ext[:3]
    torque = (np.cross(P - c, f) + m[:, None] * N).sum(axis=0) + w_ext[3:]
    assert np.abs(np.r_[force, torque]).max() <= tol
    fn = -np.einsum("ij,ij->i", f, N)
    ft = np.linalg.norm(f + fn[:, None] * N, axis=1)
    assert np.all(fn >= -tol)
    if gamma is not None and model == "elliptic":
        assert np.all(np.sqrt(ft**2 / mu**2 + m**2 / gamma**2) <= fn + tol)
    else:
        assert np.all(ft <= mu * fn + tol)
        if gamma is not None:
            assert np.all(np.abs(m) <= gamma * fn + tol)


def solve(route, *args, **kw):
    if route == "pyramid":
        return F.optimize_forces_pyramid(*args, **kw)
    return F.optimize_forces_soc(*args, method=route, **kw)


ROUTES = ["clarabel", "cvxpy", "pyramid"]


# --------------------------------------------------------------------------- loads


def test_gravity_wrench():
    np.testing.assert_allclose(F.gravity_wrench(0.2), [0, 0, -0.2 * G0, 0, 0, 0])
    w = F.gravity_wrench(1.0, (2.0, 0, 0), point=(0, 0.1, 0), center=(0, 0, 0))
    np.testing.assert_allclose(w, [G0, 0, 0, 0, 0, -0.1 * G0])  # r x F = 0.1 y x G0 x
    w = F.external_wrench(0.1, task_wrench=[1, 0, 0, 0, 0, 0.5])
    np.testing.assert_allclose(w, [1, 0, -0.1 * G0, 0, 0, 0.5])
    with pytest.raises(InputError):
        F.gravity_wrench(-1.0)


# --------------------------------------------------------------------------- known answers


@pytest.mark.parametrize("route", ROUTES)
def test_pinch_max_normal_force_is_mg_over_2mu(route):
    P, N, T1, T2 = pinch()
    w = F.gravity_wrench(MASS)
    kw = {"k": 4} if route == "pyramid" else {}
    sol = solve(route, Contacts(P, N, T1, T2), MU, np.zeros(3), w, objective="max_normal", **kw)
    assert sol.feasible and sol.objective_kind == "max_normal"
    assert sol.objective == pytest.approx(MASS * G0 / (2 * MU), rel=1e-8)
    assert sol.max_normal_force == pytest.approx(sol.objective, rel=1e-12)
    check_independently(sol, P, N, np.zeros(3), w, MU)


@pytest.mark.parametrize("route", ROUTES)
def test_pinch_min_norm_forces_and_internal_squeeze(route):
    P, N, T1, T2 = pinch()
    w = F.gravity_wrench(MASS)
    kw = {"k": 4} if route == "pyramid" else {}
    sol = solve(route, Contacts(P, N, T1, T2), MU, np.zeros(3), w, objective="norm", **kw)
    fn = MASS * G0 / (2 * MU)
    expected = np.array([[-fn, 0, MASS * G0 / 2], [fn, 0, MASS * G0 / 2]])
    np.testing.assert_allclose(sol.forces, expected, atol=1e-7)
    assert sol.objective == pytest.approx(2 * (MASS * G0 / 2) ** 2 * (1 + 1 / MU**2), rel=1e-8)
    # internal part: the squeeze +-fn along x; the rest (mg/2 up each) balances the load
    np.testing.assert_allclose(sol.internal, [[-fn, 0, 0], [fn, 0, 0]], atol=1e-7)
    check_independently(sol, P, N, np.zeros(3), w, MU)


@pytest.mark.parametrize("route", ["clarabel", "cvxpy"])
def test_safety_margin_scales_friction(route):
    P, N, T1, T2 = pinch()
    w = F.gravity_wrench(MASS)
    sol = solve(
        route, Contacts(P, N, T1, T2), MU, np.zeros(3), w, objective="max_normal", margin=0.2
    )
    assert sol.mu == pytest.approx(0.8 * MU)
    assert sol.objective == pytest.approx(MASS * G0 / (2 * 0.8 * MU), rel=1e-8)
    check_independently(sol, P, N, np.zeros(3), w, 0.8 * MU)


# --------------------------------------------------------------------------- routes agree


@pytest.mark.parametrize(
    "gamma, model", [(None, "decoupled"), (0.003, "decoupled"), (0.003, "elliptic")]
)
def test_clarabel_direct_and_cvxpy_agree(gamma, model):
    P, N, T1, T2 = tripod()
    c = np.array([0.002, -0.001, 0.0])
    a = F.optimize_forces_soc(
        Contacts(P, N, T1, T2), MU, c, TRIPOD_LOAD, method="clarabel", gamma=gamma, soft_model=model
    )
    b = F.optimize_forces_soc(
        Contacts(P, N, T1, T2), MU, c, TRIPOD_LOAD, method="cvxpy", gamma=gamma, soft_model=model
    )
    assert a.feasible and b.feasible
    np.testing.assert_allclose(a.forces, b.forces, atol=1e-6)
    assert a.objective == pytest.approx(b.objective, rel=1e-7)
    if gamma is not None:
        np.testing.assert_allclose(a.moments, b.moments, atol=1e-7)
    for s in (a, b):
        check_independently(s, P, N, c, TRIPOD_LOAD, MU, gamma=gamma, model=model)
    am = F.optimize_forces_soc(
        Contacts(P, N, T1, T2),
        MU,
        c,
        TRIPOD_LOAD,
        method="clarabel",
        objective="max_normal",
        gamma=gamma,
        soft_model=model,
    )
    bm = F.optimize_forces_soc(
        Contacts(P, N, T1, T2),
        MU,
        c,
        TRIPOD_LOAD,
        method="cvxpy",
        objective="max_normal",
        gamma=gamma,
        soft_model=model,
    )
    assert am.objective == pytest.approx(bm.objective, rel=1e-7)
    assert am.objective <= a.max_normal_force * (1 + 1e-9)


def test_elliptic_soft_cone_is_inside_the_decoupled_one():
    P, N, T1, T2 = tripod()
    kw = dict(method="clarabel", gamma=0.003)
    dec = F.optimize_forces_soc(Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD, **kw)
    ell = F.optimize_forces_soc(
        Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD, soft_model="elliptic", **kw
    )
    hard = F.optimize_forces_soc(
        Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD, method="clarabel"
    )
    assert dec.objective <= ell.objective * (1 + 1e-9)
    # torsion only adds freedom: the hard optimum is soft-feasible with m = 0
    assert dec.objective <= hard.objective * (1 + 1e-9)


def test_pyramid_converges_to_the_cone():
    """Nested inscribed pyramids: J_soc(mu) <= J_k <= J_soc(mu cos(pi/k)), J_k nonincreasing.

    J = sum |f_i|^2 is 2-strongly convex and the pyramid lies inside the cone, so the optimality
    of f_soc gives |f_k - f_soc|^2 <= J_k - J_soc: the forces converge with the objective.
    """
    P, N, T1, T2 = tripod()
    soc = F.optimize_forces_soc(Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD)
    prev, gaps = np.inf, []
    for k in (4, 8, 16, 64):
        pyr = F.optimize_forces_pyramid(Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD, k=k)
        inner = F.optimize_forces_soc(
            Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD, margin=1 - math.cos(math.pi / k)
        )
        assert soc.objective * (1 - 1e-8) <= pyr.objective <= inner.objective * (1 + 1e-8)
        assert pyr.objective <= prev * (1 + 1e-9)
        prev = pyr.objective
        gap = pyr.objective - soc.objective
        gaps.append(gap)
        assert np.sum((pyr.forces - soc.forces) ** 2) <= gap + 1e-8
        check_independently(pyr, P, N, np.zeros(3), TRIPOD_LOAD, MU)
    assert gaps[-1] < 0.01 * gaps[0]
    assert gaps[-1] < 2e-3 * soc.objective  # 1 - cos(pi / 64) = 1.2e-3


def test_soft_pyramid_converges_to_decoupled_soc():
    P, N, T1, T2 = tripod()
    soc = F.optimize_forces_soc(Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD, gamma=0.003)
    j = [
        F.optimize_forces_pyramid(
            Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD, k=k, gamma=0.003
        ).objective
        for k in (4, 16, 64)
    ]
    assert soc.objective * (1 - 1e-8) <= j[2] <= j[1] * (1 + 1e-9) <= j[0] * (1 + 1e-9)
    assert (j[2] - soc.objective) < 0.01 * (j[0] - soc.objective)


PYRAMID_BACKENDS = [
    s for s in ("clarabel", "osqp", "proxqp", "piqp") if s in qpsolvers.available_solvers
]


@pytest.mark.parametrize("solver", PYRAMID_BACKENDS)
def test_pyramid_qp_backends_agree(solver):
    P, N, T1, T2 = tripod()
    ref = F.optimize_forces_pyramid(Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD, k=8)
    sol = F.optimize_forces_pyramid(
        Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD, k=8, solver=solver
    )
    assert sol.method == f"qpsolvers:{solver}"
    assert sol.objective == pytest.approx(ref.objective, rel=1e-7)
    check_independently(sol, P, N, np.zeros(3), TRIPOD_LOAD, MU)


# --------------------------------------------------------------------------- every answer checked


@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize("objective", ["norm", "max_normal"])
@pytest.mark.parametrize("gamma", [None, 0.004])
def test_every_returned_force_satisfies_cone_and_equilibrium(route, objective, gamma):
    P, N, T1, T2 = tripod()
    c = np.array([0.003, 0.002, -0.004])
    w = F.external_wrench(0.5, (0.3, 0.2, -1.0), task_wrench=[0.0, 0.4, 0.0, 0.01, 0.0, -0.01])
    kw = {"k": 8} if route == "pyramid" else {}
    sol = solve(
        route,
        Contacts(P, N, T1, T2),
        MU,
        c,
        w,
        objective=objective,
        gamma=gamma,
        weights=[1.0, 2.0, 0.5],
        names=["a", "b", "c"],
        **kw,
    )
    assert sol.feasible
    assert sol.equilibrium_residual <= 1e-8 and sol.cone_violation <= 1e-8
    check_independently(sol, P, N, c, w, MU, gamma=gamma)
    if route == "pyramid":  # the force lies in the pyramid, whose cone is inside the SOC
        assert sol.edges == 8 and sol.cone == "pyramid"
    out = json.loads(json.dumps(sol.to_json()))
    assert out["cone"] in ("soc", "pyramid") and len(out["external_wrench"]) == 6
    assert [e["site"] for e in out["contacts"]] == ["a", "b", "c"]
    np.testing.assert_allclose([e["force"] for e in out["contacts"]], sol.forces)


def test_a_wrong_solver_answer_fails_loudly(monkeypatch):
    P, N, T1, T2 = tripod()

    def broken(S, y):
        x = S.T @ y
        return x + 1e-4, 0.0  # equilibrium no longer holds

    monkeypatch.setattr(F, "_polish_soc", broken)
    with pytest.raises(SolverFailure):
        F.optimize_forces_soc(Contacts(P, N, T1, T2), MU, np.zeros(3), TRIPOD_LOAD)


# --------------------------------------------------------------------------- infeasible loads


def one_contact():
    """A single finger under the object at c, pushing up (outward normal -z)."""
    P = np.zeros((1, 3))
    N = np.array([[0.0, 0.0, -1.0]])
    T1 = np.array([[1.0, 0.0, 0.0]])
    return P, N, T1, np.cross(N, T1)


@pytest.mark.parametrize("route", ROUTES)
def test_sideways_load_beyond_friction_is_infeasible_with_certificate(route):
    P, N, T1, T2 = one_contact()
    mg = MASS * G0
    kw = {"k": 4} if route == "pyramid" else {}
    ok = solve(
        route, Contacts(P, N, T1, T2), MU, np.zeros(3), np.array([0.4 * mg, 0, -mg, 0, 0, 0]), **kw
    )
    assert ok.feasible
    np.testing.assert_allclose(ok.forces, [[-0.4 * mg, 0, mg]], atol=1e-8)
    w = np.array([0.6 * mg, 0, -mg, 0, 0, 0])  # needs friction 0.6 > mu
    sol = solve(route, Contacts(P, N, T1, T2), MU, np.zeros(3), w, **kw)
    assert not sol.feasible and sol.status == "infeasible"
    assert sol.forces is None and sol.objective is None
    assert "nfeasible" in sol.solver_status
    y = sol.certificate
    assert y is not None and np.linalg.norm(y) == pytest.approx(1.0)
    assert y @ w > 0 and sol.certificate_gap == pytest.approx(y @ w)
    # y . [f; r x f] >= 0 for every admissible f: g = y_F + y_M x r in the dual cone
    r = P[0]
    g = y[:3] + np.cross(y[3:], r)
    if route == "pyramid":
        wr = primitive_wrenches(P, N, T1, T2, MU, 4, np.zeros(3), 1.0).reshape(-1, 6)
        assert np.all(wr @ y >= -1e-9)
    else:
        gn = -g @ N[0]
        assert gn >= MU * np.linalg.norm(g + gn * N[0]) - 1e-7
    with pytest.raises(F.InfeasibleLoad):
        sol.require()
    assert sol.to_json()["feasible"] is False


@pytest.mark.parametrize(
    "gamma, model, y, expected",
    [
        (None, "decoupled", [0, 0, 1, 0, 0, 0], 0.0),  # pushes along the inward normal
        (None, "decoupled", [1, 0, 0, 0, 0, 0], MU),  # purely tangential: min g.f = -mu
        (None, "decoupled", [0.3, 0, 1, 0, 0, 0], MU * 0.3 - 1),  # inside: no violation
        (0.01, "decoupled", [0, 0, 1, 0, 0, 0.5], 0.01 * 0.5 - 1),
        (0.01, "decoupled", [0, 0, 1, 0, 0, 200.0], 0.01 * 200 - 1),  # torsion dominates
        (0.01, "elliptic", [0.5, 0, 1, 0, 0, 100.0], math.hypot(MU * 0.5, 0.01 * 100) - 1),
    ],
)
def test_dual_cone_of_one_contact(gamma, model, y, expected):
    """min over admissible (f, m), f_n = 1, of y . [f; r x f + m n] (here r = 0, n = -z)."""
    P, N, T1, T2 = one_contact()
    S = F._setup(
        Contacts(P, N, T1, T2), MU, np.zeros(3), np.zeros(6), "norm", None, 0.0, gamma, model, None
    )
    assert F._dual_cone_violation(S, np.array(y, float)) == pytest.approx(max(0.0, expected))


@pytest.mark.parametrize("route", ROUTES)
def test_torque_about_the_pinch_axis_needs_soft_fingers(route):
    P, N, T1, T2 = pinch()
    w = F.gravity_wrench(MASS) + np.array([0, 0, 0, 0.01, 0, 0])  # 0.01 N m about x
    hard = solve(route, Contacts(P, N, T1, T2), MU, np.zeros(3), w)
    assert not hard.feasible
    soft = solve(route, Contacts(P, N, T1, T2), MU, np.zeros(3), w, gamma=0.01)
    assert soft.feasible
    np.testing.assert_allclose(soft.moments, [-0.005, 0.005], atol=1e-8)  # m1 n1 + m2 n2
    check_independently(soft, P, N, np.zeros(3), w, MU, gamma=0.01)


# --------------------------------------------------------------------------- hand torques


def test_joint_torques_are_jacobian_transpose_times_force():
    J1 = np.array([[0.0, -0.1], [0.2, 0.1], [0.0, 0.0]])  # (3, 2)
    J2 = np.array([[0.1, 0.0, 0.05], [0.0, 0.1, 0.0], [0.03, 0.0, 0.1]])  # (3, 3)
    f = np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 2.0]])
    out = F.joint_torques([J1, J2], f, effort=[[1.0, 1.0], [1.0, 1.0, np.inf]])
    np.testing.assert_allclose(out.torques[0], [0.4, 0.1])
    np.testing.assert_allclose(out.torques[1], [-0.04, 0.05, 0.15])
    assert out.within_limits and out.max_ratio == pytest.approx(0.4)
    tight = F.joint_torques([J1, J2], f, effort=[[0.3, 1.0], [1.0, 1.0, 1.0]])
    assert not tight.within_limits and tight.max_ratio == pytest.approx(0.4 / 0.3)
    with pytest.raises(InputError):
        F.joint_torques([J1], f)


def test_bad_input():
    P, N, T1, T2 = pinch()
    w = F.gravity_wrench(MASS)
    with pytest.raises(InputError):
        F.optimize_forces_soc(Contacts(P, N, T1, T2), MU, np.zeros(3), w, margin=1.0)
    with pytest.raises(InputError):
        F.optimize_forces_soc(Contacts(P, N, T1 * 2, T2), MU, np.zeros(3), w)  # not orthonormal
    with pytest.raises(InputError):
        F.optimize_forces_soc(Contacts(P, N, T1, T2), MU, np.zeros(3), w, objective="l1")
    with pytest.raises(InputError):
        F.optimize_forces(Contacts(P, N, T1, T2), MU, np.zeros(3), w, cone="sphere")


def test_a_failed_force_optimisation_is_reported_in_the_result_not_raised(monkeypatch, tmp_path):
    """A backend whose answer misses the final check (SolverFailure) after a plan that
    converged: the plan's answer is kept, the forces block says "failed" with the
    backend's message, the JSON is valid and the CLI prints one line about it."""
    from dexqp.io.cli import main
    from dexqp.io.taskfile import problem_from_table
    from dexqp.planning.planner import plan

    tetra = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) / np.sqrt(3)
    table = {
        "name": "load",
        "object": {"type": "sphere", "radius": 0.03},
        "task": {"robustness": 0.3},
        "load": {"mass": 0.1, "gravity_direction": [0, 0, -1]},
        "sites": [{"name": f"s{i}", "start": (0.03 * v).tolist()} for i, v in enumerate(tetra)],
    }
    assert plan(problem_from_table(table, ".")).forces["status"] == "optimal"

    def failing(*args, **kwargs):
        raise SolverFailure("clarabel: returned forces violate the soc cone (3.5e-08)")

    monkeypatch.setattr(F, "optimize_forces", failing)
    r = plan(problem_from_table(table, "."))
    assert r.converged
    f = r.to_json()["forces"]
    assert f["status"] == "failed" and f["feasible"] is False and "3.5e-08" in f["message"]
    assert f["contacts"] == [] and f["method"] is None
    task = tmp_path / "load.json"
    task.write_text(json.dumps(table))
    out = tmp_path / "r.json"
    assert main(["solve", str(task), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["forces"]["status"] == "failed"
