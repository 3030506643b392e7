"""The fingers' workspace at a palm pose: joint samples whose pads touch the object.

A seat (:func:`dexqp.hand.clearance.seat_hand`) is a local inverse kinematics: from the
preshape it finds a valid configuration only when one is near. Where the preshape leaves
a pad facing away from the object, or a link inside it, this module offers other starts:
samples of each finger's joint space whose pad already nearly touches the object in a
valid way.

**Samples.** ``N`` joint vectors ``theta^(s)`` uniform within the joint limits (seeded;
sample 0 is the given configuration's joints), the palm held at the pose. The fingers'
joints are disjoint, so one joint vector is a sample of every finger at once. One
forward-kinematics pass per sample (Pinocchio has no batched one; measured 0.08 ms per
sample for the 16-joint Utah/MIT hand, 2-core x86_64 shared with other jobs) gives each
finger's pad centre ``c_f = x_f - rho_f a_f`` and pad normal ``a_f``
(:meth:`dexqp.hand.model.Hand.pad_frames`).

**Kept.** Finger f of sample s is a *candidate* when

    d(c_f) > 0,  |d(c_f) - rho_f| <= reach                      [m]
    g_pad = L (-n . a_f - cos theta_max) >= 0                    (pad within the cone)
    g_k = d(c_k) - r_k - m_k >= 0  for every sphere k of finger f (links outside)

with ``d`` the object's signed distance (:func:`dexqp.hand.clearance.signed_distance`,
to the solid the links must stay out of), ``n`` the outward normal of the finger's site
(``surface.locate(c_f)``, the surface the sites are planned on) and ``g_pad``, ``g_k``
the clearance's own values (:meth:`dexqp.hand.clearance.HandClearance.pad_values` and
:meth:`~dexqp.hand.clearance.HandClearance.sphere_values` at the sample, with the sites'
normals). A centre the surface cannot locate (:class:`dexqp.errors.NumericalError`) is
not kept. A quick pre-filter with the signed distance's gradient
as the normal (the outward normal for a centre off a smooth surface, the contact normal
of a mesh's offset) leaves the located normal and the clearance values to the few
samples near the surface. The palm and the other digits are not checked here: the palm
is the same for every sample, and digits are checked against each other on the chosen
combination (:func:`collisions`).

Each finger keeps its ``max_candidates`` candidates of smallest gap ``|c_f - (p + rho_f n)|``
(the distance the seat must close; ties by sample index). Deterministic for a seed.

Cost, bounded by ``samples`` and ``max_candidates`` (measured on the Utah/MIT hand, 600
samples, 2-core x86_64 shared with other jobs, CPU time): forward kinematics 50 ms; the
signed distance of the 2400 pad centres 1 ms (a sphere) to 150 ms (blob_010's offset,
470 faces); the links of at most ``4 max_candidates`` samples per finger (one
signed-distance query for all their spheres) and the site location of at most
``2 max_candidates`` (``surface.locate``, 3 ms each on a mesh's offset): 0.25-0.36 s per
pose on a 4 cm sphere, 0.3-0.8 s on blob_010.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from dexqp.errors import InputError, NumericalError
from dexqp.hand.clearance import (
    ClearanceSettings,
    HandClearance,
    signed_distance,
    sphere_kinematics,
)
from dexqp.hand.model import Hand

__all__ = ["FingerCandidates", "Workspace", "collisions", "sample_workspace"]

#: [m] default ``reach``: the largest gap a candidate's pad may leave to touching
WORKSPACE_REACH = 0.015
#: default number of joint samples per pose
WORKSPACE_SAMPLES = 600


@dataclass(frozen=True)
class FingerCandidates:
    """One finger's candidates at a pose, smallest gap first.

    Attributes:
        finger: the finger's name.
        joints: (K, m_f) [rad] the finger's joint values (``Finger.joint_indices`` order).
        sites: K SurfacePoints: where each pad touches (``surface.locate(c_f)``).
        gaps: (K,) [m] ``|c_f - (p + rho_f n)|``, what the seat must close.
        cosines: (K,) ``-n . a_f`` (>= cos theta_max).
        samples: (K,) the sample index each came from (0: the given joints).
    """

    finger: str
    joints: np.ndarray
    sites: tuple
    gaps: np.ndarray
    cosines: np.ndarray
    samples: np.ndarray

    @property
    def count(self) -> int:
        return int(self.gaps.size)


@dataclass(frozen=True)
class Workspace:
    """The outcome of :func:`sample_workspace`.

    Attributes:
        q: (7 + m,) the configuration the samples vary (palm pose, other joints).
        fingers: per site-making finger, its :class:`FingerCandidates`.
        samples: N, joint vectors drawn.
        time_s: CPU time [s] of the sampling.
    """

    q: np.ndarray
    fingers: tuple[FingerCandidates, ...]
    samples: int
    time_s: float

    def configuration(self, hand: Hand, choice: Sequence[int | None]) -> np.ndarray:
        """q with finger i's joints from its candidate ``choice[i]`` (None: kept as in q)."""
        q = np.array(self.q, dtype=float)
        for cands, k in zip(self.fingers, choice, strict=True):
            if k is None:
                continue
            idx = np.asarray(hand.finger(cands.finger).joint_indices, dtype=int)
            q[7 + idx] = cands.joints[k]
        return q


