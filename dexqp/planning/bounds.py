"""The task's bounds: whether n contacts could meet the task's thresholds at all.

The support of n sites along D_j is a sum of per-site contributions (docs/definitions.md),
so with the fixed sites F (their actual contributions ``c_j(p_i)``, pyramid and frame as
planned) and ``n_free`` free sites

    B_j = sum_{i in F} c_j(p_i) + n_free * best_j                                  [N]

where ``best_j`` is the upper bound of one contact's contribution anywhere on the surface
(:func:`dexqp.grasp.bounds.single_contact_bound`, resolution term included). No placement
of the sites has a support above B_j, so a threshold ``t_j > B_j + tolerance`` cannot be
met (a converged plan has ``h_j >= t_j - tolerance``): the task is "infeasible" and must be
relaxed. The same holds along every direction of a larger task set (``task.directions``):
its one-contact bound comes from the same cover with the general-direction resolution
term (:mod:`dexqp.grasp.bounds`), computed apart from the twelve axes' (which stay the
cached values they were). With a hand the same bound holds (fingertips only restrict
where sites go); it is not narrowed to the reachable part of the surface (docs/planner.md).

The signed L1 epsilon (``task.min_epsilon``, :mod:`dexqp.grasp.epsilon`) is the least
support of ``conv{w_ij}`` over unit directions, and that support along D_j is the best
single wrench, ``max_ij D_j . w_ij <= max(best_j [a free site], c_j(p_i) [fixed i])``; so

    e <= E = min_j max(best_j, max_{i in F} c_j(p_i))                              [N]

over the task's directions, and ``min_epsilon > E + tolerance`` cannot be met either.

Joint bound (:func:`joint_bound`). The B_j bound each axis alone, but one contact cannot
be the best along every axis at once. For weights ``y_j >= 0`` with ``sum y_j = 1`` over
the axes with ``t_j > 0``, every contact p of the surface lies in a cell Z of the cover,
where ``c_j(p) <= U_Zj`` along all twelve together
(:func:`dexqp.grasp.bounds.cover_bounds`), so any placement of the free sites has

    sum_j y_j h_j / t_j <= Y = sum_j y_j b_j / t_j + n_free max_Z sum_j y_j U_Zj / t_j

(b_j the fixed sites' supports), while meeting every threshold (``h_j >= t_j - tol``)
needs ``sum_j y_j h_j / t_j >= 1 - tol sum_j y_j / t_j``. When Y is below that, no
placement meets the task: it is infeasible, whatever any planner does. Every y gives a
valid bound; the best one solves a linear program (the minimax dual of choosing n_free
cells, fractions allowed): :func:`joint_bound` solves it on the object model's sample
points and bounds the weighted contribution over the whole surface with
:func:`dexqp.grasp.bounds.weighted_bound` (a mesh's faces refined by branch and bound
until every cell is below the target ``(needed - sum_j y_j b_j / t_j) / n_free`` or a
reference point reaches it). The planner asks for it only when the guidance finds no
set that meets the thresholds (:func:`dexqp.planning.planner.guided_plan`).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from dexqp.grasp.bounds import SingleContactBound, single_contact_bound
from dexqp.grasp.contact import Contacts
from dexqp.grasp.wrench_set import direction_names, site_supports
from dexqp.planning.problem import GraspProblem

#: how many joint bounds :func:`joint_bound` keeps
JOINT_MEMO_SIZE = 16
_JOINT: OrderedDict = OrderedDict()
#: the joint bound's cells are refined until they are this fraction below the target,
#: so that a certificate never rests on the last digits of the arithmetic
JOINT_MARGIN = 1e-3


@dataclass(frozen=True)
class JointBound:
    """The weighted-sum bound of the free sites' supports along the axes (module
    docstring, "Joint bound").

    Attributes:
        weights: (12,) y_j (>= 0, sum 1; 0 where t_j = 0).
        bound: Y, the largest ``sum_j y_j h_j / t_j`` of any placement.
        needed: ``1 - tol sum_j y_j / t_j``, the least of a placement meeting the task.
        reached: ``sum_j y_j b_j / t_j + n_free`` times the best reference point's
            weighted contribution (what the bound's cover itself reaches; <= bound).
        cells: the cells of the surface's cover evaluated.
        time_s: time to compute it [s].
    """

    weights: np.ndarray
    bound: float
    needed: float
    reached: float
    cells: int
    time_s: float

    @property
    def certified(self) -> bool:
        """Y < needed: no placement meets every threshold."""
        return bool(self.bound < self.needed)

    def message(self, names) -> str:
        terms = " + ".join(f"{w:.3g} {names[j]}/t" for j, w in enumerate(self.weights) if w > 1e-3)
        return (
            f"no placement meets every axis at once: {terms} is at most {self.bound:.4g} "
            f"on this object (its best cell reaches {self.reached:.3g}), and meeting the "
            f"thresholds needs {self.needed:.4g}"
        )

    def to_json(self, names) -> dict:
        return {
            "weights": {names[j]: float(w) for j, w in enumerate(self.weights)},
            "bound": float(self.bound),
            "needed": float(self.needed),
            "reached": float(self.reached),
            "certified": self.certified,
            "cells": self.cells,
            "time_s": self.time_s,
        }


@dataclass(frozen=True)
class TaskBounds:
    """The bounds B_j of a problem's thresholds (module docstring).

    Attributes:
        upper: (D,) B_j [N], in the order of the task's directions (the twelve axes
            ``Fx+ .. Mz+, Fx- .. Mz-`` first).
        thresholds: (D,) t_j [N]; tolerance: the plan's tolerance [N].
        contacts: n, the number of sites; free: how many are free.
        single: the one-contact bound of the twelve axes it is built from.
        time_s: time to compute it [s].
        directions: (D, 6) the task's directions (None: the twelve axes).
        extra: the one-contact bound of the directions beyond the axes, or None.
        epsilon_upper: E [N], the bound of the signed L1 epsilon (module docstring).
        min_epsilon: the task's min_epsilon [N] (0: not asked).
    """

    upper: np.ndarray
    thresholds: np.ndarray
    tolerance: float
    contacts: int
    free: int
    single: SingleContactBound
    time_s: float
    directions: np.ndarray | None = None
    extra: SingleContactBound | None = None
    epsilon_upper: float = np.inf
    min_epsilon: float = 0.0
    joint: JointBound | None = None

    @property
    def epsilon_exceeded(self) -> bool:
        """``min_epsilon > E + tolerance`` (never when no epsilon is asked)."""
        return self.min_epsilon > 0 and self.min_epsilon > self.epsilon_upper + self.tolerance

    @property
    def names(self) -> list[str]:
        """The directions' names (:func:`dexqp.grasp.wrench_set.direction_names`)."""
        return direction_names(self.directions)

    @property
    def exceeded(self) -> list[int]:
        """Indices j with ``t_j > B_j + tolerance``."""
        return [int(j) for j in np.flatnonzero(self.thresholds > self.upper + self.tolerance)]

    @property
    def infeasible(self) -> bool:
        joint = self.joint is not None and self.joint.certified
        return bool(self.exceeded) or self.epsilon_exceeded or joint

    def message(self) -> str:
        """ "the task must be relaxed: with 4 contacts My- is at most 0.94 on this object;
        asked 1" (one clause per exceeded DOF)."""
        names = self.names
        t, b = self.thresholds, self.upper
        parts = [
            f"{names[j]} is at most {b[j]:.3g} on this object; asked {t[j]:g}"
            for j in self.exceeded
        ]
        if self.epsilon_exceeded:
            parts.append(
                f"epsilon is at most {self.epsilon_upper:.3g} on this object; "
                f"asked {self.min_epsilon:g}"
            )
        if self.joint is not None and self.joint.certified:
            parts.append(self.joint.message(names))
        return f"the task must be relaxed: with {self.contacts} contacts " + ", ".join(parts)

    def to_json(self) -> dict:
        """The ``bounds`` block of dexqp.result/1 (docs/definitions.md)."""

        def finite(v):
            return [None if not np.isfinite(x) else float(x) for x in v]

        def pair(v):
            v = finite(v)
            return {"positive": v[:6], "negative": v[6:12]}

        out = {
            **pair(self.upper),
            "contacts": self.contacts,
            "free": self.free,
            "single_contact": pair(self.single.best),
            "resolution": pair(self.single.resolution),
            "cells": self.single.cells,
            "method": self.single.method,
            "exceeded": [self.names[j] for j in self.exceeded],
            "time_s": self.time_s,
        }
        if self.extra is not None:
            out["directions"] = {
                "upper": finite(self.upper[12:]),
                "single_contact": finite(self.extra.best),
                "resolution": finite(self.extra.resolution),
            }
        if self.joint is not None:
            out["joint"] = self.joint.to_json(self.names)
        if self.min_epsilon > 0:
            out["epsilon"] = {
                "upper": finite([self.epsilon_upper])[0],
                "exceeded": self.epsilon_exceeded,
            }
        return out


