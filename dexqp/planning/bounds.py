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
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dexqp.grasp.bounds import SingleContactBound, single_contact_bound
from dexqp.grasp.contact import Contacts
from dexqp.grasp.wrench_set import direction_names, site_supports
from dexqp.planning.problem import GraspProblem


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
        return bool(self.exceeded) or self.epsilon_exceeded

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
