"""The planner on the paper's examples, its stall certificate, and its bookkeeping."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import TASKS

from dexqp.errors import SolverFailure
from dexqp.geometry.analytic import InfiniteCylinder, Sphere
from dexqp.grasp.contact import primitive_wrenches
from dexqp.grasp.wrench_set import deficiency
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import Planner, plan
from dexqp.planning.problem import ContactModel, GraspProblem, SiteSpec, Task
from dexqp.solvers import gateway


def independent_deficiency(problem, positions):
    """Deficiencies recomputed from positions alone: the surface's own frame at each
    point, the primitive wrenches and the support function (no planner state)."""
    pts = [problem.surface.locate(p) for p in positions]
    W = primitive_wrenches(
        [p.position for p in pts],
        [p.normal for p in pts],
        [p.t1 for p in pts],
        [p.t2 for p in pts],
        problem.contact.friction,
        problem.contact.cone_edges,
        problem.center,
        problem.rho,
    )
    dp, dm = deficiency(W, problem.task.t_plus, problem.task.t_minus)
    return np.r_[dp, dm], pts


@pytest.fixture(scope="module")
def fig3_1():
    problem = load_task(TASKS / "fig3_1_single_site.toml")
    return problem, plan(problem)


@pytest.fixture(scope="module")
def fig3_2():
    problem = load_task(TASKS / "fig3_2_two_sites.toml")
    return problem, plan(problem)


def test_fig3_2_converges(fig3_2):
    problem, r = fig3_2
    assert r.status == "converged"
    assert np.all(r.deficiency <= 1e-6)
    d, _ = independent_deficiency(problem, r.positions())
    assert np.all(d <= 1e-6)
    # the fixed site has not moved
    np.testing.assert_allclose(r.positions()[0], problem.sites[0].start, atol=1e-15)


def test_fig3_1_stalls_on_top_of_the_cylinder(fig3_1):
    problem, r = fig3_1
    assert r.status == "stalled"
    p = r.positions()[0]
    # on the top of the cylinder (+y), pushing in -y with its full normal force
    assert np.degrees(np.arctan2(p[1], p[0])) == pytest.approx(90.0, abs=0.05)
    assert r.deficiency_minus[1] == 0.0  # Fy-: met
    assert r.deficiency_plus[1] == pytest.approx(0.5)  # a contact cannot pull
    assert "Fy+" in r.message and "relaxed" in r.message


def test_fig3_1_stall_is_a_local_minimum(fig3_1):
    """No small tangent move lowers the objective: 64 directions, 5 lengths, recomputed
    independently of the planner."""
    problem, r = fig3_1
    w = problem.task.weights
    d0, pts = independent_deficiency(problem, r.positions())
    phi0 = w @ d0**2
    assert phi0 == pytest.approx(r.objective, rel=1e-12)
    surf = problem.surface
    for ang in np.linspace(0, 2 * np.pi, 64, endpoint=False):
        for length in (1e-7, 1e-6, 1e-5, 1e-4, 1e-3):
            q = surf.move(pts[0], length * np.array([np.cos(ang), np.sin(ang)]))
            d, _ = independent_deficiency(problem, [q.position])
            assert w @ d**2 >= phi0 - 1e-9 * phi0


def test_sites_on_surface_and_frames(fig3_1, fig3_2):
    for problem, r in (fig3_1, fig3_2):
        data = r.to_json()
        for s in data["sites"]:
            p = np.array(s["position"])
            assert problem.surface.distance(p[None])[0] < 1e-9
            n, t1, t2 = (np.array(v) for v in (s["normal"], *s["tangents"]))
            np.testing.assert_allclose(np.cross(t1, t2), n, atol=1e-12)
            # infinite cylinder about z: n radial, t1 around the axis, t2 along it
            np.testing.assert_allclose(n, np.r_[p[:2] / 0.05, 0.0], atol=1e-9)
            np.testing.assert_allclose(t2, [0, 0, 1.0], atol=1e-12)


def test_history_and_monotone_objective(fig3_2):
    problem, r = fig3_2
    obj = [h.objective for h in r.history]
    assert r.history[0].kind == "start" and r.history[0].iteration == 0
    assert all(b < a for a, b in zip(obj, obj[1:]))
    np.testing.assert_allclose(r.history[-1].sites, r.positions())
    assert r.iterations >= len(r.history) - 1


def test_deterministic():
    problem = load_task(TASKS / "fig3_1_single_site.toml")
    a, b = plan(problem), plan(problem)
    np.testing.assert_array_equal(a.positions(), b.positions())
    assert [h.objective for h in a.history] == [h.objective for h in b.history]


def test_max_iterations_status():
    problem = load_task(TASKS / "fig3_2_two_sites.toml").with_settings(max_iterations=1)
    r = plan(problem)
    assert r.status == "max_iterations" and r.iterations == 1
    assert "iteration limit" in r.message


def test_both_pair_types_appear_on_the_cylinder():
    """From different starts the migrating site of Figure 3-2 ends near-antipodal
    (with an axial offset) or at 90 degrees to the fixed one."""
    base = load_task(TASKS / "fig3_2_two_sites.toml")
    angles = []
    for th, z in ((160, 0.02), (150, 0.0)):
        t = np.radians(th)
        sites = (base.sites[0], SiteSpec("migrating", (0.05 * np.cos(t), 0.05 * np.sin(t), z)))
        r = plan(replace(base, sites=sites))
        assert r.converged
        p = r.positions()[1]
        angles.append(abs(np.degrees(np.arctan2(p[1], p[0]))))
    assert angles[0] == pytest.approx(180, abs=2)
    assert angles[1] == pytest.approx(90, abs=0.5)


def test_multistart_is_deterministic_and_never_worse():
    cyl = InfiniteCylinder(0.05)
    problem = GraspProblem(
        cyl,
        Task(0.5),
        ContactModel(0.5, 4),
        (SiteSpec("a", (0.05, 0, 0), True), SiteSpec("b", (0.0, 0.05, 0.03))),
    ).with_settings(guidance="off")  # multistart of the local migration
    single = plan(problem)
    multi = plan(problem.with_settings(multistart=4, seed=1))
    assert len(multi.starts) == 5 and sum(s["chosen"] for s in multi.starts) == 1
    assert multi.objective <= single.objective
    again = plan(problem.with_settings(multistart=4, seed=1))
    np.testing.assert_array_equal(multi.positions(), again.positions())


def test_solver_failure_is_reported_not_raised(monkeypatch):
    def broken(*args, **kwargs):
        raise SolverFailure("QP backend clarabel found no solution")

    monkeypatch.setattr("dexqp.solvers.gateway.solve_qp", broken)
    problem = load_task(TASKS / "fig3_2_two_sites.toml")
    r = plan(problem)
    assert r.status == "stalled"
    assert "found no solution" in r.message


@pytest.mark.skipif("daqp" not in gateway.available_solvers(), reason="needs daqp")
def test_fallback_backend_policy(monkeypatch):
    """planner.fallback_solver: each failed step is solved by the fallback instead."""
    real = gateway.solve_qp

    def clarabel_broken(P, q, G, h, lb, ub, solver, **kw):
        if solver == "clarabel":
            raise SolverFailure("QP backend clarabel found no solution (injected)")
        return real(P, q, G, h, lb, ub, solver, **kw)

    monkeypatch.setattr("dexqp.solvers.gateway.solve_qp", clarabel_broken)
    problem = load_task(TASKS / "fig3_2_two_sites.toml").with_settings(fallback_solver="daqp")
    r = plan(problem)
    assert r.converged
    assert "fallback backend daqp" in r.message


def test_four_free_sites_on_a_sphere_converge():
    s = Sphere(0.04)
    starts = [(0.04, 0.0, 0.01), (-0.03, 0.02, 0.0), (0.0, -0.04, -0.01), (0.0, 0.01, 0.04)]
    problem = GraspProblem(
        s,
        Task(0.5),
        ContactModel(0.5, 4),
        tuple(SiteSpec(f"s{i}", p) for i, p in enumerate(starts)),
    )
    r = plan(problem)
    assert r.converged, r.message
    d, _ = independent_deficiency(problem, r.positions())
    assert np.all(d <= 1e-6)


def test_objective_matches_weighted_sum():
    problem = load_task(TASKS / "fig3_1_single_site.toml")
    planner = Planner(problem)
    pts = [problem.surface.locate(s.start) for s in problem.sites]
    d, _ = independent_deficiency(problem, [p.position for p in pts])
    assert planner.objective(pts) == pytest.approx(problem.task.weights @ d**2, rel=1e-14)


def test_polishing_stops_when_the_window_gains_less_than_its_tolerance():
    from dexqp.planning.result import HistoryEntry
    from dexqp.planning.strategies import POLISH_TOL, POLISH_WINDOW, Polishing

    def history(gain):  # merit (objective 0 + error) falling by `gain` per step, relative
        errors = [1.0 * (1 - gain) ** i for i in range(POLISH_WINDOW + 1)]
        return [
            HistoryEntry(i, 0.0, 0.0, 0.0, np.zeros((1, 3)), "qp", None, e)
            for i, e in enumerate(errors)
        ]

    small = 0.5 * POLISH_TOL / POLISH_WINDOW  # the window gains about POLISH_TOL / 2
    assert Polishing.done(history(small))
    assert not Polishing.done(history(4 * POLISH_TOL / POLISH_WINDOW))
    assert not Polishing.done(history(small)[:POLISH_WINDOW])  # too short a history


def test_closure_phase_raises_the_targets_then_stalls():
    """Two antipodal hard contacts on a diagonal meet small thresholds without force
    closure (no moment about their line): the phase raises every target by 0.25, 0.5, 1
    times the largest threshold, then stalls."""
    from dexqp.planning.state import PlanContext, evaluate
    from dexqp.planning.strategies import CLOSURE_BOOSTS, ClosurePhase, Verdict

    s = Sphere(0.05)
    diagonal = 0.05 * np.ones(3) / np.sqrt(3)
    problem = GraspProblem(
        s,
        Task(0.05),
        ContactModel(0.5, 4),
        (SiteSpec("a", tuple(diagonal)), SiteSpec("b", tuple(-diagonal))),
    )
    ctx = PlanContext.from_problem(problem)
    pts = [s.locate(np.array(p.start)) for p in problem.sites]
    state = evaluate(ctx, pts, None, ctx.thresholds, 1e-3, "start")
    assert state.thresholds_met
    phase = ClosurePhase(ctx)
    for boost in CLOSURE_BOOSTS:
        state = phase.finish(state)
        np.testing.assert_allclose(state.targets, ctx.thresholds + boost * 0.05)
        assert state.radius == problem.settings.trust_region * problem.rho
        assert phase.reached_on_the_way(state) is False
    verdict = phase.finish(state)
    assert isinstance(verdict, Verdict) and verdict.status == "stalled"
    assert "not in force closure" in verdict.note
    assert phase.search_exhausted(state).status == "stalled"