def task_bounds(problem: GraspProblem, fixed_points=None) -> TaskBounds:
    """The :class:`TaskBounds` of ``problem``. ``fixed_points``: the projected sites
    (:func:`dexqp.planning.starts.project_starts`, in the problem's order), needed only
    when some site is fixed (else the fixed starts are located on the surface here)."""
    t0 = time.perf_counter()
    c = problem.contact
    gamma = c.torsional_friction
    single = single_contact_bound(
        problem.surface, c.friction, problem.center, problem.rho, gamma,
        seed=problem.settings.seed,
    )  # fmt: skip
    D = problem.task.direction_vectors
    extra = None
    best = single.best
    if D.shape[0] > 12:
        extra = single_contact_bound(
            problem.surface, c.friction, problem.center, problem.rho, gamma,
            seed=problem.settings.seed, directions=D[12:],
        )  # fmt: skip
        best = np.concatenate([best, extra.best])
    fixed = [i for i, s in enumerate(problem.sites) if s.fixed]
    n_free = len(problem.sites) - len(fixed)
    upper = n_free * best
    single_best = best if n_free else np.zeros_like(best)  # E: the best single wrench
    if fixed:
        if fixed_points:
            pts = [fixed_points[i] for i in fixed]
        else:
            pts = [problem.surface.locate(np.asarray(problem.sites[i].start)) for i in fixed]
        W = Contacts.from_points(pts, derivatives=False).wrenches(
            c.friction, c.cone_edges, problem.center, problem.rho, gamma or None
        )
        per_site = site_supports(W, D)  # (D, n_fixed)
        upper = upper + per_site.sum(axis=1)
        single_best = np.maximum(single_best, per_site.max(axis=1))
    return TaskBounds(
        upper,
        problem.task.thresholds,
        problem.settings.tolerance,
        len(problem.sites),
        n_free,
        single,
        time.perf_counter() - t0,
        None if extra is None else D,
        extra,
        float(single_best.min()),
        problem.task.min_epsilon,
    )


