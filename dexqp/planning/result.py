"""Results of a plan, as dataclasses that serialise to the JSON contract of docs/definitions.md."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from dexqp.geometry.surface import SurfacePoint
from dexqp.grasp.wrench_set import direction_names
from dexqp.limits import finite_json
from dexqp.planning.problem import GraspProblem

SCHEMA = "dexqp.result/1"
STATUSES = ("converged", "stalled", "max_iterations", "infeasible")


def _positions(points) -> np.ndarray:
    """(n, 3) positions [m] of SurfacePoints."""
    return np.stack([p.position for p in points])


def signed_pair(plus, minus) -> dict:
    """The contract's ``{"positive": [..], "negative": [..]}`` block of two (6,) vectors."""
    return {"positive": np.asarray(plus).tolist(), "negative": np.asarray(minus).tolist()}


@dataclass(frozen=True)
class HistoryEntry:
    """One accepted state of the plan (entry 0 is the start).

    Attributes:
        iteration: number of step QPs solved when this state was reached.
        objective: weighted sum of squared deficiencies [N^2].
        step_norm: the step that led here [m]: max |ds| over the free sites' tangent
            coordinates for a QP step, the move length for a search step (0 at the start).
        solve_time_s: backend time of that step's QP [s].
        sites: (n, 3) site positions [m].
        kind: "start", "qp" (a QP step) or "search" (a pattern-search step at a kink).
        q: the hand's configuration (7 + m,) with a hand, else None.
        manipulability_error: lambda_m |r|^2 with a hand, else None.
    """

    iteration: int
    objective: float
    step_norm: float
    solve_time_s: float
    sites: np.ndarray
    kind: str = "qp"
    q: np.ndarray | None = None
    manipulability_error: float | None = None

    @classmethod
    def at(
        cls,
        iteration: int,
        objective: float,
        step_norm: float,
        solve_time_s: float,
        points,
        kind: str = "qp",
        q: np.ndarray | None = None,
        manipulability_error: float | None = None,
    ) -> HistoryEntry:
        """The entry of the state with sites ``points`` (SurfacePoints; their positions are
        recorded)."""
        return cls(
            iteration,
            float(objective),
            float(step_norm),
            float(solve_time_s),
            _positions(points),
            kind,
            q,
            manipulability_error,
        )

    @classmethod
    def start(
        cls,
        objective: float,
        points,
        q: np.ndarray | None = None,
        manipulability_error: float | None = None,
    ) -> HistoryEntry:
        """Entry 0: the start state (no step, no solve)."""
        return cls.at(0, objective, 0.0, 0.0, points, "start", q, manipulability_error)

    def to_json(self) -> dict:
        out = {
            "iteration": self.iteration,
            "objective": self.objective,
            "step_norm": self.step_norm,
            "solve_time_s": self.solve_time_s,
            "sites": np.asarray(self.sites).tolist(),
            "kind": self.kind,
        }
        if self.q is not None:
            out["q"] = np.asarray(self.q).tolist()
            out["manipulability_error"] = self.manipulability_error
        return out


@dataclass(frozen=True)
class Timing:
    """Wall times [s]: planning in total, in the QP backends and building the QPs; with
    global guidance also the object model's build (``model_s``, not part of
    ``total_s``), the selection of the start sets and the final stall certificate
    (``selection_s`` and ``certificate_s``, both part of ``total_s``)."""

    total_s: float
    qp_solve_s: float
    qp_build_s: float
    model_s: float = 0.0
    selection_s: float = 0.0
    certificate_s: float = 0.0

    @classmethod
    def combined(cls, total_s: float, timings) -> Timing:
        """The timing of several plans run in ``total_s`` [s]: their QP times summed."""
        timings = list(timings)
        return cls(
            total_s,
            sum(t.qp_solve_s for t in timings),
            sum(t.qp_build_s for t in timings),
        )

    def to_json(self) -> dict:
        return {
            "total_s": self.total_s,
            "qp_solve_s": self.qp_solve_s,
            "qp_build_s": self.qp_build_s,
            "model_s": self.model_s,
            "selection_s": self.selection_s,
            "certificate_s": self.certificate_s,
        }


