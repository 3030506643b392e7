"""Where a plan starts: the checks a problem passes before its first step, and its start sites.

Reading a task file only builds the model (:mod:`dexqp.io.taskfile`); what depends on
the installed backends or on the surface's projection is checked here, when planning
(or ``dexqp check``) starts:

- every QP backend the plan may call is installed: the step QPs' ``solver``, the
  ``planner.fallback_solver`` and, with a hand, ``hand.ik_solver``;
- every start point ``x_i`` lies within ``max_start_distance * rho`` of the surface and
  is replaced by its closest surface point ``s_i = argmin_{s in S} |s - x_i|`` [m].

Errors are :class:`dexqp.errors.InputError` with the task file's name
(``problem.source``) and the key (``solver``, ``planner.fallback_solver``,
``hand.ik_solver``, ``sites[i].start``), so that the command line prints them as one
line and exits with status 2.
"""

from __future__ import annotations

import numpy as np

from dexqp.errors import InputError
from dexqp.geometry.surface import SurfacePoint
from dexqp.planning.problem import GraspProblem


def _attributed(exc: InputError, problem: GraspProblem) -> InputError:
    """``exc`` naming the problem's task file (if it came from one)."""
    return exc.with_file(problem.source) if problem.source is not None else exc


def check_backends(problem: GraspProblem) -> None:
    """Raise :class:`InputError` (a :class:`dexqp.errors.SolverNotFound` for ``solver``)
    unless every backend the plan may call is installed."""
    from dexqp.solvers import check_solver

    named = [("solver", problem.solver)]
    if problem.settings.fallback_solver:
        named.append(("planner.fallback_solver", problem.settings.fallback_solver))
    if problem.hand is not None:
        named.append(("hand.ik_solver", problem.hand.ik_solver))
    for key, name in named:
        try:
            check_solver(name)
        except InputError as exc:
            if key != "solver":  # the same listing, under the key that named it
                exc = InputError(key, exc.expected, exc.got)
            raise _attributed(exc, problem) from None


def project_starts(problem: GraspProblem, starts=None) -> list[SurfacePoint]:
    """The closest surface point of each site's start (or of ``starts[i]``, (3,) [m]).

    Raises :class:`InputError` (key ``sites[i].start``, naming the task file) for a
    start farther than ``max_start_distance * rho`` from the surface.
    """
    starts = [s.start for s in problem.sites] if starts is None else starts
    limit = problem.settings.max_start_distance * problem.rho
    points = []
    for i, (spec, x) in enumerate(zip(problem.sites, starts)):
        x = np.asarray(x, dtype=float)
        sp = problem.surface.locate(x)
        dist = float(np.linalg.norm(sp.position - x))
        if dist > limit:
            exc = InputError(
                f"sites[{i}].start",
                f"a point within {limit:.4g} m of the surface (planner."
                f"max_start_distance = {problem.settings.max_start_distance:g} rho); "
                f"site {spec.name!r} is {dist:.4g} m away",
                list(x),
            )
            raise _attributed(exc, problem)
        points.append(sp)
    return points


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


def prepare(problem: GraspProblem) -> list[SurfacePoint]:
    """Check the backends, then project the given starts: the first plan's start sites.

    With a hand whose palm pose is searched for (``hand.approach = "auto"``) the search
    places the sites (:mod:`dexqp.planning.approach`): only the backends are checked
    here, and the list is empty."""
    check_backends(problem)
    if problem.hand is not None and problem.hand.approach == "auto":
        return []
    return project_starts(problem)


def start_radius(surface) -> float:
    """The radius a [m] of :func:`random_starts`: half the largest extent of a mesh's
    vertex bounding box, the surface's length scale for the analytic surfaces."""
    vertices = getattr(surface, "vertices", None)
    if vertices is not None:
        v = np.asarray(vertices, dtype=float)
        return 0.5 * float(np.max(v.max(axis=0) - v.min(axis=0)))
    return float(surface.length_scale)


def random_starts(surface, center, n: int, rng: np.random.Generator, radius=None) -> np.ndarray:
    """n seeded start points (n, 3) [m] on the surface: the closest surface points of

        x_i = c + a u_i,    u_i = g_i / |g_i|,  g_i ~ N(0, I_3)

    (u uniform on the unit sphere), drawn as one ``rng.normal(size=(n, 3))``, so that the
    points depend only on the generator's state; ``c`` is ``center`` [m] and ``a`` is
    ``radius`` [m] (default :func:`start_radius`). The benchmarks' seeded starts and
    ``dexqp batch``'s random start sets are this function."""
    a = start_radius(surface) if radius is None else float(radius)
    u = rng.normal(size=(int(n), 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return surface.project(np.asarray(center, dtype=float).reshape(1, 3) + a * u)