def joint_bound(problem: GraspProblem, C, base, n_free: int) -> JointBound | None:
    """The :class:`JointBound` of ``problem`` (module docstring, "Joint bound"): ``C``
    (N, >= 12) the object model's contributions [N] (the twelve axes first), ``base``
    (>= 12,) the fixed sites' supports [N], ``n_free`` the free sites. None when no
    threshold is positive or no site is free. Memoised per surface, C (the object
    model's array, by identity), contact, task and fixed supports: every plan of a
    batch asks the same."""
    c = problem.contact
    key = (
        id(C),
        float(c.friction),
        np.asarray(problem.center, dtype=float).tobytes(),
        float(problem.rho),
        float(c.torsional_friction or 0.0),
        np.asarray(problem.task.thresholds, dtype=float)[:12].tobytes(),
        float(problem.settings.tolerance),
        np.asarray(base, dtype=float)[:12].tobytes(),
        int(n_free),
        int(problem.settings.seed),
    )
    hit = _JOINT.get(key)
    if hit is not None and hit[0] is C and hit[1] is problem.surface:
        _JOINT.move_to_end(key)
        return hit[2]
    found = _joint_bound(problem, C, base, n_free)
    _JOINT[key] = (C, problem.surface, found)  # C and the surface kept alive: ids stay theirs
    while len(_JOINT) > JOINT_MEMO_SIZE:
        _JOINT.popitem(last=False)
    return found


def _joint_bound(problem: GraspProblem, C, base, n_free: int) -> JointBound | None:
    from scipy.optimize import linprog

    from dexqp.grasp.bounds import weighted_bound

    t0 = time.perf_counter()
    t = np.asarray(problem.task.thresholds, dtype=float)[:12]
    pos = np.flatnonzero(t > 0)
    if pos.size == 0 or n_free < 1:
        return None
    P = pos.size
    b = np.asarray(base, dtype=float)[:12][pos] / t[pos]  # (P,)
    rows = np.asarray(C, dtype=float)[:, :12][:, pos] / t[pos]  # (N, P)
    # y: min s  s.t.  (n_free rows + b) y <= s for every sample point, sum y = 1, y >= 0
    res = linprog(
        np.r_[np.zeros(P), 1.0],
        A_ub=np.hstack([n_free * rows + b, -np.ones((rows.shape[0], 1))]),
        b_ub=np.zeros(rows.shape[0]),
        A_eq=np.r_[np.ones(P), 0.0][None],
        b_eq=[1.0],
        bounds=[(0.0, None)] * P + [(None, None)],
        method="highs",
    )
    y = np.full(P, 1.0 / P) if res.status != 0 else np.maximum(res.x[:P], 0.0)
    y = y / y.sum()
    weights = np.zeros(12)
    weights[pos] = y
    w = np.zeros(12)
    w[pos] = y / t[pos]  # sum_j w_j c_j = sum_j y_j c_j / t_j
    needed = 1.0 - problem.settings.tolerance * float(w.sum())
    c = problem.contact
    found = weighted_bound(
        problem.surface, w, c.friction, problem.center, problem.rho, c.torsional_friction,
        target=(1.0 - JOINT_MARGIN) * (needed - float(b @ y)) / n_free,
        seed=problem.settings.seed,
    )  # fmt: skip
    bound = float(b @ y) + n_free * found.upper
    reached = float(b @ y) + n_free * found.lower
    return JointBound(weights, bound, needed, reached, found.cells, time.perf_counter() - t0)
