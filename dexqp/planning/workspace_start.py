"""A palm pose's seat started from the fingers' workspace, its sites chosen by the task.

Where the preshape's seat at an approach pose fails (:mod:`dexqp.planning.approach`,
step 4), the fingers' workspace gives another start: per finger the joint samples whose
pads nearly touch the object within the pad cone with the finger's links outside
(:func:`dexqp.hand.workspace.sample_workspace`), one of them chosen per finger.

**Choice.** Candidate k of finger f has its site s_fk and its gap e_fk (what the seat
must close). The supports of the task's directions are sums over the sites,
``h_j(s) = sum_f h_j(s_f)`` (:func:`dexqp.grasp.wrench_set.site_supports`), so a
combination's score, the approach's own,

    score = Phi(s) + beta Phi_0 (mean_f e_f / l)^2,   Phi(s) = sum_j w_j max(0, t_j - h_j(s))^2

(``Phi_0``, ``l`` and ``beta`` as in the approach: the objective's value with no
support, the hand's reach, ``reach_weight``) is a sum of per-site tables. A beam of
width ``beam`` over the fingers, in order, keeps the best partial combinations
(scored with the fingers chosen so far); the best :data:`CHECKS` complete ones are then
checked in score order for digits that overlap (:func:`dexqp.hand.workspace.collisions`,
the clearance's self rows) and, where they meet the task (``Phi <= tolerance``), for
force closure (:func:`dexqp.grasp.metrics.force_closure`, as the approach breaks its
ties): the first with the digits apart and in closure is taken, else the first with the
digits apart, else the least overlapping (the planner converges only in closure; a start
that meets the thresholds outside it stalls there on the meshes). A finger
without a candidate, or whose site is fixed, keeps its start joints and its projected
site.

The seat (:meth:`dexqp.hand.setup.HandSetup.seat`, the palm free when the setup's palm
is) then runs from that start: the configuration with the chosen joints, on the chosen
sites. Deterministic for a seed.

Cost: the sampling (:mod:`dexqp.hand.workspace`, 0.25-0.8 s per pose) and the choice:
one wrench set per candidate site (at most 32 per finger), the beam's sums of
``beam x 32`` support tables per finger, and at most :data:`CHECKS` overlap checks and
closure LPs (up to 0.3 s); 0.3-1.1 s of CPU per pose in all on blob_010 (ten poses,
2-core x86_64 shared with other jobs), the seat not included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexqp.grasp.metrics import force_closure
from dexqp.grasp.wrench_set import site_supports
from dexqp.hand.workspace import WORKSPACE_REACH, WORKSPACE_SAMPLES, Workspace, collisions
from dexqp.hand.workspace import sample_workspace as _sample

__all__ = ["WorkspaceStart", "workspace_start"]

#: partial combinations the beam keeps per finger
BEAM = 32
#: complete combinations checked for overlapping digits and closure, best score first
CHECKS = 16


@dataclass(frozen=True)
class WorkspaceStart:
    """A seat's start from the fingers' workspace (module docstring).

    Attributes:
        q: (7 + m,) the start configuration (palm at the pose, the chosen joints).
        points: the chosen sites (SurfacePoints), one per site-making finger.
        choice: per finger its candidate's index, or None (start joints, projected site).
        objective: Phi at the chosen sites [N^2].
        score: the combination's score [N^2].
        gaps: (n,) [m] each pad's gap to its site at q.
        overlap: [m] the deepest overlap of two digits at q (0: apart).
        closure: the sites meet the task (Phi <= tolerance) in force closure.
        workspace: the sampled candidates.
    """

    q: np.ndarray
    points: tuple
    choice: tuple
    objective: float
    score: float
    gaps: np.ndarray
    overlap: float
    closure: bool
    workspace: Workspace


def workspace_start(
    ctx,
    setup,
    surface,
    q: np.ndarray,
    points,
    phi0: float,
    ell: float,
    reach_weight: float = 1.0,
    fixed=None,
    seed=0,
    samples: int = WORKSPACE_SAMPLES,
    reach: float = WORKSPACE_REACH,
    beam: int = BEAM,
    tolerance: float = 1e-9,
) -> WorkspaceStart:
    """The start (module docstring) at the palm pose of q.

    Args:
        ctx: the problem's :class:`dexqp.planning.state.PlanContext` (task, wrenches).
        setup: the :class:`dexqp.hand.setup.HandSetup` at the pose.
        surface: the surface the sites are planned on.
        q: (7 + m,) the pose in its preshape.
        points: the projected sites (SurfacePoints) of the preshape, one per finger.
        phi0, ell, reach_weight: ``Phi_0`` [N^2], ``l`` [m] and ``beta`` of the score.
        fixed: (n,) bools, the sites that may not move (default none).
        seed: the sampler's seed (:func:`numpy.random.default_rng`).
        samples, reach: the sampler's N and reach [m].
        beam: partial combinations kept per finger (>= 1).
        tolerance: [N^2] Phi at or below which the task counts as met (the closure LP
            runs on those combinations only).
    """
    hand, fingers = setup.hand, setup.fingers
    n = len(fingers)
    fixed = np.zeros(n, bool) if fixed is None else np.asarray(fixed, dtype=bool)
    ws = _sample(hand, q, surface, fingers, setup.clearance, samples, reach, seed)
    rows = [hand.finger_names.index(f) for f in fingers]
    rho = hand.pad_radii[rows]
    start_centres = hand.pad_centres(q)[rows]
    options = []  # per finger: (candidate indices or [None], sites, gaps)
    for i, cands in enumerate(ws.fingers):
        if cands.count and not fixed[i]:
            options.append((list(range(cands.count)), list(cands.sites), cands.gaps))
        else:
            p = points[i]
            gap = float(np.linalg.norm(start_centres[i] - (p.position + rho[i] * p.normal)))
            options.append(([None], [p], np.array([gap])))
    every = [p for _, sites, _ in options for p in sites]
    H = site_supports(ctx.wrenches(every)[0], ctx.directions)  # (D, sum K_f)
    split = np.cumsum([len(o[0]) for o in options])[:-1]
    tables = np.split(H.T, split)  # per finger (K_f, D)
    t, w = ctx.thresholds, ctx.weights

    def score(S, E, count):
        phi = np.maximum(0.0, t - S) ** 2 @ w
        return phi, phi + reach_weight * phi0 * (E / count / ell) ** 2

    S = np.zeros((1, len(t)))
    E = np.zeros(1)
    C = np.zeros((1, 0), dtype=int)  # chosen option index per finger so far
    for i, (_, _, gaps) in enumerate(options):
        S2 = (S[:, None, :] + tables[i][None]).reshape(-1, len(t))
        E2 = (E[:, None] + gaps[None]).reshape(-1)
        C2 = np.concatenate(
            [np.repeat(C, len(gaps), axis=0), np.tile(np.arange(len(gaps)), len(C))[:, None]],
            axis=1,
        )
        _, total = score(S2, E2, i + 1)
        best = np.argsort(total, kind="stable")[:beam]
        S, E, C = S2[best], E2[best], C2[best]
    phi, total = score(S, E, n)
    order = np.argsort(total, kind="stable")
    best, best_key = None, None
    for place, rank in enumerate(order[:CHECKS]):
        choice = tuple(options[i][0][int(C[rank, i])] for i in range(n))
        pts = tuple(options[i][1][int(C[rank, i])] for i in range(n))
        qc = ws.configuration(hand, choice)
        overlap = collisions(
            hand, qc, surface, fingers, np.array([p.normal for p in pts]), setup.clearance
        )
        closed = phi[rank] <= tolerance and bool(
            force_closure(ctx.wrenches(list(pts))[0], distance=False).force_closure
        )
        key = (overlap > 0.0, not closed, overlap, place)
        if best_key is None or key < best_key:
            gaps = np.array([options[i][2][int(C[rank, i])] for i in range(n)])
            best_key = key
            best = (overlap, qc, pts, choice, float(phi[rank]), float(total[rank]), gaps, closed)
        if not best_key[0] and not best_key[1]:
            break
    overlap, qc, pts, choice, objective, total_score, gaps, closed = best
    return WorkspaceStart(qc, pts, choice, objective, total_score, gaps, overlap, closed, ws)
