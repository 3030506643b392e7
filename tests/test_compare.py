"""``dexqp compare``: one record per backend with the dexqp.compare/1 fields, exit statuses,
failures recorded rather than crashed on, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import BACKENDS, FIG32, run_cli

import dexqp.planning.planner
import dexqp.planning.step
import dexqp.solvers.gateway
from dexqp.errors import SolverFailure, SolverNotFound
from dexqp.io.cli import main
from dexqp.io.compare import SCHEMA, compare
from dexqp.io.taskfile import load_task
from dexqp.solvers import all_solvers, solve_qp

RECORD_KEYS = {
    "solver",
    "status",
    "steps",
    "median_step_solve_s",
    "total_s",
    "objective",
    "max_site_deviation_m",
    "agrees",
}
FAST = [b for b in ("clarabel", "quadprog", "daqp", "proxqp") if b in BACKENDS]

needs_clarabel = pytest.mark.skipif("clarabel" not in BACKENDS, reason="needs clarabel")


@needs_clarabel
def test_compare_json_has_one_record_per_backend(tmp_path, capsys):
    out = tmp_path / "c.json"
    rc = main(["compare", str(FIG32), "--json", str(out), "--repeat", "1"])
    data = json.loads(out.read_text())
    assert data["schema"] == SCHEMA == "dexqp.compare/1"
    assert data["task"].endswith("fig3_2_two_sites.toml")
    assert data["reference"] == "clarabel"
    assert [r["solver"] for r in data["records"]] == all_solvers()
    for r in data["records"]:
        assert RECORD_KEYS <= set(r)
        assert isinstance(r["agrees"], bool)
        if r["status"] != "failed":
            assert r["steps"] >= 1 and r["total_s"] > 0 and r["median_step_solve_s"] > 0
            assert r["max_site_deviation_m"] >= 0
        if not r["agrees"]:
            assert r["reason"]
    ref = next(r for r in data["records"] if r["solver"] == "clarabel")
    assert ref["agrees"] and ref["max_site_deviation_m"] == 0.0
    # exit status: 0 exactly when every backend agrees
    assert rc == (0 if all(r["agrees"] for r in data["records"]) else 1)
    table = capsys.readouterr().out
    for r in data["records"]:
        assert r["solver"] in table
        if not r["agrees"]:
            assert f"{r['solver']} disagrees" in table


@needs_clarabel
def test_agreeing_backends_exit_0(tmp_path, capsys):
    rc = main(["compare", str(FIG32), "--solvers", ",".join(FAST), "--repeat", "2"])
    assert rc == 0
    assert "all backends agree" in capsys.readouterr().out


@needs_clarabel
def test_a_backend_failing_mid_plan_is_recorded_and_exits_1(monkeypatch, capsys):
    """A backend whose step QPs fail from the second on: the planner stalls, compare
    records the stalled status and the failures, and the exit status is 1."""
    other = next(b for b in FAST if b != "clarabel")
    calls = {"n": 0}

    def flaky(P, q, G, h, lb, ub, solver, **kw):
        if solver == other:
            calls["n"] += 1
            if calls["n"] > 1:
                raise SolverFailure(f"QP backend {solver} found no solution (injected)")
        return solve_qp(P, q, G, h, lb, ub, solver, **kw)

    monkeypatch.setattr(dexqp.solvers.gateway, "solve_qp", flaky)
    rc = main(["compare", str(FIG32), "--solvers", f"clarabel,{other}", "--repeat", "1"])
    assert rc == 1
    out = capsys.readouterr().out
    assert f"{other} disagrees" in out and "backends disagree" in out


@needs_clarabel
def test_a_backend_that_raises_is_recorded_as_failed(monkeypatch):
    other = next(b for b in FAST if b != "clarabel")
    real_plan = dexqp.planning.planner.plan

    def plan(problem, **kw):
        if problem.solver == other:
            raise RuntimeError("backend exploded\nwith a second line")
        return real_plan(problem, **kw)

    monkeypatch.setattr(dexqp.planning.planner, "plan", plan)
    res = compare(load_task(FIG32), solvers=["clarabel", other], repeat=1)
    rec = res.record(other)
    assert rec.status == "failed" and not rec.agrees
    assert "RuntimeError: backend exploded with a second line" in rec.reason
    assert not res.all_agree and res.record("clarabel").agrees
    js = res.to_json()["records"][1]
    assert js["objective"] is None and js["total_s"] is None
    json.dumps(res.to_json(), allow_nan=False)


@needs_clarabel
def test_python_api_tolerances_and_reference():
    """The reference may be outside ``solvers``; a site tolerance below the backends'
    differences (they agree to ~1e-6 m, not 1e-15 m) flags them with the reason."""
    other = next(b for b in FAST if b != "clarabel")
    res = compare(load_task(FIG32), solvers=[other], repeat=1, reference="clarabel")
    assert res.reference == "clarabel" and [r.solver for r in res.records] == [other]
    rec = res.records[0]
    assert rec.agrees and 0 <= rec.max_site_deviation_m <= 1e-3
    tight = compare(load_task(FIG32), solvers=[other], repeat=1, site_tol=1e-15)
    if tight.records[0].max_site_deviation_m > 1e-15:
        assert not tight.all_agree and "final sites" in tight.records[0].reason
    assert np.isfinite(rec.median_step_solve_s) and len(rec.step_solve_times_s) == rec.steps


def test_unknown_solver_exits_2_with_one_line():
    status, stdout, stderr = run_cli("compare", FIG32, "--solvers", "nosuch")
    assert status == 2
    assert stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dexqp: error: --solvers:")
    assert "'nosuch'" in lines[0] and all(repr(b) in lines[0] for b in BACKENDS)


def test_bad_repeat_exits_2(capsys):
    assert main(["compare", str(FIG32), "--repeat", "0", "--solvers", BACKENDS[0]]) == 2
    assert "--repeat" in capsys.readouterr().err
    with pytest.raises(SolverNotFound):
        compare(load_task(FIG32), solvers=["nosuch"])


@needs_clarabel
def test_plot_is_written(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "times.png"
    rc = main(
        ["compare", str(FIG32), "--solvers", ",".join(FAST), "--repeat", "1", "--plot", str(out)]
    )
    assert rc == 0 and out.stat().st_size > 1000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_solvers_command_lists_kinds(capsys):
    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    for b in BACKENDS:
        assert b in out
    assert "kind" in out.splitlines()[0]