@dataclass(frozen=True)
class PlanResult:
    """The outcome of planning one grasp problem.

    Attributes:
        problem: the problem solved.
        status: "converged", "stalled", "max_iterations" or "infeasible" (a threshold
            above its bound: no plan was run, the sites are the start sites).
        iterations: step QPs solved.
        sites: final local geometry of every site, in the problem's order.
        deficiency_plus, deficiency_minus: (6,) final delta+- [N].
        objective: final weighted sum of squared deficiencies [N^2].
        paper_residual_plus, paper_residual_minus: (6,) E(T+), E(T-) [N] (the canonical
            basis, :mod:`dexqp.grasp.residual`; T- = -t-).
        paper_residual_rank: the rank of span{w_ij} at the final sites, or None.
        history: accepted states, history[0] the start.
        timing: wall times.
        message: one line: what happened (deficient DOF when not converged).
        rejected_steps: QP steps rejected by the true-decrease test.
        starts: one record per start when multi-start was used.
        q: final hand configuration (7 + m,) (palm pose, then joints), or None.
        manipulability_error: final lambda_m |r|^2 (the hand term of the step objective).
        manipulability: per-finger reports at the start and the end, or None.
        metrics: grasp metrics of the final sites (:class:`dexqp.grasp.metrics.GraspMetrics`).
        forces: the ``forces`` block for the problem's load, or None.
        stagnated: the run was stopped by a guided plan's stop rule (not certified).
        candidates: with global guidance, one record per start set tried
            (:meth:`candidate_record`), in the order tried.
        candidates_tried: how many start sets were planned from (1 + multistart without
            guidance).
        bounds: the task's bounds (:class:`dexqp.planning.bounds.TaskBounds`), or None.
        backends: ``{step: [..], ik: [..], forces: method or None}``, the backends that
            ran (set by :func:`dexqp.planning.planner.plan`), or None.
        hold_margin: the passive-hold margin [N per N] at the final sites
            (``task.hold``; -inf when no squeeze exists), or None when not asked.
    """

    problem: GraspProblem
    status: str
    iterations: int
    sites: tuple[SurfacePoint, ...]
    deficiency_plus: np.ndarray
    deficiency_minus: np.ndarray
    objective: float
    paper_residual_plus: np.ndarray
    paper_residual_minus: np.ndarray
    history: tuple[HistoryEntry, ...]
    timing: Timing
    message: str
    rejected_steps: int = 0
    starts: tuple[dict, ...] = field(default_factory=tuple)
    q: np.ndarray | None = None
    manipulability_error: float | None = None
    manipulability: dict | None = None
    metrics: object | None = None  # dexqp.grasp.metrics.GraspMetrics
    forces: dict | None = None
    stagnated: bool = False
    candidates: tuple[dict, ...] = field(default_factory=tuple)
    candidates_tried: int = 1
    bounds: object | None = None  # dexqp.planning.bounds.TaskBounds
    backends: dict | None = None  # {step, ik, forces}: the backends that ran (planner.plan)
    direction_deficiency: np.ndarray = field(default_factory=lambda: np.zeros(0))
    direction_support: np.ndarray = field(default_factory=lambda: np.zeros(0))
    epsilon: float | None = None
    epsilon_deficiency: float = 0.0
    paper_residual_rank: int | None = None
    hold_margin: float | None = None

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    @property
    def minimised(self) -> float:
        """The objective the steps minimised (``planner.objective``) at the final sites
        against the thresholds [N^2]: Phi (:attr:`objective`), or ``w+ |E(T+)|^2 + w-
        |E(T-)|^2`` plus the epsilon term ``w_e delta_e^2``; multi-start and guided plans
        choose the run by it."""
        p = self.problem
        if p.settings.objective != "paper_residual":
            return float(self.objective)
        wp, wm = p.residual_weights
        Ep, Em = self.paper_residual_plus, self.paper_residual_minus
        eps = p.task.epsilon_weight * self.epsilon_deficiency**2 if self.epsilon is not None else 0
        return float(wp * Ep @ Ep + wm * Em @ Em + eps)

    def paper_residual_json(self) -> dict:
        """The ``paper_residual`` block: ``{positive: E(T+), negative: E(T-)}`` [N] (T- the
        negative-sense task vector ``-t-``, not negated back), ``squared_norm``
        ``|E(T+)|^2 + |E(T-)|^2`` [N^2] and ``rank``, the rank of span{w_ij} at the final
        sites (the canonical basis, :mod:`dexqp.grasp.residual`)."""
        Ep, Em = self.paper_residual_plus, self.paper_residual_minus
        out = signed_pair(Ep, Em)
        out["squared_norm"] = float(Ep @ Ep + Em @ Em)
        out["rank"] = self.paper_residual_rank
        return out

    @property
    def deficiency(self) -> np.ndarray:
        """(12,) [delta+ ; delta-] [N] along the twelve axes."""
        return np.concatenate([self.deficiency_plus, self.deficiency_minus])

    @property
    def all_deficiencies(self) -> np.ndarray:
        """(D,) the deficiencies of every task direction: the twelve axes', then
        :attr:`direction_deficiency`."""
        return np.concatenate([self.deficiency, self.direction_deficiency])

    def deficient(self, tol: float | None = None) -> list[str]:
        """Names (``Fy+``, ``My-``, ``Fx+Mz-``, ...) of the task directions whose
        deficiency exceeds ``tol``."""
        tol = self.problem.settings.tolerance if tol is None else tol
        delta = self.all_deficiencies
        names = direction_names(None if delta.size == 12 else self.problem.task.direction_vectors)
        out = [n for n, d in zip(names, delta) if d > tol]
        out = out + ["epsilon"] if self.epsilon_deficiency > tol else out
        return out + ["hold"] if self.hold_margin is not None and self.hold_margin < 0 else out

    def hold_json(self) -> dict | None:
        """The ``hold`` block: ``{load (task.hold) [N per N], margin [N per N] (null when
        no squeeze exists), met}``; None when the task asks no passive hold."""
        if self.hold_margin is None:
            return None
        m = self.hold_margin
        return {
            "load": self.problem.task.hold,
            "margin": float(m) if np.isfinite(m) else None,
            "met": bool(m >= 0),
        }

    def epsilon_json(self) -> dict | None:
        """The ``epsilon`` block: ``{value (the signed L1 epsilon e), target (min_epsilon),
        deficiency}`` [N]; None when the task asks no epsilon."""
        if self.epsilon is None:
            return None
        return {
            "value": float(self.epsilon),
            "target": self.problem.task.min_epsilon,
            "deficiency": float(self.epsilon_deficiency),
        }

    def worst_direction(self) -> dict | None:
        """The direction beyond the axes whose support is least above (or most below) its
        threshold, ``argmin h(u) - t(u)``: ``{name, direction (6), threshold [N], support
        [N], deficiency [N]}``; None for the twelve axes alone."""
        extra = self.direction_deficiency
        if extra.size == 0:
            return None
        task = self.problem.task
        t = task.extra_thresholds
        h = self.direction_support if self.direction_support.size else t - extra
        j = int(np.argmin(h - t))
        d = task.direction_vectors[12 + j]
        return {
            "name": direction_names([d])[0],
            "direction": d.tolist(),
            "threshold": float(t[j]),
            "support": float(h[j]),
            "deficiency": float(extra[j]),
        }

    def positions(self) -> np.ndarray:
        """(n, 3) final site positions [m]."""
        return _positions(self.sites)

    def with_analysis(self, metrics, forces: dict | None) -> PlanResult:
        """The same result with its grasp metrics and ``forces`` block."""
        return replace(self, metrics=metrics, forces=forces)

    def with_backends(self, backends: dict) -> PlanResult:
        """The same result with the backends that ran (``{step, ik, forces}``)."""
        return replace(self, backends=backends)

    def with_bounds(self, bounds) -> PlanResult:
        """The same result with the task's bounds (:mod:`dexqp.planning.bounds`)."""
        return replace(self, bounds=bounds)

    def with_starts(self, starts, timing: Timing) -> PlanResult:
        """The result chosen among several starts: their records (:meth:`start_record`)
        and the timing of all of them."""
        starts = tuple(starts)
        return replace(self, starts=starts, timing=timing, candidates_tried=len(starts))

    def continued(self, other: PlanResult) -> PlanResult:
        """``other``, a run started from a pattern-search move of this one's end, as one
        result: this history, the move (a "search" entry), then ``other``'s steps (their
        iterations counted on)."""
        n = self.iterations
        tail = tuple(replace(h, iteration=h.iteration + n) for h in other.history)
        tail = (replace(tail[0], kind="search"),) + tail[1:]
        return replace(
            other,
            iterations=n + other.iterations,
            rejected_steps=self.rejected_steps + other.rejected_steps,
            history=self.history + tail,
        )

    def with_candidates(self, records, tried: int, timing: Timing) -> PlanResult:
        """The result of a guided plan: the candidates' records and the plan's timing."""
        return replace(self, candidates=tuple(records), candidates_tried=tried, timing=timing)

    def candidate_record(
        self, index: int, source: str, score: float, start_objective: float, chosen: bool
    ) -> dict:
        """The record of this run as candidate ``index`` (its source, the start score and
        Phi, the outcome); status "stagnated" for a run stopped by the stop rule."""
        return {
            "candidate": index,
            "source": source,
            "score": float(score) if np.isfinite(score) else None,  # inf: no threshold > 0
            "start_objective": start_objective,
            "status": "stagnated" if self.stagnated else self.status,
            "iterations": self.iterations,
            "objective": self.objective,
            "chosen": chosen,
            "start_sites": np.asarray(self.history[0].sites).tolist(),
            "final_sites": self.positions().tolist(),
        }

    def start_record(self, index: int, chosen: bool) -> dict:
        """The record of this plan as start ``index`` of a multi-start run."""
        return {
            "start": index,
            "status": self.status,
            "objective": self.objective,
            "iterations": self.iterations,
            "chosen": chosen,
            "start_sites": np.asarray(self.history[0].sites).tolist(),
            "final_sites": self.positions().tolist(),
        }

    def sites_json(self) -> list[dict]:
        """The contract's ``sites`` block: name, position, normal, tangents, fixed,
        curvatures of every final site."""
        return [
            {
                "name": spec.name,
                "position": s.position.tolist(),
                "normal": s.normal.tolist(),
                "tangents": [s.t1.tolist(), s.t2.tolist()],
                "fixed": bool(spec.fixed),
                "curvatures": s.curvatures.tolist(),
            }
            for spec, s in zip(self.problem.sites, self.sites)
        ]

    def model_json(self) -> dict:
        """The contract's ``model`` block: the contact model and the wrench scaling."""
        p = self.problem
        return {
            "torsional_friction": p.contact.torsional_friction,
            "friction": p.contact.friction,
            "cone_edges": p.contact.cone_edges,
            "torque_scale": p.rho,
            "center_of_mass": p.center.tolist(),
            "center_of_mass_given": p.contact.center_of_mass is not None,
        }

    def to_json(self) -> dict:
        """The JSON object of docs/definitions.md (``dexqp.result/1``), plus extras; a
        value that is not finite is written as null and listed under ``non_finite``
        (:func:`dexqp.limits.finite_json`)."""
        p = self.problem
        out = {
            "schema": SCHEMA,
            "status": self.status,
            "converged": self.converged,
            "iterations": int(self.iterations),
            "solver": p.solver,
            "model": self.model_json(),
            "task": {**signed_pair(p.task.t_plus, p.task.t_minus), **p.task.to_json()},
            "deficiency": signed_pair(self.deficiency_plus, self.deficiency_minus),
            "direction_deficiency": [float(x) for x in self.direction_deficiency],
            "direction_support": [float(x) for x in self.direction_support],
            "worst_direction": self.worst_direction(),
            "epsilon": self.epsilon_json(),
            "hold": self.hold_json(),
            "objective": float(self.objective),
            "planner_objective": p.settings.objective,
            "manipulability_error": self.manipulability_error,
            "sites": self.sites_json(),
            "hand": self.hand_json(),
            "forces": self.forces,
            "metrics": None if self.metrics is None else self.metrics.to_json(),
            "history": [h.to_json() for h in self.history],
            "timing": self.timing.to_json(),
            "message": self.message,
            "deficient": self.deficient(),
            "paper_residual": self.paper_residual_json(),
            "object": p.surface.describe(),
            "task_file": p.source,
            "rejected_steps": int(self.rejected_steps),
            "starts": list(self.starts),
            "candidates": list(self.candidates),
            "candidates_tried": int(self.candidates_tried),
            "manipulability": self.manipulability,
            "bounds": None if self.bounds is None else self.bounds.to_json(),
            "warnings": list(getattr(p.surface, "warnings", ())),
            "backends": self.backends,
            "load": self.load_json(),
        }
        return finite_json(out)

    def load_json(self) -> dict | None:
        """The ``load`` block: the task's ``[load]`` mass and gravity, or None without one."""
        load = self.problem.load
        if load is None:
            return None
        g = np.asarray(load.gravity_direction, dtype=float)
        return {"mass": float(load.mass), "gravity_direction": (g / np.linalg.norm(g)).tolist()}

    def hand_json(self) -> dict | None:
        """The ``hand`` block of the contract, or None without a hand."""
        setup = self.problem.hand
        if setup is None or self.q is None:
            return None
        out = setup.hand.state_dict(self.q, {f: f for f in setup.fingers})
        if setup.urdf is not None:
            out["urdf"] = setup.urdf
        out["fingertips"] = {k: v for k, v in out["fingertips"].items() if k in setup.fingers}
        out["clearance"] = clearance_report(setup, self.problem.surface, self.q, self.sites)
        return out


def clearance_report(setup, surface, q, sites) -> dict:
    """The ``hand.clearance`` block (docs/definitions.md): per finger the pad angle [deg]
    and the smallest clearance of its links [m], the palm's and between digits
    (:meth:`dexqp.hand.clearance.HandClearance.report`), and whether the constraints were
    on (``enforced``) with their cone, margin and largest violation [m]."""
    from dexqp.hand.clearance import ClearanceSettings, HandClearance

    settings = setup.clearance or ClearanceSettings()
    normals = np.stack([p.normal for p in sites])
    cons = HandClearance(setup.hand, surface, setup.fingers, normals, settings)
    out = cons.report(q)
    out["enforced"] = setup.clearance is not None
    out["margin_m"] = settings.margin
    out["violation_m"] = cons.violation(q)
    return out