def sample_workspace(
    hand: Hand,
    q: np.ndarray,
    surface,
    fingers: Sequence[str],
    settings: ClearanceSettings | None = None,
    samples: int = WORKSPACE_SAMPLES,
    reach: float = WORKSPACE_REACH,
    seed=0,
    max_candidates: int = 32,
) -> Workspace:
    """Each finger's candidates at the palm pose of q (module docstring).

    Args:
        hand: the hand.
        q: (7 + m,) the palm pose and the joints of sample 0.
        surface: the surface the sites are planned on (a mesh's offset, or the object);
            the links are checked against its solid (``surface.base`` where it has one).
        fingers: the site-making fingers.
        settings: the clearance (cone, margins); default :class:`ClearanceSettings`.
        samples: N >= 1 joint vectors.
        reach: [m] the largest ``|d(c_f) - rho_f|`` kept (> 0).
        seed: anything :func:`numpy.random.default_rng` takes.
        max_candidates: the most candidates a finger keeps (>= 1).
    """
    t0 = time.process_time()
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise InputError("approach.workspace_samples", "an integer >= 1", samples)
    if not (np.isfinite(reach) and reach > 0):
        raise InputError("approach.workspace_reach", "a finite number > 0 [m]", reach)
    settings = settings or ClearanceSettings()
    fingers = tuple(fingers)
    rows = [hand.finger_names.index(f) for f in fingers]
    rho = hand.pad_radii[rows]
    n = len(fingers)
    q = np.array(q, dtype=float)
    q[7:] = np.clip(q[7:], hand.lower, hand.upper)
    rng = np.random.default_rng(seed)
    theta = rng.uniform(hand.lower, hand.upper, size=(samples, hand.m))
    theta[0] = q[7:]
    C = np.empty((samples, n, 3))
    A = np.empty((samples, n, 3))
    qs = np.tile(q, (samples, 1))
    qs[:, 7:] = theta
    for s in range(samples):
        c, a = hand.pad_frames(qs[s])
        C[s], A[s] = c[rows], a[rows]
    cons = HandClearance(hand, surface, fingers, None, replace(settings, self_collision=False))
    beyond = np.tile(rho + reach, samples)
    d, grad = signed_distance(cons.surface, C.reshape(-1, 3), beyond)
    d, grad = d.reshape(samples, n), grad.reshape(samples, n, 3)
    # quick filter: the signed distance's gradient as the site's normal
    near = (d > 0.0) & (np.abs(d - rho) <= reach) & (cons.pad_values(grad, A) >= 0.0)
    where = []  # (sample, finger), per finger the 4 max_candidates closest to touching
    for i in range(n):
        mine = np.flatnonzero(near[:, i])
        quick = np.abs(d[mine, i] - rho[i])
        mine = mine[np.lexsort((mine, quick))][: 4 * max_candidates]
        where += [(int(s), i) for s in mine]
    where = np.array(where, dtype=int).reshape(-1, 2)
    # links outside: the finger's spheres at its samples, one signed-distance query
    cover = cons.cover
    digit = [np.flatnonzero(cover.digit == r) for r in rows]
    keep = np.ones(len(where), dtype=bool)
    if len(where):
        ks, centres, owner = [], [], []
        for j, (s, i) in enumerate(where):
            if digit[i].size:
                c, _ = sphere_kinematics(hand, cover, qs[s], jacobians=False)
                ks.append(digit[i])
                centres.append(c[digit[i]])
                owner.append(np.full(digit[i].size, j))
        if ks:
            g = cons.sphere_values(np.concatenate(centres), np.concatenate(ks))
            owner = np.concatenate(owner)
            keep[np.unique(owner[g < 0.0])] = False
    where = where[keep]
    # per finger, the closest to touching by the quick gap: located and checked exactly
    kept: list[list[tuple[float, int, float, object]]] = [[] for _ in fingers]
    for i in range(n):
        mine = where[where[:, 1] == i, 0]
        quick = np.abs(d[mine, i] - rho[i])
        mine = mine[np.lexsort((mine, quick))][: 2 * max_candidates]
        for s in mine:
            p = _located(surface, C[s, i])
            if p is None:
                continue
            gap = float(np.linalg.norm(C[s, i] - (p.position + rho[i] * p.normal)))
            if gap <= reach and cons.pad_values(p.normal, A[s, i]) >= 0.0:
                kept[i].append((gap, int(s), float(-p.normal @ A[s, i]), p))
    out = []
    for i, f in enumerate(fingers):
        best = sorted(kept[i], key=lambda t: t[:2])[:max_candidates]
        idx = np.asarray(hand.finger(f).joint_indices, dtype=int)
        sample_ids = np.array([t[1] for t in best], dtype=int)
        out.append(
            FingerCandidates(
                finger=f,
                joints=theta[sample_ids][:, idx] if best else np.zeros((0, idx.size)),
                sites=tuple(t[3] for t in best),
                gaps=np.array([t[0] for t in best]),
                cosines=np.array([t[2] for t in best]),
                samples=sample_ids,
            )
        )
    return Workspace(q, tuple(out), int(samples), time.process_time() - t0)


def _located(surface, x: np.ndarray):
    """``surface.locate(x)``, or None where the surface cannot locate x (a mesh's offset
    raises :class:`NumericalError` for a centre it projects onto the mesh itself)."""
    try:
        return surface.locate(x)
    except NumericalError:
        return None


def collisions(hand: Hand, q: np.ndarray, surface, fingers, normals, settings=None) -> float:
    """The deepest overlap [m] between two digits (or palm and digit) at q:
    ``max(0, -g_kl)`` over the clearance's self rows (0: the digits are apart)."""
    cons = HandClearance(hand, surface, fingers, normals, settings or ClearanceSettings())
    worst = 0.0
    for kind, g in cons.values(q):
        if kind == "self" and g.size:
            worst = max(worst, float(np.max(-g)))
    return worst
