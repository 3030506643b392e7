"""The migration planner: iterate step QPs until the task is met or nothing improves.

Each iteration builds the step QP of :mod:`dexqp.planning.step` at the current sites,
solves it, moves the free sites along the surface (the surface's retraction)
and accepts the move only if the true objective

    Phi(s) = sum_j w_j delta_j(s)^2                       [N^2]

decreased; the trust-region radius grows after good steps and shrinks after
rejected ones. The objective is non-smooth (the active edge of a pyramid
changes), so when the radius falls below its minimum the planner searches 16
tangent directions per free site at four step lengths (10, 1, 0.1 and 0.01
times ``stall_step``) with the true
objective; a move that lowers it is taken (a "search" step) and the QPs resume.
Only when none does is the plan "stalled" (the paper's "the task must be
relaxed"): no small tangent move of any one site lowers the objective.

With a hand, the merit is ``Phi + kappa sum_j w_j delta_j + lambda_m |r|^2`` (task
penalty and manipulability error, :mod:`dexqp.hand.setup`), each accepted move is
followed by the hand's relaxation onto the new sites (a move the hand cannot reach is
rejected), and the plan goes on after the task is met, lowering the manipulability
error while keeping the task met, until five accepted steps gain less than 2 %.

Closure phase. Meeting the twelve thresholds does not imply force closure (each is a
support along one axis). When they are met and the sites are not in closure, the
planner raises every target by 0.25, then 0.5, then 1 times the largest threshold
and climbs on towards the raised targets, never letting a met threshold fall back,
until the sites are in closure (converged) or the raised targets cannot be met
(stalled, with the reason).

Statuses: "converged" (all twelve deficiencies <= tolerance and, unless
``planner.require_force_closure`` is off, the sites in force closure), "stalled"
(nothing improves; or the thresholds are met without force closure, which the
objective cannot climb towards), "max_iterations". Deterministic for a given input
(multi-start included: its extra start points come from a seeded generator).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from dexqp.errors import InputError, SingularJacobian, SolverFailure
from dexqp.geometry.surface import SurfacePoint
from dexqp.grasp.contact import wrenches_at
from dexqp.grasp.wrench_set import DIRECTIONS, direction_names, paper_residual, support
from dexqp.hand.setup import finger_report, hand_blocks
from dexqp.planning.problem import GraspProblem
from dexqp.planning.result import HistoryEntry, PlanResult, Timing
from dexqp.planning.step import build_step, solve_step

SEARCH_DIRECTIONS = 16
SEARCH_TRIES = 3  # with a hand: pattern-search candidates tried through inverse kinematics
#: the closure phase raises every target by these multiples of the largest threshold, in turn
CLOSURE_BOOSTS = (0.25, 0.5, 1.0)
MAX_SOLVER_FAILURES = 5
# task met, hand present: stop polishing the manipulability when the last POLISH_WINDOW
# accepted steps together lowered the merit by less than POLISH_TOL (relative)
POLISH_WINDOW = 5
POLISH_TOL = 0.02


def _polished(history) -> bool:
    """Whether the last POLISH_WINDOW accepted steps, all with the task met (objective 0
    or below tolerance), lowered the merit by less than POLISH_TOL relative."""
    if len(history) <= POLISH_WINDOW:
        return False
    old, new = history[-1 - POLISH_WINDOW], history[-1]
    m_old = old.objective + (old.manipulability_error or 0.0)
    m_new = new.objective + (new.manipulability_error or 0.0)
    return m_old - m_new <= POLISH_TOL * max(m_old, 1e-300)


def _positions(points) -> np.ndarray:
    return np.stack([p.position for p in points])


def project_starts(problem: GraspProblem, starts=None) -> list[SurfacePoint]:
    """Project each site's start point onto the surface.

    Raises :class:`InputError` (key ``sites[i].start``) for a start farther than
    ``max_start_distance * rho`` from the surface.
    """
    starts = [s.start for s in problem.sites] if starts is None else starts
    limit = problem.settings.max_start_distance * problem.rho
    points = []
    for i, (spec, x) in enumerate(zip(problem.sites, starts)):
        x = np.asarray(x, dtype=float)
        sp = problem.surface.locate(x)
        dist = float(np.linalg.norm(sp.position - x))
        if dist > limit:
            raise InputError(
                f"sites[{i}].start",
                f"a point within {limit:.4g} m of the surface (planner."
                f"max_start_distance = {problem.settings.max_start_distance:g} rho); "
                f"site {spec.name!r} is {dist:.4g} m away",
                list(x),
            )
        points.append(sp)
    return points


class Planner:
    """Plans one problem from given start sites (see the module docstring)."""

    def __init__(self, problem: GraspProblem):
        self.problem = problem
        self.surface = problem.surface
        self.mu = problem.contact.friction
        self.k = problem.contact.cone_edges
        self.center = problem.center
        self.rho = problem.rho
        self.thresholds = problem.task.thresholds
        self.weights = problem.task.weights
        self.free = np.array([not s.fixed for s in problem.sites])
        self.settings = problem.settings
        self.hand = problem.hand
        self.gamma = problem.contact.torsional_friction

    # -- the true objective ----------------------------------------------------------
    def _supports(self, points) -> np.ndarray:
        """(12,) supports h(d_j) [N] of the grasp wrench set along the twelve directions."""
        W, _ = wrenches_at(points, self.mu, self.k, self.center, self.rho, False, self.gamma)
        return support(W, DIRECTIONS)

    def deficiencies(self, points) -> np.ndarray:
        """(12,) [delta+ ; delta-] [N] at the sites."""
        return np.maximum(0.0, self.thresholds - self._supports(points))

    def objective(self, points) -> float:
        """Phi = sum_j w_j delta_j^2 [N^2]."""
        d = self.deficiencies(points)
        return float(self.weights @ d**2)

    def _merit(self, delta: np.ndarray, manip: float) -> float:
        """What a step must lower: ``sum_j w_j delta_j^2 + kappa sum_j w_j delta_j +
        lambda_m |r|^2`` (the last two only with a hand)."""
        return float(self.weights @ delta**2) + self._penalty(delta) + manip

    def _moved(self, points, ds_free) -> list[SurfacePoint]:
        out = list(points)
        for row, i in enumerate(np.flatnonzero(self.free)):
            if np.any(ds_free[row] != 0.0):
                out[i] = self.surface.move(points[i], ds_free[row])
        return out

    def _search(self, points, phi: float, targets: np.ndarray):
        """Pattern-search moves that lower ``sum_j w_j max(0, targets_j - h_j)^2`` below
        phi, best first: list of (value, points, length, supports)."""
        found = []
        step = self.settings.stall_step * self.rho
        ang = 2 * np.pi * np.arange(SEARCH_DIRECTIONS) / SEARCH_DIRECTIONS
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        nf = int(self.free.sum())
        for row in range(nf):
            for length in (10 * step, step, 0.1 * step, 0.01 * step):
                for d in dirs:
                    ds = np.zeros((nf, 2))
                    ds[row] = length * d
                    cand = self._moved(points, ds)
                    h_c = self._supports(cand)
                    val = float(self.weights @ np.maximum(0.0, targets - h_c) ** 2)
                    if val < phi * (1 - 1e-12) - 1e-300:
                        found.append((val, cand, length, h_c))
        found.sort(key=lambda c: c[0])
        return found

    # -- the hand ----------------------------------------------------------------------
    def _hand_error(self, q, points) -> float:
        """lambda_m |r|^2, the manipulability term of the merit (0 without a hand)."""
        if self.hand is None:
            return 0.0
        return self.hand.error(q, points, self.mu)

    def _closure_note(self, points) -> str:
        """Why the sites fail the force-closure requirement, or "" if they pass (or it is
        off)."""
        if not self.settings.require_force_closure:
            return ""
        from dexqp.grasp.metrics import force_closure

        W, _ = wrenches_at(points, self.mu, self.k, self.center, self.rho, False, self.gamma)
        c = force_closure(W)
        if c.force_closure:
            return ""
        return (
            f"the twelve thresholds are met but the sites are not in force closure "
            f"(rank {c.rank} of 6, closure margin {c.margin:.3g}); two hard point "
            f"contacts transmit no moment about the line through them: add a site, use "
            f"soft contacts (contact.torsional_friction) or set "
            f"planner.require_force_closure = false"
        )

    def _penalty(self, delta: np.ndarray) -> float:
        """kappa sum_j w_j delta_j: the exact penalty that gives the task priority over
        the manipulability error when a hand is planned (0 without one)."""
        if self.hand is None or self.hand.task_priority == 0:
            return 0.0
        return self.hand.task_priority * float(self.weights @ delta)

    def _relax(self, q, points):
        """Hand frame relaxation onto the sites: the new q, or None if unreachable."""
        ik = self.hand.relax(q, np.stack([p.position for p in points]))
        return None if ik.unreachable else ik.q

    def initial_configuration(self, points) -> np.ndarray | None:
        """The hand's configuration with every fingertip on its start site (IK from the
        approach pose); raises :class:`dexqp.errors.UnreachableSite` naming the site."""
        if self.hand is None:
            return None
        ik = self.hand.relax(
            self.hand.approach_configuration(),
            np.stack([p.position for p in points]),
            max_iterations=300,
        )
        ik.raise_if_unreachable()
        return ik.q

    # -- the loop --------------------------------------------------------------------
    def run(self, points) -> PlanResult:
        t_start = time.perf_counter()
        st = self.settings
        rho = self.rho
        radius = st.trust_region * rho
        r_min, r_max = st.trust_region_min * rho, st.trust_region_max * rho
        tol = st.tolerance
        solve_s = build_s = 0.0
        iterations = rejected = failures = fallbacks = 0
        x_prev = None
        points = list(points)
        q = self.initial_configuration(points)
        # the loop climbs towards `targets`: the thresholds, raised while the thresholds
        # are met without force closure (the closure phase, see the module docstring)
        targets, boost_stage, boost = self.thresholds, 0, 0.0
        h = self._supports(points)
        delta = np.maximum(0.0, targets - h)
        phi = float(self.weights @ np.maximum(0.0, self.thresholds - h) ** 2)
        manip = self._hand_error(q, points)
        merit = self._merit(delta, manip)
        start = (points, q)
        history = [HistoryEntry(0, phi, 0.0, 0.0, _positions(points), "start", q, manip)]
        status, note = None, ""
        polish = self.hand is not None and self.hand.manipulability_weight > 0

        def finish(pts):
            """Converged if in force closure; else raise the targets (closure phase) and
            go on, or stall. Returns the status, or None to go on."""
            nonlocal targets, boost_stage, boost, delta, merit, radius, note
            closure = self._closure_note(pts)
            if not closure:
                if boost:
                    note = f"force closure reached after raising every threshold by {boost:.3g} N"
                return "converged"
            if boost_stage >= len(CLOSURE_BOOSTS):
                note = closure
                return "stalled"
            boost_stage += 1
            t_max = float(self.thresholds.max())
            boost = CLOSURE_BOOSTS[boost_stage - 1] * (t_max if t_max > 0 else 1.0)
            targets = self.thresholds + boost
            delta = np.maximum(0.0, targets - h)
            merit = self._merit(delta, manip)
            radius = st.trust_region * rho
            return None

        while status is None:
            met_true = bool(np.all(h >= self.thresholds - tol))
            met = bool(np.all(delta <= tol))  # the (possibly raised) targets
            if met and not polish:
                status = finish(points)
                continue
            if boost and met_true and not polish and not self._closure_note(points):
                status = finish(points)  # the closure phase reached closure on its way
                continue
            if iterations >= st.max_iterations:
                status = "converged" if met_true else "max_iterations"
                if met_true and polish:
                    note = "iteration limit reached while the manipulability still improved"
                break
            t0 = time.perf_counter()
            W, dW = wrenches_at(points, self.mu, self.k, self.center, rho, True, self.gamma)
            blocks = None
            if self.hand is not None:
                try:
                    blocks = hand_blocks(self.hand, q, points, self.free, self.mu, rho, radius)
                except SingularJacobian as exc:
                    status = "converged" if met_true else "stalled"
                    note = f"the hand's manipulability terms cannot be built: {exc}"
                    break
            qp = build_step(
                W,
                dW,
                self.free,
                targets,
                self.weights,
                rho,
                radius,
                st.margin,
                st.regularization,
                st.formulation,
                hand=blocks,
                linear_weight=0.0 if self.hand is None else self.hand.task_priority,
                keep_met=met_true,
            )
            build_s += time.perf_counter() - t0
            iterations += 1
            try:
                ds, res = solve_step(
                    qp,
                    self.problem.solver,
                    st.fallback_solver or None,
                    x_prev if st.warm_start else None,
                )
                solve_s += res.solve_time_s
                x_prev = res.x
                if failures:
                    note = ""  # an earlier failure is not the reason for what follows
                failures = 0
                if res.fallback_reason:
                    fallbacks += 1
            except SolverFailure as exc:
                failures += 1
                note = str(exc)
                if failures >= MAX_SOLVER_FAILURES:
                    status = "converged" if met_true else "stalled"
                    note = f"{note} ({failures} times in a row)"
                    break
                radius *= 0.25
                ds = res = None
            step = 0.0 if ds is None else float(np.max(np.abs(ds), initial=0.0))
            dq = None if res is None or self.hand is None else qp.joint_step(res.x)
            moves = ds is not None and (
                step > 1e-14 * rho
                or (dq is not None and float(np.max(np.abs(dq), initial=0.0)) > 1e-12)
            )
            if moves:
                cand = self._moved(points, ds)
                q_new = None
                if self.hand is not None:
                    q_new = self._relax(self.hand.hand.integrate(q, dq), cand)
                if self.hand is None or q_new is not None:
                    h_new = self._supports(cand)
                    delta_new = np.maximum(0.0, targets - h_new)
                    if self._merit(delta_new, 0.0) >= merit:
                        manip_new = np.inf  # rejected whatever the hand's term (>= 0)
                    else:
                        try:
                            manip_new = self._hand_error(q_new, cand)
                        except SingularJacobian:  # a singular posture: never move there
                            manip_new = np.inf
                    merit_new = self._merit(delta_new, manip_new)
                    keeps = not met_true or bool(np.all(h_new >= self.thresholds - tol))
                    if merit_new < merit and keeps:
                        predicted = qp.predicted_objective(ds, dq)
                        ratio = (merit - merit_new) / max(merit - predicted, 1e-300)
                        points, q, h, delta = cand, q_new, h_new, delta_new
                        manip, merit = manip_new, merit_new
                        phi = float(self.weights @ np.maximum(0.0, self.thresholds - h) ** 2)
                        history.append(
                            HistoryEntry(
                                iterations,
                                phi,
                                step,
                                res.solve_time_s,
                                _positions(points),
                                "qp",
                                q,
                                manip,
                            )
                        )
                        if met and _polished(history):
                            # the manipulability no longer improves
                            status = finish(points)
                            continue
                        if ratio > 0.75 and step > 0.9 * radius:
                            radius = min(2.0 * radius, r_max)
                        elif ratio < 0.25:
                            radius *= 0.5
                        continue
                rejected += 1
                radius = 0.25 * max(step, radius if step == 0 else 0.0)
            elif ds is not None:
                radius = 0.0  # the model sees no descent: certify with the search
            if radius < r_min:
                if met:
                    status = finish(points)
                    continue
                taken = None
                phi_t = float(self.weights @ delta**2)
                for _, cand, length, h_c in self._search(points, phi_t, targets)[:SEARCH_TRIES]:
                    if met_true and not np.all(h_c >= self.thresholds - tol):
                        continue
                    q_c = None if self.hand is None else self._relax(q, cand)
                    if self.hand is not None and q_c is None:
                        continue
                    try:
                        manip_c = self._hand_error(q_c, cand)
                    except SingularJacobian:
                        continue
                    delta_c = np.maximum(0.0, targets - h_c)
                    if self._merit(delta_c, manip_c) < merit:
                        taken = (cand, length, q_c, manip_c, h_c, delta_c)
                        break
                if taken is None:
                    if boost and met_true:
                        # the raised targets cannot be met: converged if closure was reached
                        # on the way, else closure is out of reach from here
                        closure = self._closure_note(points)
                        status = "converged" if not closure else "stalled"
                        note = closure or (
                            f"force closure reached after raising every threshold by {boost:.3g} N"
                        )
                        break
                    status = "stalled"
                    break
                points, length, q, manip, h, delta = taken
                merit = self._merit(delta, manip)
                phi = float(self.weights @ np.maximum(0.0, self.thresholds - h) ** 2)
                history.append(
                    HistoryEntry(
                        iterations, phi, length, 0.0, _positions(points), "search", q, manip
                    )
                )
                radius = max(10 * length, r_min)
        if status == "converged" and (closure := self._closure_note(points)):
            status, note = "stalled", closure
        if fallbacks:
            note = (note + "; " if note else "") + (
                f"{fallbacks} steps solved by the fallback backend {st.fallback_solver}"
            )
        total = time.perf_counter() - t_start
        return self._result(
            points,
            q,
            start,
            status,
            iterations,
            rejected,
            history,
            Timing(total, solve_s, build_s),
            note,
        )

    def _result(self, points, q, start, status, iterations, rejected, history, timing, note):
        W, _ = wrenches_at(points, self.mu, self.k, self.center, self.rho, False, self.gamma)
        delta = np.maximum(0.0, self.thresholds - support(W, DIRECTIONS))
        phi = float(self.weights @ delta**2)
        tp, tm = self.problem.task.t_plus, self.problem.task.t_minus
        names = [
            f"{n} ({d:.3g})"
            for n, d in zip(direction_names(), delta)
            if d > self.settings.tolerance
        ]
        if status == "converged":
            msg = (
                f"task met: all twelve deficiencies <= {self.settings.tolerance:g} "
                f"after {iterations} steps"
            )
            if note:
                msg += f" ({note})"
        elif status == "stalled":
            msg = (
                "stalled: no small tangent move of a site lowers the objective; deficient: "
                + ", ".join(names)
                + "; the task must be relaxed"
            )
            if note and names:
                msg = f"stalled: {note}; deficient: " + ", ".join(names)
            elif note:
                msg = f"stalled: {note}"
        else:
            msg = (
                f"iteration limit {self.settings.max_iterations} reached; deficient: "
                + ", ".join(names)
            )
        return PlanResult(
            problem=self.problem,
            status=status,
            iterations=iterations,
            sites=tuple(points),
            deficiency_plus=delta[:6],
            deficiency_minus=delta[6:],
            objective=phi,
            paper_residual_plus=paper_residual(W, tp),
            paper_residual_minus=paper_residual(W, -tm),
            history=tuple(history),
            timing=timing,
            message=msg,
            rejected_steps=rejected,
            q=q,
            manipulability_error=None if q is None else self._hand_error(q, points),
            manipulability=None
            if q is None
            else {
                "start": finger_report(self.hand, start[1], start[0], self.mu),
                "end": finger_report(self.hand, q, points, self.mu),
            },
        )


def extra_starts(problem: GraspProblem, count: int, seed: int) -> list[list[np.ndarray]]:
    """``count`` sets of start points: fixed sites keep theirs, free sites get points
    ``c + 1.5 rho u`` (u uniform on the unit sphere, seeded) projected onto the surface."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        starts = []
        for spec in problem.sites:
            if spec.fixed:
                starts.append(np.asarray(spec.start))
            else:
                u = rng.normal(size=3)
                u /= np.linalg.norm(u)
                x = problem.center + 1.5 * problem.rho * u
                starts.append(problem.surface.project(x[None])[0])
        out.append(starts)
    return out


