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

from dexqp.errors import InputError
from dexqp.geometry.surface import Surface
from dexqp.grasp.object_model import DEFAULT_COUNT
from dexqp.grasp.wrench_set import DIRECTIONS, DOF_NAMES, sphere_directions

if TYPE_CHECKING:
    from dexqp.hand.setup import HandSetup


def _six(key: str, value, minimum: float | None = 0.0) -> tuple[float, ...]:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise InputError(key, f"6 finite numbers ({', '.join(DOF_NAMES)})", value)
    if minimum is not None and np.any(v < minimum):
        raise InputError(key, f"6 numbers >= {minimum:g}", value)
    return tuple(float(x) for x in v)


def _finite(key: str, value, minimum: float | None = None, strict: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(key, "a number", value) from None
    if isinstance(value, bool) or not np.isfinite(v):
        raise InputError(key, "a finite number", value)
    if minimum is not None and (v <= minimum if strict else v < minimum):
        raise InputError(key, f"a number {'>' if strict else '>='} {minimum:g}", value)
    return v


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
            (:mod:`dexqp.grasp.epsilon`; 0: not asked, nothing computed).
        epsilon_weight: the weight of its squared deficiency ``max(0, min_epsilon - e)^2``.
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
    min_epsilon: float = 0.0
    epsilon_weight: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "robustness", _finite("task.robustness", self.robustness, 0.0))
        for name in ("positive", "negative", "weights_positive", "weights_negative"):
            object.__setattr__(self, name, _six(f"task.{name}", getattr(self, name)))
        if self.directions not in DIRECTION_SETS:
            raise InputError("task.directions", " or ".join(f'"{d}"' for d in DIRECTION_SETS),
                             self.directions)  # fmt: skip
        if self.direction_robustness is not None:
            object.__setattr__(
                self,
                "direction_robustness",
                _finite("task.direction_robustness", self.direction_robustness, 0.0),
            )
        if self.ellipsoid is not None:
            object.__setattr__(self, "ellipsoid", _ellipsoid(self.ellipsoid))
        for name in ("direction_weight", "min_epsilon", "epsilon_weight"):
            object.__setattr__(self, name, _finite(f"task.{name}", getattr(self, name), 0.0))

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
        object.__setattr__(
            self, "friction", _finite("contact.friction", self.friction, 0.0, strict=True)
        )
        k = self.cone_edges
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 3:
            raise InputError("contact.cone_edges", "an integer >= 3", k)
        object.__setattr__(
            self,
            "torsional_friction",
            _finite("contact.torsional_friction", self.torsional_friction, 0.0),
        )
        if self.torque_scale is not None:
            object.__setattr__(
                self,
                "torque_scale",
                _finite("object.torque_scale", self.torque_scale, 0.0, strict=True),
            )
        if self.center_of_mass is not None:
            c = np.asarray(self.center_of_mass, dtype=float).reshape(-1)
            if c.shape != (3,) or not np.all(np.isfinite(c)):
                raise InputError("object.center_of_mass", "3 finite numbers", self.center_of_mass)
            object.__setattr__(self, "center_of_mass", tuple(float(x) for x in c))


