"""``dexqp compare``: plan one task with every backend and compare the answers.

For each backend the whole task is planned ``repeat`` times; a record keeps its status,
steps, the median time of one step's backend solve (every QP of the runs, rejected steps
included, from :func:`dexqp.solvers.recording`), the median whole-plan time, the final
objective Phi [N^2] and the largest distance between its final sites and the reference
backend's,

    max_site_deviation_m = max_i |p_i - p_i^ref|                                   [m]

A backend agrees when it ends with the reference's status, ``max_site_deviation_m <=
site_tol`` (1e-3 m) and ``|Phi - Phi^ref| <= objective_tol`` (1e-5 N^2); otherwise the
record says why. A backend that raises is recorded with status "failed", never crashed
on. The JSON form is docs/definitions.md's ``dexqp.compare/1``.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dexqp import limits as L
from dexqp.errors import InputError, SolverFailure, SolverNotFound
from dexqp.io.output import check_output, write_json_atomic
from dexqp.solvers import all_solvers, check_solver, recording

SCHEMA = "dexqp.compare/1"
SITE_TOL = 1e-3  # [m]
OBJECTIVE_TOL = 1e-5  # [N^2]


@dataclass(frozen=True)
class CompareRecord:
    """One backend's plans of the task.

    Attributes:
        solver: backend name.
        status: the plan's status, or "failed" when planning raised.
        steps: step QPs of the (last) plan; 0 when failed.
        median_step_solve_s: median backend time of one step QP [s] (nan when none).
        total_s: median whole-plan wall time over the repeats [s] (nan when failed).
        objective: final objective [N^2] (nan when failed).
        max_site_deviation_m: largest distance to the reference's final sites [m]
            (nan when failed).
        agrees: same status, sites within site_tol and objective within objective_tol.
        reason: why it does not agree ("" when it does).
        qp_failures: step QPs the backend failed (the planner shrinks its region and
            retries; five in a row stall the plan).
        step_solve_times_s: every step QP's backend time [s], of the second run when
            repeat >= 2 (the first pays imports and cvxpy's compilation), else the first.
        message: the plan's one-line message.
    """

    solver: str
    status: str
    steps: int
    median_step_solve_s: float
    total_s: float
    objective: float
    max_site_deviation_m: float
    agrees: bool
    reason: str = ""
    qp_failures: int = 0
    step_solve_times_s: tuple[float, ...] = field(default_factory=tuple)
    message: str = ""

    def to_json(self) -> dict:
        def num(v):
            return None if v is None or not np.isfinite(v) else float(v)

        return {
            "solver": self.solver,
            "status": self.status,
            "steps": int(self.steps),
            "median_step_solve_s": num(self.median_step_solve_s),
            "total_s": num(self.total_s),
            "objective": num(self.objective),
            "max_site_deviation_m": num(self.max_site_deviation_m),
            "agrees": bool(self.agrees),
            "reason": self.reason,
            "qp_failures": int(self.qp_failures),
            "step_solve_times_s": [float(t) for t in self.step_solve_times_s],
            "message": self.message,
        }


@dataclass(frozen=True)
class CompareResult:
    """All backends' records; ``reference`` names the backend the others are measured
    against."""

    task: str
    reference: str
    records: tuple[CompareRecord, ...]
    repeat: int = 1

    @property
    def all_agree(self) -> bool:
        return all(r.agrees for r in self.records)

    def record(self, solver: str) -> CompareRecord:
        """The record of ``solver`` (KeyError if it was not compared)."""
        for r in self.records:
            if r.solver == solver:
                return r
        raise KeyError(solver)

    def to_json(self) -> dict:
        return {
            "schema": SCHEMA,
            "task": self.task,
            "reference": self.reference,
            "repeat": self.repeat,
            "site_tolerance_m": SITE_TOL,
            "objective_tolerance": OBJECTIVE_TOL,
            "records": [r.to_json() for r in self.records],
        }

    def table(self) -> str:
        """The terminal table: one row per backend, disagreements flagged."""
        head = (
            "solver",
            "status",
            "steps",
            "step solve [ms]",
            "plan [ms]",
            "objective",
            "site dev [m]",
            "agrees",
        )
        rows = [head]
        for r in self.records:
            rows.append(
                (
                    r.solver + (" *" if r.solver == self.reference else ""),
                    r.status,
                    str(r.steps),
                    _fmt(r.median_step_solve_s * 1e3, ".3f"),
                    _fmt(r.total_s * 1e3, ".1f"),
                    _fmt(r.objective, ".4g"),
                    _fmt(r.max_site_deviation_m, ".1e"),
                    "yes" if r.agrees else "NO",
                )
            )
        widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
        lines = [
            f"{L.shorten(self.task)}: {len(self.records)} backends, reference {self.reference} (*)"
        ]
        for k, row in enumerate(rows):
            lines.append(
                "  ".join(
                    c.rjust(w) if k and i > 1 else c.ljust(w)
                    for i, (c, w) in enumerate(zip(row, widths))
                ).rstrip()
            )
            if k == 0:
                lines.append("  ".join("-" * w for w in widths))
        for r in self.records:
            if not r.agrees:
                lines.append(f"  {r.solver} disagrees: {r.reason}")
        verdict = "all backends agree" if self.all_agree else "backends disagree"
        lines.append(f"{verdict} (sites within {SITE_TOL:g} m, objective within {OBJECTIVE_TOL:g})")
        return "\n".join(lines)


def _fmt(v: float, spec: str) -> str:
    return "-" if v is None or not np.isfinite(v) else format(v, spec)


@dataclass(frozen=True)
class _Run:
    result: object | None
    error: str
    times: tuple[float, ...]
    qp_failures: int
    total_s: float


def _run(problem, solver: str, repeat: int) -> _Run:
    """Plan ``problem`` with ``solver`` ``repeat`` times; never raises."""
    from dexqp.planning.planner import plan

    p = problem.with_solver(solver)
    totals, result, timed_log = [], None, None
    for k in range(repeat):
        try:
            with recording() as log:
                t0 = time.perf_counter()
                result = plan(p, analyse=False)
                totals.append(time.perf_counter() - t0)
        except Exception as exc:  # a backend may break the plan in any way: record it
            return _Run(None, f"{type(exc).__name__}: {' '.join(str(exc).split())}", (), 0, np.nan)
        if k == 0:
            fails = sum(isinstance(e, SolverFailure) for e in log)
        if k == 0 or k == 1:  # the second run's steps are timed: the first pays imports
            timed_log = log
    times = tuple(e.solve_time_s for e in timed_log if not isinstance(e, SolverFailure))
    return _Run(result, "", times, fails, statistics.median(totals))


def compare(
    problem,
    solvers=None,
    repeat: int = 3,
    reference: str | None = None,
    site_tol: float = SITE_TOL,
    objective_tol: float = OBJECTIVE_TOL,
) -> CompareResult:
    """Plan ``problem`` (a :class:`dexqp.planning.problem.GraspProblem`) with each backend.

    Args:
        solvers: backend names (default: every installed backend and cvxpy route).
        repeat: whole-plan runs per backend (total_s is their median).
        reference: the backend the others are compared with (default: clarabel if
            installed, else the first of ``solvers``); planned even if not in ``solvers``.

    Raises:
        SolverNotFound: a name that is not an installed backend (nothing is planned).
    """
    names = list(all_solvers() if solvers is None else solvers)
    if not names:
        raise InputError("--solvers", "at least one backend name", "")
    repeat = L.COMPARE_REPEAT.check("--repeat", repeat)
    for name in names:
        check_solver(name)
    if reference is None:
        reference = "clarabel" if "clarabel" in all_solvers() else names[0]
    check_solver(reference)
    runs = {name: _run(problem, name, repeat) for name in names}
    ref = runs.get(reference) or _run(problem, reference, 1)
    ref_pos = ref.result.positions() if ref.result is not None else None
    records = []
    for name in names:
        run = runs[name]
        if run.result is None:
            records.append(
                CompareRecord(
                    name,
                    "failed",
                    0,
                    np.nan,
                    np.nan,
                    np.nan,
                    np.nan,
                    False,
                    f"planning failed: {run.error}",
                    run.qp_failures,
                    (),
                    run.error,
                )
            )
            continue
        r = run.result
        reasons = []
        if ref_pos is None:
            dev = np.nan
            reasons.append(f"reference {reference} failed: {ref.error}")
        else:
            dev = float(np.max(np.linalg.norm(r.positions() - ref_pos, axis=1)))
            if r.status != ref.result.status:
                reasons.append(f"status {r.status}, reference {ref.result.status}")
            if not dev <= site_tol:
                reasons.append(f"final sites {dev:.2e} m from the reference's (> {site_tol:g})")
            dobj = abs(r.objective - ref.result.objective)
            if not dobj <= objective_tol:
                reasons.append(f"objective differs by {dobj:.2e} (> {objective_tol:g})")
        if run.qp_failures and reasons:
            reasons.append(f"{run.qp_failures} step QPs failed ({r.message})")
        med = statistics.median(run.times) if run.times else np.nan
        records.append(
            CompareRecord(
                name,
                r.status,
                r.iterations,
                med,
                run.total_s,
                r.objective,
                dev,
                not reasons,
                "; ".join(reasons),
                run.qp_failures,
                run.times,
                r.message,
            )
        )
    task = str(problem.source or problem.name)
    return CompareResult(task, reference, tuple(records), repeat)


def plot_compare(result: CompareResult, path) -> None:
    """Box plot of every step QP's backend solve time [ms] per backend (log scale)."""
    from dexqp.io.plotting import require_matplotlib, save_figure

    plt = require_matplotlib()
    recs = [r for r in result.records if r.step_solve_times_s]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(recs) + 2), 4.5))
    data = [np.asarray(r.step_solve_times_s) * 1e3 for r in recs]
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(recs) + 1))
    ax.set_xticklabels(
        [r.solver + ("" if r.agrees else " (!)") for r in recs], rotation=35, ha="right"
    )
    ax.set_yscale("log")
    ax.set_ylabel("backend time per step QP [ms]")
    ax.set_title(f"{Path(result.task).name}: time per step per backend")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    save_figure(fig, path, 120)


def run_cli(args) -> int:
    """``dexqp compare TASK [--solvers a,b] [--repeat N] [--json OUT] [--plot OUT.png]``:
    0 all agree, 1 a backend disagrees or fails (InputError, exit 2, for bad input)."""
    from dexqp.io.taskfile import load_task

    solvers = None
    if args.solvers is not None:
        solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
        for name in solvers:  # before loading or planning anything
            try:
                check_solver(name)
            except SolverNotFound as exc:
                raise SolverNotFound("--solvers", exc.expected, exc.got) from None
    if args.json:
        check_output(args.json, [args.task])
    if args.plot:
        from dexqp.io.plotting import check_plot_output

        check_plot_output(args.plot, [args.task, args.json])
    problem = load_task(args.task)
    result = compare(problem, solvers=solvers, repeat=args.repeat)
    if args.json:
        write_json_atomic(args.json, result.to_json())
        args.written.append(args.json)
    if args.plot:
        plot_compare(result, args.plot)
        args.written.append(args.plot)
    print(result.table())
    return 0 if result.all_agree else 1