def plan(problem: GraspProblem, analyse: bool = True) -> PlanResult:
    """Plan ``problem`` from its start points, and from ``settings.multistart`` extra
    starts if asked; returns the best run (converged first, then lowest objective).

    With ``analyse`` (the default) the result carries the final grasp's metrics and, for
    a problem with a load, its forces (computed after planning, outside ``timing``).
    """
    t0 = time.perf_counter()
    planner = Planner(problem)
    runs = [planner.run(project_starts(problem))]
    for starts in extra_starts(problem, problem.settings.multistart, problem.settings.seed):
        runs.append(planner.run(project_starts(problem, starts)))
    if len(runs) == 1:
        return analysed(runs[0]) if analyse else runs[0]
    best = min(
        range(len(runs)),
        key=lambda r: (not runs[r].converged, runs[r].objective, runs[r].iterations),
    )
    records = tuple(
        {
            "start": i,
            "status": r.status,
            "objective": r.objective,
            "iterations": r.iterations,
            "chosen": i == best,
            "start_sites": np.asarray(r.history[0].sites).tolist(),
            "final_sites": r.positions().tolist(),
        }
        for i, r in enumerate(runs)
    )
    chosen = runs[best]
    total = time.perf_counter() - t0
    timing = Timing(
        total, sum(r.timing.qp_solve_s for r in runs), sum(r.timing.qp_build_s for r in runs)
    )
    chosen = replace(chosen, starts=records, timing=timing)
    return analysed(chosen) if analyse else chosen


def analysed(result: PlanResult) -> PlanResult:
    """The result with its grasp metrics and, with a ``[load]``, its forces (computed
    after planning, outside ``timing``)."""
    from dexqp.planning.analysis import site_forces, site_metrics

    problem = result.problem
    return replace(
        result,
        metrics=site_metrics(problem, result.sites),
        forces=site_forces(problem, result.sites, result.q),
    )
