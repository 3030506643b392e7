"""Force closure in the convergence test, the metrics and forces blocks of a result,
soft contacts in the planner, and the [load] section."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import TASKS

from dexqp.grasp.contact import wrenches_at
from dexqp.io.cli import main
from dexqp.io.taskfile import load_task
from dexqp.planning.planner import plan

#: the keys of the result contract's metrics block (docs/definitions.md)
METRIC_KEYS = (
    "force_closure",
    "epsilon_l1",
    "epsilon_linf",
    "volume",
    "min_singular_value",
    "isotropy",
)


def test_two_hard_contacts_never_reach_closure():
    """Fig 3-2 with the requirement on: the thresholds are met, closure is not."""
    problem = load_task(TASKS / "fig3_2_two_sites.toml").with_settings(require_force_closure=True)
    r = plan(problem)
    assert r.status == "stalled"
    assert np.all(r.deficiency <= 1e-6)  # the thresholds are met ...
    assert not r.metrics.force_closure and r.metrics.rank == 5  # ... closure is not
    assert "force closure" in r.message


def test_fig3_2_file_switches_closure_off_and_converges():
    problem = load_task(TASKS / "fig3_2_two_sites.toml")
    assert problem.settings.require_force_closure is False
    assert "require_force_closure = false" in (TASKS / "fig3_2_two_sites.toml").read_text()
    r = plan(problem)
    assert r.converged and not r.metrics.force_closure


def test_soft_fig3_2_reaches_closure():
    problem = load_task(TASKS / "fig3_2_soft.toml")
    assert problem.settings.require_force_closure
    r = plan(problem)
    assert r.converged and r.metrics.force_closure
    assert r.metrics.epsilon_l1 > 0 and r.metrics.rank == 6
    data = r.to_json()
    assert data["metrics"]["contact_model"] == "soft"
    assert data["model"]["torsional_friction"] == pytest.approx(0.005)


def test_soft_wrench_derivatives_match_finite_differences():
    problem = load_task(TASKS / "fig3_2_soft.toml")
    s = problem.surface
    p = s.locate([-0.03, 0.04, 0.01])
    gamma, h = 0.005, 1e-7
    W, dW = wrenches_at([p], 0.5, 4, np.zeros(3), 0.05, True, gamma)
    assert W.shape == (1, 8, 6)
    for a in range(2):
        e = np.zeros(2)
        e[a] = h
        Wf, _ = wrenches_at([s.move(p, e)], 0.5, 4, np.zeros(3), 0.05, False, gamma)
        Wb, _ = wrenches_at([s.move(p, -e)], 0.5, 4, np.zeros(3), 0.05, False, gamma)
        np.testing.assert_allclose((Wf - Wb) / (2 * h), dW[..., a], atol=1e-6)
    # the moment about the normal: +-gamma / rho on top of the hard-contact wrenches
    Wh, _ = wrenches_at([p], 0.5, 4, np.zeros(3), 0.05, False)
    np.testing.assert_allclose(
        W[0, 0::2, 3:] - Wh[0, :, 3:], np.tile(gamma / 0.05 * p.normal, (4, 1)), atol=1e-15
    )


def test_examples_final_metrics_in_json(tmp_path):
    for name in ("utah_mit_sphere.toml", "utah_mit_mesh.toml", "fig3_2_soft.toml"):
        out = tmp_path / "r.json"
        assert main(["solve", str(TASKS / name), "--json", str(out), "--quiet"]) == 0
        m = json.loads(out.read_text())["metrics"]
        for key in METRIC_KEYS:
            assert key in m
        assert m["force_closure"] is True and m["epsilon_l1"] > 0


def test_load_forces_balance_and_respect_the_cone(tmp_path):
    out = tmp_path / "r.json"
    assert main(["solve", str(TASKS / "utah_mit_sphere.toml"), "--json", str(out), "--quiet"]) == 0
    r = json.loads(out.read_text())
    f = r["forces"]
    assert f["status"] == "optimal" and f["cone"] == "soc"
    w_ext = np.array(f["external_wrench"])
    np.testing.assert_allclose(w_ext, [0, 0, -0.2 * 9.81, 0, 0, 0], atol=1e-12)
    c = np.array(r["model"]["center_of_mass"])
    total = w_ext.copy()
    mu = r["model"]["friction"]
    for contact, site in zip(f["contacts"], r["sites"]):
        assert contact["site"] == site["name"]
        force, p, n = (np.array(v) for v in (contact["force"], site["position"], site["normal"]))
        total += np.r_[force, np.cross(p - c, force)]
        fn = -force @ n
        assert fn >= -1e-9
        assert np.linalg.norm(force + fn * n) <= mu * fn + 1e-8
    np.testing.assert_allclose(total, 0.0, atol=1e-8)  # G f + w_ext = 0
    assert f["torques_within_limits"] is True
    assert set(f["joint_torques"]) == {"index", "middle", "ring", "thumb"}


def test_infeasible_load_is_reported_with_a_certificate(tmp_path):
    task = tmp_path / "t.toml"
    text = (TASKS / "fig3_1_single_site.toml").read_text()
    task.write_text(text + "\n[load]\nmass = 0.1\ngravity_direction = [1.0, 0.0, 0.0]\n")
    out = tmp_path / "r.json"
    assert main(["solve", str(task), "--json", str(out), "--quiet"]) == 1  # stalled task
    f = json.loads(out.read_text())["forces"]
    assert f["feasible"] is False and f["status"] == "infeasible"
    assert f["certificate"] is not None and f["contacts"] == []


@pytest.mark.parametrize(
    "extra,key",
    [
        ("[load]\nmass = -1\n", "load.mass"),
        ("[load]\nweight = 1\n", "load.weight"),
        ('[load]\ncone = "round"\n', "load.cone"),
        ("[load]\ngravity_direction = [0, 0, 0]\n", "load.gravity_direction"),
        ("[load]\nmargin = 1.5\n", "load.margin"),
    ],
)
def test_bad_load_exits_2(tmp_path, capsys, extra, key):
    task = tmp_path / "t.toml"
    task.write_text((TASKS / "fig3_2_two_sites.toml").read_text() + "\n" + extra)
    assert main(["solve", str(task)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]


def test_metrics_command_on_result_and_task(tmp_path, capsys):
    res = tmp_path / "r.json"
    assert main(["solve", str(TASKS / "fig3_2_soft.toml"), "--json", str(res), "--quiet"]) == 0
    capsys.readouterr()
    out = tmp_path / "m.json"
    assert main(["metrics", str(res), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "final sites" in text and "force closure       yes" in text
    m = json.loads(out.read_text())
    saved = json.loads(res.read_text())["metrics"]
    for key in METRIC_KEYS:
        assert m[key] == pytest.approx(saved[key], rel=1e-9, abs=1e-12)
    assert main(["metrics", str(TASKS / "fig3_2_two_sites.toml")]) == 0
    assert "start sites" in capsys.readouterr().out


def test_metrics_command_bad_input(tmp_path, capsys):
    bad = tmp_path / "x.json"
    bad.write_text("{broken")
    assert main(["metrics", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "valid JSON" in err[0]
    wrong = tmp_path / "w.json"
    wrong.write_text(json.dumps({"schema": "dexqp.result/1", "sites": "no"}))
    assert main(["metrics", str(wrong)]) == 2
    assert "expected" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["ellipsoid", "cylinder"])
def test_closure_phase_reaches_closure(kind):
    """Four sites on one side (azimuths 0-180 deg) meet every threshold of 0.5 without
    force closure; the closure phase raises the targets until they are in closure."""
    from dexqp.geometry.analytic import CappedCylinder, Ellipsoid
    from dexqp.planning.problem import ContactModel, GraspProblem, PlannerSettings, SiteSpec, Task

    surface = Ellipsoid([0.05, 0.035, 0.025]) if kind == "ellipsoid" else CappedCylinder(0.03, 0.1)

    def at(az, el):
        az, el = np.radians(az), np.radians(el)
        return 0.05 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])

    sites = tuple(
        SiteSpec(f"s{i}", tuple(at(a, e)))
        for i, (a, e) in enumerate(((0, 30), (60, -30), (120, 30), (180, -30)))
    )
    problem = GraspProblem(
        surface,
        Task(0.5, min_epsilon=0.0, hold=0.0),  # the closure phase alone
        ContactModel(0.5, 4),
        sites,
        PlannerSettings(max_start_distance=1.0, guidance="off"),  # the local closure phase
    )
    from dexqp.planning.analysis import site_metrics
    from dexqp.planning.starts import project_starts

    start = site_metrics(problem, project_starts(problem))
    assert max(start.deficiency_positive + start.deficiency_negative) <= 1e-6
    assert not start.force_closure  # met, but not in closure at the start
    r = plan(problem)
    assert r.converged and r.metrics.force_closure
    assert np.all(r.deficiency <= 1e-6)
    assert "force closure reached after raising every threshold" in r.message
    off = plan(problem.with_settings(require_force_closure=False))
    assert off.converged and off.iterations == 0  # without the requirement: done at once


def test_result_file_metrics_are_the_metrics_of_the_final_sites(tmp_path):
    from dexqp.errors import InputError
    from dexqp.io.result_files import metrics_of_result_json, result_contacts
    from dexqp.planning.analysis import site_metrics

    problem = load_task(TASKS / "fig3_2_soft.toml")
    r = plan(problem, analyse=False)
    data = json.loads(json.dumps(r.to_json()))  # through JSON text, as a file would
    contacts = result_contacts(data["sites"])
    np.testing.assert_array_equal(contacts.positions, r.positions())
    np.testing.assert_array_equal(contacts.t2, np.stack([s.t2 for s in r.sites]))
    assert metrics_of_result_json(data) == site_metrics(problem, r.sites)
    data["sites"][1]["normal"] = [0.0, 1.0]  # a 2-vector: not a site frame
    with pytest.raises(InputError, match="r.json: sites"):
        metrics_of_result_json(data, "r.json")
    data["sites"][1]["normal"] = [0.0, float("nan"), 1.0]
    with pytest.raises(InputError, match=r"r.json: sites\[1\]\.normal\[1\]: .*got nan"):
        metrics_of_result_json(data, "r.json")


def test_result_constructors_build_the_same_values():
    from dexqp.planning.result import HistoryEntry, Timing, signed_pair

    problem = load_task(TASKS / "fig3_2_two_sites.toml")
    r = plan(problem, analyse=False)
    first = r.history[0]
    again = HistoryEntry.start(first.objective, r.sites, first.q, first.manipulability_error)
    assert again.kind == "start" and again.iteration == 0 and again.step_norm == 0.0
    np.testing.assert_array_equal(again.sites, r.positions())
    entry = HistoryEntry.at(3, 1.5, 2e-3, 1e-4, r.sites, "search")
    assert (entry.iteration, entry.objective, entry.step_norm, entry.kind) == (
        3,
        1.5,
        2e-3,
        "search",
    )
    t = Timing.combined(2.0, [Timing(1.0, 0.25, 0.5), Timing(0.5, 0.125, 0.0625)])
    assert (t.total_s, t.qp_solve_s, t.qp_build_s) == (2.0, 0.375, 0.5625)
    out = r.to_json()
    assert out["model"] == r.model_json() and out["sites"] == r.sites_json()
    assert out["task"] == {
        **signed_pair(problem.task.t_plus, problem.task.t_minus),
        "directions": "axes",
        "direction_count": 12,
        "direction_thresholds": [],
        "ellipsoid": None,
        "min_epsilon": 0.0,
        "hold": problem.task.hold,
    }
    assert out["model"]["friction"] == problem.contact.friction
    rec = r.start_record(2, True)
    assert rec["start"] == 2 and rec["chosen"] and rec["final_sites"] == r.positions().tolist()
    multi = r.with_starts([rec], t)
    assert multi.starts == (rec,) and multi.timing is t and multi.sites is r.sites
    done = r.with_analysis("m", {"cone": "soc"})
    assert done.metrics == "m" and done.forces == {"cone": "soc"} and r.metrics is None
