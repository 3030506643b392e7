"""The task (paper 2.1), the contact model and the grasp problem as Python values.

Task thresholds (docs/definitions.md), for each DOF j of (Fx, Fy, Fz, Mx, My, Mz):

    t+_j = Omega_R + Omega_T+_j,        t-_j = Omega_R + Omega_T-_j          [N]

(moments are divided by the torque scale rho, so every threshold is in newtons
per newton of normal force). The objective is ``sum_j w+_j (delta+_j)^2 +
w-_j (delta-_j)^2``.

The task's direction set (``Task.directions``, docs/definitions.md "Task"): the twelve
axes (the paper's task vector) and, with ``"sphere"``, 60 directions between them, each
with threshold ``direction_robustness``; an ``ellipsoid`` A raises every threshold to
``sqrt(u^T A u)`` along its direction u. The thresholds and weights are stacked in the
order of :attr:`Task.direction_vectors`: the twelve axes first.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from dexqp import limits as L
from dexqp.errors import InputError
from dexqp.geometry.surface import Surface
from dexqp.grasp.object_model import DEFAULT_COUNT
from dexqp.grasp.wrench_set import DIRECTIONS, sphere_directions

if TYPE_CHECKING:
    from dexqp.hand.setup import HandSetup


def _set(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


#: the task's direction sets (docs/definitions.md, "Task")
DIRECTION_SETS = ("axes", "sphere")


def _ellipsoid(value) -> tuple[tuple[float, ...], ...]:
    """A 6x6 symmetric positive semi-definite matrix (symmetric and eigenvalues >= 0 to
    1e-9 of its largest entry), as nested tuples."""
    try:
        A = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        A = None
    if A is None or A.shape != (6, 6) or not np.all(np.isfinite(A)):
        raise InputError("task.ellipsoid", "a 6x6 matrix of finite numbers (6 rows of 6)", value)
    scale = max(1.0, float(np.abs(A).max()))
    if np.abs(A - A.T).max() > 1e-9 * scale:
        raise InputError("task.ellipsoid", "a symmetric 6x6 matrix", value)
    A = 0.5 * (A + A.T)
    if np.linalg.eigvalsh(A).min() < -1e-9 * scale:
        raise InputError("task.ellipsoid", "a positive semi-definite 6x6 matrix", value)
    return tuple(tuple(float(x) for x in row) for row in A)


#: the least signed L1 epsilon [N per N of total normal force] that "auto" asks of a grasp
#: of free sites: in MuJoCo (docs/validation.md; 4 free sites on 7 meshes and 3 analytic
#: objects, 3 seeds each, robustness 0.5, fingertips at 3 N against m g = 1.47 N), grasps
#: planned with it held 6/6 in 18 of 29 cases (9 of 9 on the analytic objects) against 9 of
#: 30 without it, for 1.7x the planning time (benchmarks/RESULTS.md, "Which grasps hold").
#: The independent measurement behind the choice: of grasps with epsilon_l1 >= 0.10, 11 of
#: 17 held; the failures' median was 0.061.
AUTO_MIN_EPSILON = 0.1


#: the largest passive-hold load [N per N] that ``task.hold = "auto"`` asks: ``dexqp
#: validate``'s default protocol pushes m g = 1.47 N (0.15 kg) against a 3 N grip, 0.49 N
#: per N. Measured (docs/validation.md, "Which criterion makes grasps hold"; 7 meshes, 20
#: seeds, 4 free sites): at robustness 1.0 a hold of 1.0 converged in 93 of 120 feasible
#: plans, 0.5 in 119 of 120, and both held 6/6 in 99 % at 4 N.
AUTO_HOLD_MAX = 0.5


def auto_hold(problem) -> float:
    """``task.hold = "auto"``: ``min(Omega_R, AUTO_HOLD_MAX)`` when the problem has no
    hand, requires force closure and has at least three sites; else 0 (off). At
    robustness R the wrench set resists R N per N of normal force along each axis when
    the contact forces are chosen for the load; "auto" asks the same of a passive squeeze
    whose contacts share the load as springs (:func:`dexqp.grasp.internal_forces.
    passive_hold_margin`), which is what a grasp held by position servos does, up to the
    load the default validation applies (:data:`AUTO_HOLD_MAX`)."""
    if problem.hand is not None or not problem.settings.require_force_closure:
        return 0.0
    if len(problem.sites) < 3:
        return 0.0
    return min(float(problem.task.robustness), AUTO_HOLD_MAX)


def auto_min_epsilon(problem) -> float:
    """``task.min_epsilon = "auto"``: :data:`AUTO_MIN_EPSILON` when the problem has no hand,
    requires force closure and has at least three sites; else 0. With a hand the sites are
    limited by the fingers (measured: the Utah/MIT egg example took 214 s instead of 1.7 s
    at 0.1, and its fingertip grasp held no more directions); one or two hard contacts
    cannot reach it (Figures 3-1 and 3-2 stall), two soft ones rarely do."""
    if problem.hand is not None or not problem.settings.require_force_closure:
        return 0.0
    return AUTO_MIN_EPSILON if len(problem.sites) >= 3 else 0.0


@dataclass(frozen=True)
class Task:
    """The thresholds of the task's directions and their weights (module docstring).

    Attributes:
        robustness: Omega_R [N], the uniform robustness threshold (>= 0).
        positive, negative: Omega_T+- (6 each) [N], task terms per DOF and sense (>= 0).
        weights_positive, weights_negative: weights w+-_j of the squared deficiencies (>= 0).
        directions: the direction set: ``"axes"`` (the twelve +-e_j, the paper's task) or
            ``"sphere"`` (the axes and the 60 ``(+-e_a +-e_b) / sqrt(2)``,
            :func:`dexqp.grasp.wrench_set.sphere_directions`).
        direction_robustness: the threshold [N] along every direction beyond the axes
            (>= 0); None: ``robustness``.
        ellipsoid: a 6x6 symmetric positive semi-definite A [N^2] or None: the threshold
            along every direction u of the set is at least ``sqrt(u^T A u)`` (the task
            wrench ellipsoid ``{A^(1/2) v : |v| <= 1}`` inside the wrench set, sampled
            along the set's directions).
        direction_weight: the weight of the squared deficiency of every direction beyond
            the axes (>= 0).
        min_epsilon: the least signed L1 epsilon [N] a converged grasp must have
            (:mod:`dexqp.grasp.epsilon`; 0: not asked, nothing computed). None (the
            default, "auto" in a task file): :data:`AUTO_MIN_EPSILON` for a problem
            without a hand that requires force closure with at least three sites, else 0;
            :class:`GraspProblem` resolves it (:func:`auto_min_epsilon`).
        epsilon_weight: the weight of its squared deficiency ``max(0, min_epsilon - e)^2``.
        hold: the passive-hold load L [N per N of the largest normal force] (0: not
            asked): a converged grasp must have a squeeze, every normal force at most 1,
            that carries L along each of +-x, +-y, +-z at the centre of mass with every
            contact sticking, the contacts sharing the load as equal springs
            (:func:`dexqp.grasp.internal_forces.passive_hold_margin` >= 0). None ("auto"
            in a task file): :func:`auto_hold`.
    """

    robustness: float = 0.5
    positive: tuple[float, ...] = (0.0,) * 6
    negative: tuple[float, ...] = (0.0,) * 6
    weights_positive: tuple[float, ...] = (1.0,) * 6
    weights_negative: tuple[float, ...] = (1.0,) * 6
    directions: str = "axes"
    direction_robustness: float | None = None
    ellipsoid: tuple[tuple[float, ...], ...] | None = None
    direction_weight: float = 1.0
    min_epsilon: float | None = None
    epsilon_weight: float = 1.0
    hold: float | None = None

    def __post_init__(self):
        _set(self, "robustness", L.THRESHOLD.check("task.robustness", self.robustness))
        for name in ("positive", "negative"):
            _set(self, name, L.THRESHOLD.vector(f"task.{name}", getattr(self, name), 6))
        for name in ("weights_positive", "weights_negative"):
            _set(self, name, L.WEIGHT.vector(f"task.{name}", getattr(self, name), 6))
        if not isinstance(self.directions, str) or self.directions not in DIRECTION_SETS:
            raise InputError("task.directions", " or ".join(f'"{d}"' for d in DIRECTION_SETS),
                             self.directions)  # fmt: skip
        if self.direction_robustness is not None:
            _set(
                self,
                "direction_robustness",
                L.THRESHOLD.check("task.direction_robustness", self.direction_robustness),
            )
        if self.ellipsoid is not None:
            _set(self, "ellipsoid", _ellipsoid(self.ellipsoid))
        for name in ("direction_weight", "epsilon_weight"):
            _set(self, name, L.WEIGHT.check(f"task.{name}", getattr(self, name)))
        if isinstance(self.min_epsilon, str) and self.min_epsilon == "auto":
            _set(self, "min_epsilon", None)
        if self.min_epsilon is not None:
            _set(self, "min_epsilon", L.THRESHOLD.check("task.min_epsilon", self.min_epsilon))
        if isinstance(self.hold, str) and self.hold == "auto":
            _set(self, "hold", None)
        if self.hold is not None:
            _set(self, "hold", L.THRESHOLD.check("task.hold", self.hold))

    @property
    def direction_vectors(self) -> np.ndarray:
        """(D, 6) the task's unit directions: the twelve of
        :data:`dexqp.grasp.wrench_set.DIRECTIONS` first, then the set's others."""
        return DIRECTIONS if self.directions == "axes" else sphere_directions()

    def ellipsoid_thresholds(self, directions) -> np.ndarray:
        """``sqrt(u^T A u)`` [N] along each row u of ``directions`` (m, 6); zeros without
        an ellipsoid."""
        U = np.atleast_2d(np.asarray(directions, dtype=float))
        if self.ellipsoid is None:
            return np.zeros(U.shape[0])
        A = np.asarray(self.ellipsoid)
        return np.sqrt(np.maximum(np.einsum("md,de,me->m", U, A, U), 0.0))

    def _raised(self, t: np.ndarray, directions) -> np.ndarray:
        return t if self.ellipsoid is None else np.maximum(t, self.ellipsoid_thresholds(directions))

    @property
    def t_plus(self) -> np.ndarray:
        """(6,) t+ = Omega_R + Omega_T+ [N] (at least ``sqrt(A_jj)`` with an ellipsoid)."""
        return self._raised(self.robustness + np.asarray(self.positive), DIRECTIONS[:6])

    @property
    def t_minus(self) -> np.ndarray:
        """(6,) t- = Omega_R + Omega_T- [N] (at least ``sqrt(A_jj)`` with an ellipsoid)."""
        return self._raised(self.robustness + np.asarray(self.negative), DIRECTIONS[6:])

    @property
    def extra_thresholds(self) -> np.ndarray:
        """(D - 12,) the thresholds [N] of the directions beyond the axes:
        ``max(direction_robustness, sqrt(u^T A u))``."""
        U = self.direction_vectors[12:]
        base = self.robustness if self.direction_robustness is None else self.direction_robustness
        return self._raised(np.full(U.shape[0], float(base)), U)

    @property
    def thresholds(self) -> np.ndarray:
        """(D,) [t+ ; t- ; extra], in the order of :attr:`direction_vectors`."""
        if self.directions == "axes":
            return np.concatenate([self.t_plus, self.t_minus])
        return np.concatenate([self.t_plus, self.t_minus, self.extra_thresholds])

    @property
    def weights(self) -> np.ndarray:
        """(D,) [w+ ; w- ; direction_weight ...]."""
        w = np.concatenate([self.weights_positive, self.weights_negative])
        extra = self.direction_vectors.shape[0] - 12
        return np.concatenate([w, np.full(extra, self.direction_weight)]) if extra else w

    def to_json(self) -> dict:
        """The direction keys of the result's ``task`` block (docs/definitions.md)."""
        extra = self.extra_thresholds
        return {
            "directions": self.directions,
            "direction_count": int(self.direction_vectors.shape[0]),
            "direction_thresholds": extra.tolist(),
            "ellipsoid": None if self.ellipsoid is None else [list(r) for r in self.ellipsoid],
            "min_epsilon": self.min_epsilon,
            "hold": self.hold,
        }


@dataclass(frozen=True)
class ContactModel:
    """Point contact with friction and the normalisation of wrenches.

    Attributes:
        friction: mu (> 0).
        cone_edges: k, edges of the friction pyramid (>= 3).
        torque_scale: rho [m] (> 0), or None for the surface's default (docs/definitions.md,
            torque scale).
        center_of_mass: c (3,) [m], or None for the surface's default.
        torsional_friction: gamma [m] of the soft-finger model (moment about the normal
            ``|m| <= gamma f_n``); 0 for hard point contacts.
    """

    friction: float = 0.5
    cone_edges: int = 4
    torque_scale: float | None = None
    center_of_mass: tuple[float, float, float] | None = None
    torsional_friction: float = 0.0

    def __post_init__(self):
        _set(self, "friction", L.FRICTION.check("contact.friction", self.friction))
        _set(self, "cone_edges", L.CONE_EDGES.check("contact.cone_edges", self.cone_edges))
        _set(
            self,
            "torsional_friction",
            L.TORSIONAL_FRICTION.check("contact.torsional_friction", self.torsional_friction),
        )
        if self.torque_scale is not None:
            _set(self, "torque_scale", L.LENGTH.check("object.torque_scale", self.torque_scale))
        if self.center_of_mass is not None:
            _set(
                self,
                "center_of_mass",
                L.COORDINATE.vector("object.center_of_mass", self.center_of_mass, 3),
            )


@dataclass(frozen=True)
class SiteSpec:
    """An interaction site: name, start point [m] (projected onto the surface), fixed or free."""

    name: str
    start: tuple[float, float, float]
    fixed: bool = False

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise InputError("sites.name", "a non-empty string", self.name)
        where = f"sites[{L.shorten(self.name)}]"
        _set(self, "start", L.COORDINATE.vector(f"{where}.start", self.start, 3))
        _set(self, "fixed", L.flag(f"{where}.fixed", self.fixed))


@dataclass(frozen=True)
class Load:
    """The load the final grasp must hold (the paper's "internal forces of the interaction").

    Attributes:
        mass: m [kg] of the object; gravity ``m g`` acts at the centre of mass along
            ``gravity_direction`` (g = 9.81 m/s^2).
        gravity_direction: (3,) direction of gravity in the object frame.
        task_wrench: (6,) extra external wrench [N, N m] (torque about c), not scaled by rho.
        cone: "soc" (the exact friction cone, Clarabel) or "pyramid" (a QP through qpsolvers).
        objective: "norm" (weighted squared norm of the forces) or "max_normal".
        margin: safety margin on the cone, in [0, 1): the cone uses (1 - margin) mu.
        cone_edges: edges of the pyramid when cone = "pyramid".
    """

    mass: float = 0.0
    gravity_direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    task_wrench: tuple[float, ...] = (0.0,) * 6
    cone: str = "soc"
    objective: str = "norm"
    margin: float = 0.0
    cone_edges: int = 8

    def __post_init__(self):
        _set(self, "mass", L.MASS.check("load.mass", self.mass))
        g = L.DIRECTION.vector("load.gravity_direction", self.gravity_direction, 3)
        if not np.linalg.norm(g) > 0:
            raise InputError("load.gravity_direction", "a nonzero 3-vector", g)
        _set(self, "gravity_direction", g)
        _set(self, "task_wrench", L.FORCE.vector("load.task_wrench", self.task_wrench, 6))
        L.choice("load.cone", self.cone, ("soc", "pyramid"))
        L.choice("load.objective", self.objective, ("norm", "max_normal"))
        _set(self, "margin", L.LOAD_MARGIN.check("load.margin", self.margin))
        _set(self, "cone_edges", L.LOAD_CONE_EDGES.check("load.cone_edges", self.cone_edges))

    def wrench(self) -> np.ndarray:
        """(6,) external wrench [N, N m] about the centre of mass: gravity plus task wrench."""
        from dexqp.grasp.forces import external_wrench

        return external_wrench(self.mass, self.gravity_direction, self.task_wrench)


FORMULATIONS = ("support", "forces")
#: what the step minimises (docs/planner.md, "Objective"): the twelve per-axis
#: deficiencies, or the paper's residual w+ |E(T+)|^2 + w- |E(T-)|^2 (section 2.2)
OBJECTIVES = ("deficiency", "paper_residual")
GUIDANCE = ("auto", "off")
DIVERSITY = ("starts", "off")
#: the planner's integers and their limits (dexqp.limits, docs/limits.md)
PLANNER_INTEGERS = {
    "max_iterations": L.MAX_ITERATIONS,
    "multistart": L.MULTISTART,
    "seed": L.SEED,
    "candidates": L.CANDIDATES,
    "sample_points": L.SAMPLE_POINTS,
    "stagnation_window": L.STAGNATION_WINDOW,
}
#: the planner's numbers that must be > 0 (lengths in rho)
PLANNER_POSITIVE = (
    "trust_region",
    "trust_region_min",
    "trust_region_max",
    "stall_step",
    "max_start_distance",
)


@dataclass(frozen=True)
class PlannerSettings:
    """Settings of the migration planner; lengths are in units of the torque scale rho.

    Attributes:
        max_iterations: limit on step QPs solved.
        trust_region: initial trust-region radius (box, per site coordinate) [rho].
        trust_region_min: radius below which the planner checks for a stall [rho].
        trust_region_max: largest radius [rho].
        tolerance: a deficiency <= tolerance [N] counts as met.
        margin: the step QP aims at t + margin [N], so that met terms stay met under
            the linearisation error.
        regularization: weight of ``|ds / rho|^2`` in the step objective.
        stall_step: step of the final pattern search that certifies a stall [rho].
        max_start_distance: largest allowed distance from a start point to the surface
            [rho], checked when planning starts (:mod:`dexqp.planning.starts`).
        multistart: number of extra starts (0: only the given start points).
        seed: seed of the extra starts.
        formulation: "support" (linearised support of the pyramid) or "forces" (explicit
            edge-weight forces); see :mod:`dexqp.planning.step`.
        require_force_closure: "converged" also requires force closure of the final sites
            (exact LP test, :func:`dexqp.grasp.metrics.force_closure`); meeting the thresholds
            without it is reported as "stalled".
        metrics_linf: "auto" computes the L-infinity epsilon when its hull has at most
            6561 candidate points ((m + 1)^n), "always", or "never".
        fallback_solver: the policy when the QP backend fails on a step: "" (the default)
            stops after five failures in a row with a message naming the backend; a
            backend name tries that backend on each failed step instead.
        warm_start: pass the previous step's solution to backends that can use it.
        guidance: "auto" (global guidance for problems without a hand: start sets chosen
            from the object model, :mod:`dexqp.planning.candidates`) or "off" (only the
            given starts, the local migration alone).
        diversity: with guidance, "starts" (the guided sets are searched with the sample
            points near the user's free starts weighted up, so that the starts choose
            among the good sets, :func:`dexqp.planning.guidance.start_emphasis`; the best
            sets when no such set meets the task) or "off" (the best sets of the object
            model whatever the starts).
        candidates: with guidance, how many start sets are tried at most (the user's
            start among them), in order of their score.
        sample_points: with guidance, N, the object model's sample points (the default is
            the model's :data:`dexqp.grasp.object_model.DEFAULT_COUNT`).
        stagnation_window, stagnation_tol: with guidance, a candidate's run stops when
            its last ``stagnation_window`` accepted steps together lowered the merit by
            less than ``stagnation_tol`` (relative); see docs/planner.md for the
            measured defaults.
        objective: what the steps minimise: "deficiency" (``sum_j w_j delta_j^2``) or
            "paper_residual" (``w+ |E(T+)|^2 + w- |E(T-)|^2``, the paper's 6-D residual
            in the canonical basis, :mod:`dexqp.grasp.residual`; the task's axes only,
            one weight per sense, the ``support`` formulation). The epsilon term and
            the hand's terms are added to either.
    """

    max_iterations: int = 200
    trust_region: float = 0.2
    trust_region_min: float = 1e-6
    trust_region_max: float = 1.0
    tolerance: float = 1e-6
    margin: float = 1e-4
    regularization: float = 1e-6
    stall_step: float = 1e-4
    max_start_distance: float = 0.5
    multistart: int = 0
    seed: int = 0
    formulation: str = "support"
    require_force_closure: bool = True
    metrics_linf: str = "auto"
    fallback_solver: str = ""
    warm_start: bool = True
    guidance: str = "auto"
    diversity: str = "starts"
    candidates: int = 8
    sample_points: int = DEFAULT_COUNT
    stagnation_window: int = 5
    stagnation_tol: float = 0.01
    objective: str = "deficiency"

    def __post_init__(self):
        for name, limit in PLANNER_INTEGERS.items():
            _set(self, name, limit.check(f"planner.{name}", getattr(self, name)))
        for name in PLANNER_POSITIVE:
            v = L.PLANNER_NUMBER.check(f"planner.{name}", getattr(self, name))
            if not v > 0:
                raise InputError(f"planner.{name}", "a number > 0", v)
            _set(self, name, v)
        for name in ("tolerance", "margin", "regularization", "stagnation_tol"):
            _set(self, name, L.PLANNER_NUMBER.check(f"planner.{name}", getattr(self, name)))
        if not isinstance(self.fallback_solver, str):
            raise InputError(
                "planner.fallback_solver", "a backend name (a string)", self.fallback_solver
            )
        if not self.trust_region_min <= self.trust_region <= self.trust_region_max:
            raise InputError(
                "planner.trust_region",
                "trust_region_min <= trust_region <= trust_region_max",
                (self.trust_region_min, self.trust_region, self.trust_region_max),
            )
        for name in ("require_force_closure", "warm_start"):
            _set(self, name, L.flag(f"planner.{name}", getattr(self, name)))
        L.choice("planner.metrics_linf", self.metrics_linf, ("auto", "always", "never"))
        L.choice("planner.guidance", self.guidance, GUIDANCE)
        L.choice("planner.diversity", self.diversity, DIVERSITY)
        L.choice("planner.formulation", self.formulation, FORMULATIONS)
        L.choice("planner.objective", self.objective, OBJECTIVES)


@dataclass(frozen=True)
class GraspProblem:
    """Everything the planner needs: object surface, task, contact model, sites, settings,
    and optionally a hand (:class:`dexqp.hand.setup.HandSetup`; then one site per finger).

    ``center`` and ``rho`` give the resolved centre of mass and torque scale.
    """

    surface: Surface
    task: Task = field(default_factory=Task)
    contact: ContactModel = field(default_factory=ContactModel)
    sites: tuple[SiteSpec, ...] = ()
    settings: PlannerSettings = field(default_factory=PlannerSettings)
    solver: str = "clarabel"
    source: str | None = None  # the task file, if any
    name: str = "grasp"
    hand: HandSetup | None = None
    load: Load | None = None

    def __post_init__(self):
        self._check_parts()
        sites = tuple(self.sites)
        object.__setattr__(self, "sites", sites)
        if not sites:
            raise InputError("sites", "at least one site", [])
        if len(sites) > L.SITES_MAX:
            raise InputError("sites", f"at most {L.SITES_MAX} sites", len(sites))
        names = [s.name for s in sites]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InputError("sites.name", "unique site names", dup)
        if all(s.fixed for s in sites):
            raise InputError("sites", "at least one site that is not fixed", names)
        if self.hand is not None and names != list(self.hand.fingers):
            raise InputError(
                "sites.name", f"one site per hand finger, named {list(self.hand.fingers)}", names
            )
        if self.task.min_epsilon is None:
            _set(self, "task", replace(self.task, min_epsilon=auto_min_epsilon(self)))
        if self.task.hold is None:
            _set(self, "task", replace(self.task, hold=auto_hold(self)))
        if self.settings.objective == "paper_residual":
            self._check_paper_residual()
        if self.contact.center_of_mass is None and self.surface.default_center_of_mass() is None:
            raise InputError(
                "object.center_of_mass",
                "a centre of mass (the surface is not watertight, so none can be computed)",
                None,
            )

    def _check_paper_residual(self) -> None:
        """What ``planner.objective = "paper_residual"`` needs: the paper's task vector
        (the twelve axes), one weight per sense and the ``support`` formulation."""
        why = 'with planner.objective = "paper_residual"'
        if self.task.directions != "axes":
            raise InputError("task.directions", f'"axes" (the paper\'s task vector) {why}',
                             self.task.directions)  # fmt: skip
        for name in ("weights_positive", "weights_negative"):
            w = getattr(self.task, name)
            if len(set(w)) != 1:
                raise InputError(f"task.{name}", f"six equal weights (one per sense) {why}", w)
        if self.settings.formulation != "support":
            raise InputError("planner.formulation", f'"support" {why}', self.settings.formulation)

    @property
    def residual_weights(self) -> tuple[float, float]:
        """``(w+, w-)`` of the paper-residual objective: the task's weights of each sense
        (their first entry; the six are equal when that objective is chosen)."""
        return float(self.task.weights_positive[0]), float(self.task.weights_negative[0])

    def _check_parts(self) -> None:
        """Each part of the value type it must be (a Python caller may pass anything)."""
        parts = [
            ("surface", Surface, "a Surface (dexqp.geometry: Sphere, MeshSurface, ...)"),
            ("task", Task, "a Task"),
            ("contact", ContactModel, "a ContactModel"),
            ("settings", PlannerSettings, "a PlannerSettings"),
        ]
        for name, kind, what in parts:
            if not isinstance(getattr(self, name), kind):
                raise InputError(name, what, type(getattr(self, name)).__name__)
        if not isinstance(self.sites, (list, tuple)) or not all(
            isinstance(s, SiteSpec) for s in self.sites
        ):
            raise InputError("sites", "a list of SiteSpec", type(self.sites).__name__)
        if self.load is not None and not isinstance(self.load, Load):
            raise InputError("load", "a Load or None", type(self.load).__name__)
        if self.hand is not None:
            from dexqp.hand.setup import HandSetup  # only with a hand (it loads Pinocchio)

            if not isinstance(self.hand, HandSetup):
                raise InputError("hand", "a HandSetup or None", type(self.hand).__name__)
        L.text("solver", self.solver)
        L.text("name", self.name)
        if self.source is not None and not isinstance(self.source, str):
            raise InputError("source", "a file name or None", self.source)

    @property
    def center(self) -> np.ndarray:
        """(3,) centre of mass c [m]."""
        if self.contact.center_of_mass is not None:
            return np.asarray(self.contact.center_of_mass, dtype=float)
        return np.asarray(self.surface.default_center_of_mass(), dtype=float)

    @property
    def rho(self) -> float:
        """Torque scale rho [m]."""
        if self.contact.torque_scale is not None:
            return float(self.contact.torque_scale)
        return float(self.surface.default_torque_scale(self.center))

    def with_solver(self, solver: str) -> GraspProblem:
        return replace(self, solver=solver)

    def with_settings(self, **changes) -> GraspProblem:
        return replace(self, settings=replace(self.settings, **changes))
