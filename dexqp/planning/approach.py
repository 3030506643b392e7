"""Automatic approach: palm poses around the object, scored by what their projection gives.

The paper starts a plan from "the hand projected onto the CAD model" (section 1,
Figure 1-1): a palm pose and a preshape whose fingertips, projected onto the surface,
are the initial sites. With ``[hand] approach = "auto"`` that pose is searched for:

1. **Poses.** Palm poses on ``rays`` directions ``u`` from the object's centre ``c``
   (a Fibonacci lattice, turned by a seeded random rotation), the hand's approach axis
   ``a`` (palm frame, :meth:`dexqp.hand.setup.HandSetup.axis`) pointing at the centre
   (``R a = -u``), at ``rolls`` angles about that axis, and at each stand-off of
   ``standoffs``. A stand-off ``s`` puts the palm origin at

       p = c + u d,    d = max(a . g + s e(u), e(u))                         [m]

   where ``g`` is the mean preshaped fingertip in the palm frame and ``e(u)`` the
   object's extent along ``u`` (the distance from ``c`` to the surface point closest to
   ``c + 3 L u``, L the surface's length scale). ``s = 0`` puts the fingertips' centroid
   at the centre, so the preshape cages the object; ``s > 0`` moves it out by a fraction
   of the extent; ``d >= e(u)`` keeps the palm origin out of the object (no collision
   checking is done). With a given palm pose (``approach = "auto"`` and
   ``palm_position``) that pose is one more candidate.
2. **Projection.** The preshaped fingertips ``x_f = p + R x_f^palm`` (what
   :func:`dexqp.hand.ik.project_hand` computes at the pose, here for all poses at once)
   are projected onto the surface: sites ``s_f``, reach ``r_f = |x_f - s_f|``.
3. **Score** (lower is better)

       score = Phi(s) + beta Phi_0 (mean_f r_f / l)^2,   Phi(s) = sum_j w_j max(0, t_j - h_j(s))^2

   ``Phi`` is the planner's true objective at the projected sites [N^2] (supports
   ``h_j`` of :mod:`dexqp.grasp.wrench_set`), ``Phi_0 = sum_j w_j t_j^2`` its value with
   no support at all and ``l`` the hand's reach (the largest palm-to-fingertip distance
   of the preshape): with ``beta = 1`` (``reach_weight``) a pose whose fingertips must
   travel a whole hand length counts as badly as sites that support nothing. Force
   closure breaks ties at ``Phi = 0`` (the exact LP of
   :func:`dexqp.grasp.metrics.force_closure`, run in score order on those poses only):
   a pose whose projected sites already meet the task in closure comes first.
4. **Reach.** In score order, inverse kinematics from the pose (palm free, as the planner
   starts, :meth:`dexqp.hand.setup.HandSetup.seat`) must put every fingertip on its site
   within ``0.1 reach_tolerance``, and with the hand's ``clearance`` on, in a valid
   configuration (pads facing the object, links outside it, the sites sliding:
   :mod:`dexqp.hand.clearance`; a pose whose links must penetrate is not kept); at most
   one pose per ray is kept (poses on one ray differ only by roll and stand-off, and tend
   to fail together), until ``count`` poses are reached or ``ik_checks`` poses have been
   tried.
5. **Workspace start.** With the clearance on, a pose whose seat from the preshape fails
   is seated again from the fingers' workspace. ``workspace = "last"``, the default,
   seats every checked pose from its preshape first, then the poses that failed, in
   score order, from the workspace, up to ``count`` more, planned after the
   preshape-seated ones (8 of 8 benchmark objects converge, against 7 of 8 with
   ``"fallback"``, at the same total CPU; benchmarks/RESULTS.md, "The automatic approach
   on the merged main"); ``"fallback"`` seats a pose from the workspace as soon as its
   preshape seat fails, ``"first"`` tries that start before the preshape, ``"off"``
   never:
   per finger, joint samples whose pad nearly touches the object within the cone with
   its links outside, one per finger chosen by the score above (Phi at their sites and
   the gaps the seat must close), digits apart and in force closure preferred
   (:mod:`dexqp.planning.workspace_start`, :mod:`dexqp.hand.workspace`). A pose seated
   from there is planned from that start (its joints the placed problem's preshape, its
   sites the start sites). The sampler's generator is seeded by ``(seed, k)``, k the
   pose's place among those tried.

:func:`approach_candidates` returns copies of the problem placed at the chosen poses
(``approach = "given"``, start sites = the projected fingertips), best first;
:func:`approach_search` the same with the scores and timings; :func:`dexqp.plan` plans
them in order and stops at the first converged plan. Deterministic for a seed.

Defaults (measured with the Utah/MIT hand, robustness 0.5, on a 4 cm sphere and seven
benchmark meshes of 3-12 cm; converged with 4 candidates, docs/hand_planning.md):
32 rays x 6 rolls x 2 stand-offs (0, 0.5) = 384 poses: 7 of 8, the first pose converging
on 6; 4 rolls: 5 of 8; 16 rays: 7 of 8 with more retries (the sphere's first pose
failed); 64 rays x 8 rolls x 3 stand-offs: 7 of 8 at four times the search time (about
6 s on a mesh instead of 1.2-1.6 s; 0.2-0.5 s on the sphere). Both stand-offs are
chosen on the meshes (about half the 50 best poses each). ``reach_weight`` 0, 1 and 4
gave the same 7 of 8: the objective decides, the reach term breaks near-ties.
Most of the search time is the surface projection of 4 x 384 fingertips (one
``Surface.locate_points`` batch: a mesh answers them with one closest-point query).
A workspace start costs 0.3-1.0 s of CPU per pose on the benchmark meshes (600 samples;
0.3 s on the sphere) besides its seat; benchmarks/RESULTS.md ("The seat started from
the fingers' workspace") has the converged counts and times with and without it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from dexqp.errors import InputError, NumericalError
from dexqp.grasp.wrench_set import site_supports
from dexqp.hand.workspace import WORKSPACE_REACH, WORKSPACE_SAMPLES
from dexqp.planning.problem import GraspProblem, SiteSpec
from dexqp.planning.state import PlanContext
from dexqp.planning.workspace_start import workspace_start

#: the values of ``ApproachSettings.workspace``: the seat starts in the given order
WORKSPACE_MODES = {
    "fallback": ("preshape", "workspace"),
    "first": ("workspace", "preshape"),
    "off": ("preshape",),
    "last": ("preshape",),  # then a second pass from the workspace (approach_search)
}

__all__ = [
    "ApproachCandidate",
    "ApproachSearch",
    "ApproachSettings",
    "approach_candidates",
    "approach_search",
    "fibonacci_directions",
    "pose_rotation",
]


@dataclass(frozen=True)
class ApproachSettings:
    """How many palm poses are sampled and checked (module docstring).

    Attributes:
        rays: directions from the centre (>= 1).
        rolls: angles about the approach axis per ray (>= 1), ``2 pi j / rolls``.
        standoffs: fractions ``s`` of the extent ``e(u)`` (each >= 0).
        ik_checks: inverse kinematics tried at most per search (>= 1); None for
            ``max(4 count, 16)``.
        reach_weight: beta of the reach term ``beta Phi_0 (mean_f r_f / l)^2`` (>= 0).
        workspace: where the seat of a pose starts (step 5 of the module docstring):
            "last" (the default: every checked pose from its preshape, then those that
            failed from the workspace, planned after), "fallback" (the preshape, then
            the fingers' workspace where that fails, at once),
            "first" (the workspace, then the preshape) or "off" (the preshape only).
            "last" seats the failed poses in score order, for up to ``count`` more
            places.
        workspace_samples: joint vectors the workspace start samples per pose (>= 1).
        workspace_reach: [m] the largest gap to touching a workspace candidate's pad
            may leave (> 0).
    """

    rays: int = 32
    rolls: int = 6
    standoffs: tuple[float, ...] = (0.0, 0.5)
    ik_checks: int | None = None
    reach_weight: float = 1.0
    workspace: str = "last"
    workspace_samples: int = WORKSPACE_SAMPLES
    workspace_reach: float = WORKSPACE_REACH

    def __post_init__(self):
        for key in ("rays", "rolls"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise InputError(f"approach.{key}", "an integer >= 1", v)
        s = tuple(float(x) for x in np.atleast_1d(np.asarray(self.standoffs, dtype=float)))
        if not s or not all(np.isfinite(x) and x >= 0 for x in s):
            raise InputError("approach.standoffs", "numbers >= 0 (fractions of the extent)", s)
        object.__setattr__(self, "standoffs", s)
        w = self.reach_weight
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not np.isfinite(w) or w < 0:
            raise InputError("approach.reach_weight", "a finite number >= 0", w)
        n = self.ik_checks
        if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1):
            raise InputError("approach.ik_checks", "an integer >= 1", n)
        if self.workspace not in WORKSPACE_MODES:
            raise InputError(
                "approach.workspace", '"fallback", "first", "off" or "last"', self.workspace
            )
        n = self.workspace_samples
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise InputError("approach.workspace_samples", "an integer >= 1", n)
        r = self.workspace_reach
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not (np.isfinite(r) and r > 0):
            raise InputError("approach.workspace_reach", "a finite number > 0 [m]", r)


@dataclass(frozen=True)
class ApproachCandidate:
    """One scored palm pose.

    Attributes:
        palm_position: (3,) [m] palm origin in the object frame.
        palm_quaternion_xyzw: (4,) palm orientation.
        ray: (3,) unit direction u from the centre (the given pose: from c to its palm).
        roll: [rad] about the approach axis (0 for the given pose).
        standoff: s, the fraction of the extent (nan for the given pose).
        fingertips: (n, 3) [m] preshaped fingertips at the pose.
        sites: (n, 3) [m] their projections onto the surface (the start sites).
        objective: Phi at the sites [N^2].
        closure: the sites are in force closure (computed only where Phi = 0).
        score: Phi + Phi_0 (mean reach / l)^2 [N^2].
        reached: inverse kinematics put every fingertip on its site (None: not tried).
        ik_residual: the largest fingertip distance left by it [m] (nan: not tried).
        given: the user's palm pose.
        start: where the seat that reached the pose started: "preshape", or
            "workspace" (:mod:`dexqp.planning.workspace_start`: ``fingertips``,
            ``sites`` and ``objective`` are then the workspace start's).
        joints: (m,) [rad] the workspace start's joints (None: the preshape).
    """

    palm_position: np.ndarray
    palm_quaternion_xyzw: np.ndarray
    ray: np.ndarray
    roll: float
    standoff: float
    fingertips: np.ndarray
    sites: np.ndarray
    objective: float
    closure: bool
    score: float
    reached: bool | None = None
    ik_residual: float = float("nan")
    given: bool = False
    start: str = "preshape"
    joints: np.ndarray | None = None

    @property
    def reach(self) -> np.ndarray:
        """(n,) ``|fingertip - site|`` [m]."""
        return np.linalg.norm(self.fingertips - self.sites, axis=1)

    def record(self, index: int) -> dict:
        """A JSON-ready summary (the result's ``starts`` records use it)."""
        return {
            "candidate": index,
            "palm_position": np.asarray(self.palm_position).tolist(),
            "palm_quaternion_xyzw": np.asarray(self.palm_quaternion_xyzw).tolist(),
            "roll": float(self.roll),
            "standoff": None if np.isnan(self.standoff) else float(self.standoff),
            "given": bool(self.given),
            "start_objective": float(self.objective),
            "start_closure": bool(self.closure),
            "score": float(self.score),
            "max_reach": float(np.max(self.reach)),
            "reached": self.reached,
            "seat_start": self.start,
        }


@dataclass(frozen=True)
class ApproachSearch:
    """The outcome of :func:`approach_search`.

    Attributes:
        problems: copies of the problem at the chosen poses, best first.
        chosen: their :class:`ApproachCandidate` s (same order).
        poses: number of poses scored.
        ik_checks: poses whose seat was tried.
        score_s, ik_s, total_s: wall times [s] of sampling and scoring, of the inverse
            kinematics (the workspace starts included), and of the whole search.
        workspace_seats: seats started from the fingers' workspace.
        workspace_s: CPU time [s] of their sampling and choice (the seats not included).
    """

    problems: tuple[GraspProblem, ...]
    chosen: tuple[ApproachCandidate, ...]
    poses: int
    ik_checks: int
    score_s: float
    ik_s: float
    total_s: float
    candidates: tuple[ApproachCandidate, ...] = field(default=(), repr=False)
    workspace_seats: int = 0
    workspace_s: float = 0.0

    def timing(self) -> dict:
        """The search's counts and wall times, JSON-ready."""
        return {
            "poses": self.poses,
            "ik_checks": self.ik_checks,
            "score_s": self.score_s,
            "ik_s": self.ik_s,
            "total_s": self.total_s,
            "workspace_seats": self.workspace_seats,
            "workspace_s": self.workspace_s,
        }


def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors of the Fibonacci lattice: ``z_i = 1 - (2 i + 1) / n``,
    azimuth ``i pi (3 - sqrt 5)``; nearly uniform on the sphere."""
    i = np.arange(n)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _perpendicular(v: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to the unit vector v (from the axis least along v)."""
    e = np.eye(3)[int(np.argmin(np.abs(v)))]
    w = e - (e @ v) * v
    return w / np.linalg.norm(w)


def pose_rotation(axis: np.ndarray, ray: np.ndarray, roll: float) -> np.ndarray:
    """The palm rotation R (3, 3) (palm axes as columns in the object frame) with
    ``R axis = -ray``, turned by ``roll`` [rad] about that line.

    ``R = E A^T`` with palm basis ``A = [a, b, a x b]`` (b perpendicular to a) and
    object basis ``E = [-u, cos(roll) v + sin(roll) (-u x v), ...]`` (v perpendicular
    to u), both right-handed."""
    a = np.asarray(axis, dtype=float)
    u = np.asarray(ray, dtype=float)
    b = _perpendicular(a)
    A = np.stack([a, b, np.cross(a, b)], axis=1)
    e1 = -u
    v = _perpendicular(u)
    e2 = np.cos(roll) * v + np.sin(roll) * np.cross(e1, v)
    E = np.stack([e1, e2, np.cross(e1, e2)], axis=1)
    return E @ A.T


def _extent(problem: GraspProblem, rays: np.ndarray) -> np.ndarray:
    """(r,) e(u) [m]: distance from the centre to the surface point closest to
    ``c + 3 L u`` (L the surface's length scale)."""
    c = problem.center
    far = c + 3.0 * problem.surface.length_scale * rays
    return np.linalg.norm(problem.surface.project(far) - c, axis=1)


def approach_search(
    problem: GraspProblem,
    count: int = 4,
    seed: int = 0,
    settings: ApproachSettings | None = None,
) -> ApproachSearch:
    """Sample, score and check palm poses (module docstring); the best ``count``.

    Raises :class:`InputError` for a problem without a hand or a bad ``count``. When no
    pose is reached, the best-scored poses are returned anyway (planning them reports the
    unreachable site, :class:`dexqp.errors.UnreachableSite`).
    """
    t0 = time.perf_counter()
    if problem.hand is None:
        raise InputError("hand", "a [hand] section (the approach places a hand)", None)
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise InputError("hand.approach_candidates", "an integer >= 1", count)
    settings = settings or ApproachSettings()
    setup = problem.hand
    ctx = PlanContext.from_problem(problem)
    surface = problem.surface
    c = problem.center
    tips_palm = setup.palm_tips()  # (n, 3) [m]
    axis = setup.axis()
    axial = float(axis @ tips_palm.mean(axis=0))  # a . g [m]
    ell = float(np.max(np.linalg.norm(tips_palm, axis=1)))  # the hand's reach [m]
    phi0 = float(ctx.weights @ ctx.thresholds**2)
    fixed = [s.fixed for s in problem.sites]
    fixed_starts = {i: np.asarray(s.start) for i, s in enumerate(problem.sites) if s.fixed}

    rng = np.random.default_rng(seed)
    q4 = rng.normal(size=4)
    turn = Rotation.from_quat(q4 / np.linalg.norm(q4)).as_matrix()
    rays = fibonacci_directions(settings.rays) @ turn.T  # (r, 3)
    roll0 = rng.uniform(0.0, 2.0 * np.pi / settings.rolls)
    rolls = roll0 + 2.0 * np.pi * np.arange(settings.rolls) / settings.rolls
    extent = _extent(problem, rays)

    poses = []  # (ray index or -1, roll, s, R (3, 3), p (3,))
    for i, u in enumerate(rays):
        for roll in rolls:
            R = pose_rotation(axis, u, roll)
            for s in settings.standoffs:
                d = max(axial + s * extent[i], extent[i])
                poses.append((i, float(roll), s, R, c + d * u))
    if setup.palm_position is not None:  # the user's pose is a candidate too
        x, y, z, w = setup.palm_quaternion_xyzw
        R = Rotation.from_quat([x, y, z, w]).as_matrix()
        p = np.asarray(setup.palm_position, dtype=float)
        u = p - c
        u = u / np.linalg.norm(u) if np.linalg.norm(u) > 0 else -R @ axis
        poses.append((-1, 0.0, float("nan"), R, p))

    tips = np.stack([pose[4] + tips_palm @ pose[3].T for pose in poses])  # (P, n, 3)
    n = tips.shape[1]
    points = surface.locate_points(
        [fixed_starts[f] if fixed[f] else xf for x in tips for f, xf in enumerate(x)]
    )
    sites = np.stack([sp.position for sp in points]).reshape(tips.shape)  # (P, n, 3)
    reach = np.linalg.norm(tips - sites, axis=2)  # (P, n) [m]
    W = ctx.wrenches(points)[0]  # (P n, k, 6): every site of every pose in one batch
    D = ctx.directions
    h = site_supports(W, D).reshape(len(D), len(poses), n).sum(axis=2)
    delta = np.maximum(0.0, ctx.thresholds[:, None] - h)  # (D, P) [N]
    phi = ctx.weights @ delta**2  # (P,) [N^2]
    score = phi + settings.reach_weight * phi0 * (reach.mean(axis=1) / ell) ** 2
    scored = []  # (score, order, ray index, candidate, site points)
    for k, (i, roll, s, R, p) in enumerate(poses):
        ray = rays[i] if i >= 0 else (p - c) / max(np.linalg.norm(p - c), 1e-300)
        quat = Rotation.from_matrix(R).as_quat()  # (x, y, z, w)
        cand = ApproachCandidate(
            p,
            quat,
            ray,
            roll,
            s,
            tips[k],
            sites[k],
            float(phi[k]),
            False,
            float(score[k]),
            given=i < 0,
        )
        scored.append((float(score[k]), k, i, cand, points[k * n : (k + 1) * n]))
    scored.sort(key=lambda t: t[:2])
    limit = settings.ik_checks or max(4 * count, 16)
    candidates = _closure_first(ctx, scored, problem.settings.tolerance, limit)
    t_score = time.perf_counter()

    chosen: list[ApproachCandidate] = []
    rays_used: set[int] = set()
    checked = 0
    starts = WORKSPACE_MODES[settings.workspace] if setup.clearance is not None else ("preshape",)
    spent = [0, 0.0]  # workspace starts, their CPU time [s]
    failed = []  # (place among those checked, ray index, candidate) of the failed seats
    for ray_index, cand in candidates:
        if len(chosen) >= count or checked >= limit:
            break
        if ray_index >= 0 and ray_index in rays_used:
            continue
        checked += 1
        for start in starts:
            if start == "preshape":
                trial, placed = cand, setup.at_pose(cand.palm_position, cand.palm_quaternion_xyzw)
            else:
                try:
                    trial, placed = _workspace_candidate(
                        problem, ctx, cand, (seed, checked), settings, phi0, ell, spent
                    )
                except NumericalError:  # a site the surface cannot give: no such start
                    continue
            seat = _seat(problem, ctx, placed, trial)
            trial = replace(
                trial, reached=bool(seat.converged), ik_residual=float(np.max(seat.residuals))
            )
            if seat.converged:
                break
        cand = trial
        if seat.converged:
            chosen.append(cand)
            rays_used.add(ray_index)
        else:
            failed.append((checked, ray_index, cand))
    if settings.workspace == "last" and setup.clearance is not None:
        chosen += _workspace_pass(
            problem, ctx, failed, rays_used, count, seed, settings, phi0, ell, spent
        )
    if not chosen:  # nothing reached: the best poses, so that planning names the site
        chosen = [t[1] for t in candidates[:count]]
    t_ik = time.perf_counter()

    problems = tuple(_placed_problem(problem, cand) for cand in chosen)
    return ApproachSearch(
        problems=problems,
        chosen=tuple(chosen),
        poses=len(poses),
        ik_checks=checked,
        score_s=t_score - t0,
        ik_s=t_ik - t_score,
        total_s=time.perf_counter() - t0,
        candidates=tuple(t[1] for t in candidates),
        workspace_seats=spent[0],
        workspace_s=spent[1],
    )


def _seat(problem, ctx, placed, trial):
    """The seat of the hand ``placed`` (at ``trial``'s pose) from its approach
    configuration onto ``trial``'s sites, the free sites sliding (at most 100 iterations)."""
    return placed.seat(
        placed.approach_configuration(),
        [problem.surface.locate(x) for x in trial.sites],
        problem.surface,
        ctx.free,
        max_iterations=100,
    )


def _workspace_pass(problem, ctx, failed, rays_used, count, seed, settings, phi0, ell, spent):
    """``workspace = "last"``: the poses whose preshape seat failed, in score order, seated
    from the fingers' workspace (the seed of each its place k among the checked poses, as
    with "fallback"), at most one per ray, until ``count`` of them are seated."""
    out = []
    for k, ray_index, cand in failed:
        if len(out) >= count:
            break
        if ray_index >= 0 and ray_index in rays_used:
            continue
        try:
            trial, placed = _workspace_candidate(
                problem, ctx, cand, (seed, k), settings, phi0, ell, spent
            )
        except NumericalError:
            continue
        seat = _seat(problem, ctx, placed, trial)
        if seat.converged:
            out.append(replace(trial, reached=True, ik_residual=float(np.max(seat.residuals))))
            rays_used.add(ray_index)
    return out


def _workspace_candidate(problem, ctx, cand, seed, settings, phi0, ell, spent):
    """The candidate and its placed setup with the seat started from the fingers'
    workspace (:func:`dexqp.planning.workspace_start.workspace_start`); ``spent`` counts
    the starts and their CPU time."""
    t0 = time.process_time()
    placed = problem.hand.at_pose(cand.palm_position, cand.palm_quaternion_xyzw)
    q0 = placed.approach_configuration()
    ws = workspace_start(
        ctx,
        placed,
        problem.surface,
        q0,
        [problem.surface.locate(x) for x in cand.sites],
        phi0,
        ell,
        settings.reach_weight,
        fixed=[s.fixed for s in problem.sites],
        seed=seed,
        samples=settings.workspace_samples,
        reach=settings.workspace_reach,
        tolerance=problem.settings.tolerance,
    )
    joints = placed.hand.joints(ws.q)
    placed = replace(placed, preshape=dict(zip(placed.hand.joint_names, joints.tolist())))
    trial = replace(
        cand,
        fingertips=placed.fingertips(placed.approach_configuration()),
        sites=np.stack([p.position for p in ws.points]),
        objective=ws.objective,
        closure=ws.closure,
        start="workspace",
        joints=joints,
    )
    spent[0] += 1
    spent[1] += time.process_time() - t0
    return trial, placed


def _closure_first(ctx: PlanContext, scored, tolerance: float, closed_max: int):
    """The scored poses (sorted by score) as ``(ray index, candidate)``, those whose sites
    meet the task (Phi <= tolerance) in force closure first. The closure LP runs in score
    order on poses with Phi <= tolerance until ``closed_max`` closed ones are found (the
    search never checks more), so a sphere's hundreds of Phi = 0 poses cost a few LPs."""
    from dexqp.grasp.metrics import force_closure

    closed, rest = [], []
    for _, _, i, cand, points in scored:
        if len(closed) < closed_max and cand.objective <= tolerance:
            if force_closure(ctx.wrenches(points)[0], distance=False).force_closure:
                closed.append((i, replace(cand, closure=True)))
                continue
        rest.append((i, cand))
    return closed + rest


def _placed_problem(problem: GraspProblem, cand: ApproachCandidate) -> GraspProblem:
    """The problem with the hand at the candidate's pose and its sites starting on the
    projected fingertips (fixed sites keep their starts)."""
    setup = problem.hand.at_pose(cand.palm_position, cand.palm_quaternion_xyzw)
    if cand.joints is not None:  # the seat's workspace start: the plan's seat starts there
        setup = replace(setup, preshape=dict(zip(setup.hand.joint_names, cand.joints.tolist())))
    sites = tuple(
        spec if spec.fixed else SiteSpec(spec.name, tuple(cand.sites[i]), spec.fixed)
        for i, spec in enumerate(problem.sites)
    )
    return replace(problem, hand=setup, sites=sites)


def approach_candidates(
    problem: GraspProblem, count: int = 4, seed: int = 0, settings: ApproachSettings | None = None
) -> list[GraspProblem]:
    """Copies of ``problem`` with the hand at the ``count`` best palm poses, best first
    (:func:`approach_search`, which also gives the scores and timings)."""
    return list(approach_search(problem, count, seed, settings).problems)