@dataclass(frozen=True)
class SiteSpec:
    """An interaction site: name, start point [m] (projected onto the surface), fixed or free."""

    name: str
    start: tuple[float, float, float]
    fixed: bool = False

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise InputError("sites.name", "a non-empty string", self.name)
        s = np.asarray(self.start, dtype=float).reshape(-1)
        if s.shape != (3,) or not np.all(np.isfinite(s)):
            raise InputError(f"sites[{self.name}].start", "3 finite numbers", self.start)
        object.__setattr__(self, "start", tuple(float(x) for x in s))
        if not isinstance(self.fixed, (bool, np.bool_)):
            raise InputError(f"sites[{self.name}].fixed", "true or false", self.fixed)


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
        object.__setattr__(self, "mass", _finite("load.mass", self.mass, 0.0))
        g = np.asarray(self.gravity_direction, dtype=float).reshape(-1)
        if g.shape != (3,) or not np.all(np.isfinite(g)) or np.linalg.norm(g) == 0:
            raise InputError("load.gravity_direction", "a nonzero 3-vector", self.gravity_direction)
        object.__setattr__(self, "task_wrench", _six("load.task_wrench", self.task_wrench, None))
        if self.cone not in ("soc", "pyramid"):
            raise InputError("load.cone", '"soc" or "pyramid"', self.cone)
        if self.objective not in ("norm", "max_normal"):
            raise InputError("load.objective", '"norm" or "max_normal"', self.objective)
        m = _finite("load.margin", self.margin, 0.0)
        if m >= 1:
            raise InputError("load.margin", "a number in [0, 1)", self.margin)
        k = self.cone_edges
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 3:
            raise InputError("load.cone_edges", "an integer >= 3", k)

    def wrench(self) -> np.ndarray:
        """(6,) external wrench [N, N m] about the centre of mass: gravity plus task wrench."""
        from dexqp.grasp.forces import external_wrench

        return external_wrench(self.mass, self.gravity_direction, self.task_wrench)


FORMULATIONS = ("support", "forces")
GUIDANCE = ("auto", "off")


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
        candidates: with guidance, how many start sets are tried at most (the user's
            start among them), in order of their score.
        sample_points: with guidance, N, the object model's sample points (the default is
            the model's :data:`dexqp.grasp.object_model.DEFAULT_COUNT`).
        stagnation_window, stagnation_tol: with guidance, a candidate's run stops when
            its last ``stagnation_window`` accepted steps together lowered the merit by
            less than ``stagnation_tol`` (relative); see docs/planner.md for the
            measured defaults.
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
    candidates: int = 8
    sample_points: int = DEFAULT_COUNT
    stagnation_window: int = 5
    stagnation_tol: float = 0.01

    def __post_init__(self):
        for name in (
            "max_iterations",
            "multistart",
            "seed",
            "candidates",
            "sample_points",
            "stagnation_window",
        ):
            v = getattr(self, name)
            lo = 0 if name in ("multistart", "seed") else 1
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise InputError(f"planner.{name}", f"an integer >= {lo}", v)
        for name in (
            "trust_region",
            "trust_region_min",
            "trust_region_max",
            "stall_step",
            "max_start_distance",
        ):
            object.__setattr__(
                self, name, _finite(f"planner.{name}", getattr(self, name), 0.0, strict=True)
            )
        for name in ("tolerance", "margin", "regularization", "stagnation_tol"):
            object.__setattr__(self, name, _finite(f"planner.{name}", getattr(self, name), 0.0))
        if not self.trust_region_min <= self.trust_region <= self.trust_region_max:
            raise InputError(
                "planner.trust_region",
                "trust_region_min <= trust_region <= trust_region_max",
                (self.trust_region_min, self.trust_region, self.trust_region_max),
            )
        if not isinstance(self.require_force_closure, (bool, np.bool_)):
            raise InputError(
                "planner.require_force_closure", "true or false", self.require_force_closure
            )
        if not isinstance(self.warm_start, (bool, np.bool_)):
            raise InputError("planner.warm_start", "true or false", self.warm_start)
        if self.metrics_linf not in ("auto", "always", "never"):
            raise InputError(
                "planner.metrics_linf", '"auto", "always" or "never"', self.metrics_linf
            )
        if self.guidance not in GUIDANCE:
            raise InputError("planner.guidance", f"one of {list(GUIDANCE)}", self.guidance)
        if self.formulation not in FORMULATIONS:
            raise InputError(
                "planner.formulation", f"one of {list(FORMULATIONS)}", self.formulation
            )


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
        sites = tuple(self.sites)
        object.__setattr__(self, "sites", sites)
        if not sites:
            raise InputError("sites", "at least one site", [])
        if len(sites) > 8:
            raise InputError("sites", "at most 8 sites", len(sites))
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
        if self.contact.center_of_mass is None and self.surface.default_center_of_mass() is None:
            raise InputError(
                "object.center_of_mass",
                "a centre of mass (the surface is not watertight, so none can be computed)",
                None,
            )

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
