"""Global guidance: start site sets chosen from the object model's contribution matrix.

With hard (or soft) contacts pressing with a unit normal force the support of the grasp
wrench set along a task direction d_j is a sum over the sites of each site's own
contribution (:mod:`dexqp.grasp.wrench_set`), so for N sampled surface points with
contributions ``C[i, j] = max(0, max_e d_j . w_ie)`` [N] (the object model's
``contributions``), a set S of free points and the fixed sites' constant supports b,

    h_j(S) = b_j + sum_{i in S} C[i, j]                                   [N]
    score(S) = min_{j : t_j > 0} h_j(S) / t_j                             (>= 1: task met)
    Phi(S)   = sum_j w_j max(0, t_j - h_j(S))^2                           [N^2]

:func:`select_sets` picks n points maximising the score, ties (and partial sets, whose
score is 0 while some direction has no contributor) broken by the smaller Phi: the
ordering key of :func:`order_key`. Points of a set keep at least ``min_distance`` from
each other and from the fixed sites (sites must not coincide).

Search: a beam search of width B (each of the B best partial sets extended by every
allowed point, the B best distinct extensions kept; at the last depth the whole pool of
extensions is kept), the ``count`` best sets that are not near-duplicates of a better
one (every point within ``min_distance`` of a point of it), 1-swap passes on each
(replace one point by the best allowed point while that improves the key; a swapped set
that became a near-duplicate of a better kept one stays unswapped), and again the
``count`` best distinct sets. The beam itself is kept diverse the same way at every
depth: otherwise it fills with one partial set's neighbours and the final sets collapse
into one.

Why a beam of width 8 (:data:`BEAM_WIDTH`, the default ``planner.candidates``) with 2
swap passes (:data:`SWAP_PASSES`). Measured on seven benchmark meshes (N = 2000
area-uniform points, 4 free sites, mu 0.5, k 4, t_j = 1 N, count 8), best score of
beam + swaps / exact MILP optimum (scipy.optimize.milp, HiGHS, no diversity rule:
``max z`` s.t. ``sum_i C[i, j] x_i >= t_j z - b_j``, ``sum x = n``): 1.307/1.378,
1.21/1.213, 0.516/0.517, 1.217/1.278, 1.204/1.245, 1.157/1.24, 1.187/1.21, in 22-28
ms per object; the MILP took 0.9-60 s (median 5 s). Width 16 took 32-38 ms and was
not better (1.249, 1.096, 0.516, 1.217, 1.204, 1.155, 1.199); greedy without swaps
(B = 1, count 1) reached 0.39-1.18 in 1.4 ms. Beam with swaps is within 6 % of the
optimum on six of the seven at a hundredth of the MILP's time, and the local
migration closes the rest; greedy alone misses good sets when the best single point is
not part of a best set. Partial sets score 0 while a direction has no contributor, so
they are ranked by Phi then: a set whose points only pay off together (a "needle")
can be missed, which the measured objects do not show.

The pull of the user's starts (``planner.diversity = "starts"``). Many sets meet a task,
and the search above returns the same best ones whatever the user started from: every
plan of an object would give one grasp. With the user's free start points s_k the
search instead runs on emphasised contributions ``m_i C[i, j]``,

    m_i = exp(beta exp(-d_i^2 / (2 ell^2))),   d_i = min_k |p_i - s_k|   [m]

(:func:`start_emphasis`; beta = :data:`START_PULL` = 0.5, so a point at a start counts
up to e^0.5 = 1.65 times, ell = :data:`START_PULL_LENGTH` rho = rho / 4), and the sets
it finds are scored and ordered by the true C. A point far from every start keeps its
contribution, so a start in a poor region does not pull the sets into it when the
task needs points elsewhere. Deterministic: a function of the starts, the object
model (whose sample is drawn with ``planner.seed``) and the task. The caller
(:func:`dexqp.planning.candidates.guided`) falls back to the plain search when no
pulled set meets the task in force closure, so the pull costs no success.

Why beta = 0.5 and ell = rho / 4. Measured on seven benchmark meshes (4 free sites, mu
0.5, k 4, robustness 0.5 and 1.0, 20 seeded random start sets each, 280 plans,
``benchmarks/bench_success.py``): distinct converged grasps (no earlier one with every
site within 5 mm) 13 with no pull, 150 at beta 0.3, 183 at 0.5, 161 at 0.8, all with 260
of 280 converged (the 20 others certified infeasible) and 27.5 ms per converged grasp
at 0.5 against 26.8 ms without the pull, planned alternately on the same machine.
Larger beta makes more pulled sets miss the task (the fallback then searches twice).
ell = rho / 4 is a quarter of the object's size scale: a start pulls the points of its
own side of the object, not the whole object.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

#: beam width of :func:`select_sets` (module docstring: measured)
BEAM_WIDTH = 8
#: 1-swap improvement passes on each final set
SWAP_PASSES = 2
#: beta, the largest log-emphasis: a point at a user's start counts exp(beta) times
#: (module docstring, "The pull of the user's starts": measured)
START_PULL = 0.5
#: ell / rho, the length scale of the pull
START_PULL_LENGTH = 0.25


def start_emphasis(positions, starts, length: float, pull: float = START_PULL) -> np.ndarray:
    """The (N,) emphasis of the sample points ``positions`` (N, 3) [m] towards the user's
    free start points ``starts`` (m, 3) [m] (module docstring):

        m_i = exp(beta exp(-d_i^2 / (2 ell^2)))

    d_i [m] the distance from point i to the nearest start, ell = ``length`` [m], beta =
    ``pull``; all ones without starts."""
    P = np.asarray(positions, dtype=float)
    S = np.asarray(starts, dtype=float).reshape(-1, 3)
    if S.shape[0] == 0:
        return np.ones(P.shape[0])
    d2 = ((P[:, None, :] - S[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    return np.exp(float(pull) * np.exp(-d2 / (2.0 * float(length) ** 2)))


@dataclass(frozen=True)
class SiteSet:
    """One chosen start set.

    Attributes:
        indices: the chosen rows of C (sample points), in the order chosen.
        supports: (D,) h_j [N] (one per task direction), the fixed sites' b included.
        score: min_j h_j / t_j over the directions with t_j > 0 (inf if there is none).
        objective: Phi = sum_j w_j max(0, t_j - h_j)^2 [N^2].
    """

    indices: tuple[int, ...]
    supports: np.ndarray
    score: float
    objective: float

    @property
    def key(self) -> tuple[float, float]:
        """The ordering key (smaller is better): (-score, Phi)."""
        return order_key(self.score, self.objective)


def order_key(score: float, objective: float) -> tuple[float, float]:
    """(-score, Phi): sort ascending to put the best set first."""
    return (-float(score), float(objective))


def scores(H: np.ndarray, thresholds: np.ndarray, weights: np.ndarray):
    """(score, Phi) of the supports H (m, D) [N]: each (m,) (module docstring)."""
    H = np.atleast_2d(H)
    t = np.asarray(thresholds, dtype=float)
    pos = t > 0
    if np.any(pos):
        score = (H[:, pos] / t[pos]).min(axis=1)
    else:
        score = np.full(H.shape[0], np.inf)
    phi = (np.maximum(0.0, t - H) ** 2) @ np.asarray(weights, dtype=float)
    return score, phi


def evaluate_set(indices, C, thresholds, weights, base=None) -> SiteSet:
    """The :class:`SiteSet` of the rows ``indices`` of C plus the constant supports b."""
    idx = tuple(int(i) for i in indices)
    h = np.zeros(C.shape[1]) if base is None else np.asarray(base, dtype=float).copy()
    if idx:
        h = h + C[list(idx)].sum(axis=0)
    s, phi = scores(h[None], thresholds, weights)
    return SiteSet(idx, h, float(s[0]), float(phi[0]))


#: how many (sample, distance) pairs :func:`far_masks` keeps the masks of
FAR_MASKS_MEMO_SIZE = 8
_FAR_MASKS: OrderedDict[tuple, tuple] = OrderedDict()


def far_masks(positions, d2: float) -> dict:
    """The memo of :meth:`_Selector.far_from` for the sample ``positions`` and squared
    distance ``d2``: point i -> (N,) bool ``|p_j - p_i|^2 >= d2``, shared by the searches
    of every plan of the object (a mask is a function of the positions and d2 alone).
    ``positions`` (the object model's cached read-only sample) is compared by identity
    and kept alive with its entry, so an equal id cannot alias another array; other
    arrays (or none) get a fresh memo."""
    if positions is None or positions.flags.writeable:
        return {}
    key = (id(positions), float(d2))
    entry = _FAR_MASKS.get(key)
    if entry is not None and entry[0] is positions:
        _FAR_MASKS.move_to_end(key)
        return entry[1]
    masks: dict[int, np.ndarray] = {}
    _FAR_MASKS[key] = (positions, masks)
    while len(_FAR_MASKS) > FAR_MASKS_MEMO_SIZE:
        _FAR_MASKS.popitem(last=False)
    return masks


class _Selector:
    """The shared arrays of one selection: C, t, w, b, the positions and the distance.

    Cost. Every extension and every swap asks for the best allowed rows of ``h + C`` for
    one vector h. The scores are computed on the transposed columns with t_j > 0,
    ``(h_j + C[i, j]) / t_j`` (the same operations, so the same numbers, as
    :func:`scores`), in one reused (P, N) buffer (a fresh array that size is mapped and
    unmapped by the allocator on every call, and costs five times the arithmetic), and
    reduced over the P directions; Phi only for the rows that can be among the best
    (those scoring at least the m-th best score, ties kept, so the answer is that of
    the full sort). The near-duplicate tests of a ranked list take one matrix of the
    distances between the points its sets use (:meth:`near_matrix`: the distance of
    :meth:`far`, ``|p_a - p_b|^2 < min_distance^2``)."""

    def __init__(self, C, thresholds, weights, base, positions, fixed_positions, min_distance):
        self.C = np.asarray(C, dtype=float)
        n_pts = self.C.shape[0]
        self.t = np.asarray(thresholds, dtype=float)
        self.w = np.asarray(weights, dtype=float)
        self.base = np.zeros(self.C.shape[1]) if base is None else np.asarray(base, float)
        self.positions = None if positions is None else np.asarray(positions, dtype=float)
        self.d2 = float(min_distance) ** 2
        self.free_mask = np.ones(n_pts, dtype=bool)
        self._far = far_masks(self.positions, self.d2)
        self._swaps: dict[tuple, tuple] = {}  # best single swaps by (others, h_rest)
        self._pos = self.t > 0
        self._CT = np.ascontiguousarray(self.C[:, self._pos].T)  # (P, N)
        self._tp = self.t[self._pos][:, None]  # (P, 1)
        self._buffer = np.empty_like(self._CT)
        tp = self.t[self._pos]
        # one threshold for every direction (a uniform robustness): the minimum of the
        # sums divided once per row is the same number as the minimum of the quotients
        # (rounding is monotone: a <= b gives fl(a / t) <= fl(b / t) for t > 0)
        self._t_common = float(tp[0]) if tp.size and np.all(tp == tp[0]) else None
        if self.positions is not None and self.d2 > 0 and fixed_positions is not None:
            for p in np.asarray(fixed_positions, dtype=float).reshape(-1, 3):
                self.free_mask &= self.far(p)

    def far(self, p: np.ndarray) -> np.ndarray:
        """(N,) the points at least min_distance from p (all if no positions/distance)."""
        if self.positions is None or self.d2 == 0:
            return np.ones(self.C.shape[0], dtype=bool)
        return np.einsum("ij,ij->i", self.positions - p, self.positions - p) >= self.d2

    def far_from(self, i: int) -> np.ndarray:
        """:meth:`far` of sample point i, memoised (the beam and the swaps ask for the same
        points many times)."""
        mask = self._far.get(i)
        if mask is None:
            mask = self._far[i] = self.far(self.positions[i])
        return mask

    def allowed(self, chosen) -> np.ndarray:
        mask = self.free_mask.copy()
        for i in chosen:
            mask[i] = False
            if self.positions is not None:
                mask &= self.far_from(i)
        return mask

    def best(self, h: np.ndarray, allowed: np.ndarray, m: int):
        """The m best allowed rows i of ``h + C`` by (-score, Phi), best first: (rows,
        supports (m, D), scores, Phi)."""
        rows = np.flatnonzero(allowed)
        if self._CT.shape[0]:
            S = self._buffer  # (P, N), reused: a fresh array this size costs 5x the sums
            np.add(h[self._pos][:, None], self._CT, out=S)
            if self._t_common is not None:
                score = S.min(axis=0)[rows] / self._t_common
            else:
                np.divide(S, self._tp, out=S)
                score = S.min(axis=0)[rows]
        else:
            score = np.full(rows.size, np.inf)
        if rows.size > m:
            # the m-th largest score (the largest for m = 1: the same number, no partition)
            kth = score.max() if m == 1 else np.partition(score, rows.size - m)[rows.size - m]
            keep = score >= kth
            rows, score = rows[keep], score[keep]
        H = np.take(self.C, rows, axis=0)
        H += h
        gap = np.subtract(self.t, H)
        np.maximum(gap, 0.0, out=gap)
        np.square(gap, out=gap)
        phi = gap @ self.w
        order = np.lexsort((phi, -score))[:m]
        return rows[order], H[order], score[order], phi[order]

    def extensions(self, chosen: tuple[int, ...], h: np.ndarray, m: int):
        """The m best (chosen + (i,), h + C[i]) over the allowed points i."""
        rows, H, score, phi = self.best(h, self.allowed(chosen), m)
        return [(chosen + (int(i),), H[r], score[r], phi[r]) for r, i in enumerate(rows)]

    def swapped(self, s: SiteSet, passes: int) -> SiteSet:
        """``s`` after up to ``passes`` 1-swap passes (module docstring)."""
        idx = list(s.indices)
        best = s
        for _ in range(passes):
            improved = False
            for r in range(len(idx)):
                others = idx[:r] + idx[r + 1 :]
                h_rest = best.supports - self.C[idx[r]]
                # the pass after an improvement asks again what the sites after it asked
                # (the same others, the same supports to the bit): the same answer
                key = (tuple(others), h_rest.tobytes())
                found = self._swaps.get(key)
                if found is None:
                    found = self._swaps[key] = self.best(h_rest, self.allowed(others), 1)
                rows, H, score, phi = found
                if rows.size == 0:
                    continue
                if order_key(score[0], phi[0]) < best.key:
                    idx[r] = int(rows[0])
                    best = SiteSet(tuple(idx), H[0], float(score[0]), float(phi[0]))
                    improved = True
            if not improved:
                break
        return best

    def distinct(self, sets, count: int) -> list[SiteSet]:
        """The first ``count`` sets, best first, none a near-duplicate of a better one."""
        ranked = sorted(sets, key=lambda s: (s.key, tuple(sorted(s.indices))))
        kept = self.greedy([s.indices for s in ranked], count)
        return [ranked[a] for a in kept]

    def greedy(self, ranked: list[tuple[int, ...]], count: int) -> list[int]:
        """The positions in ``ranked`` (index sets, best first) of the first ``count`` of
        them that are no near-duplicate of an earlier kept one. Each set is tested only
        against the kept ones, and only until ``count`` are kept (the rows of
        :meth:`near_matrix` that the answer reads, from the same distances): a kept set b
        keeps the mask of the points within min_distance of one of its points, and a is a
        near-duplicate of b when every point of a is in it."""
        close = self._close(ranked)
        if close is None:
            near = self.near_matrix(ranked, ranked)
            kept: list[int] = []
            for a in range(len(ranked)):
                if not near[a, kept].any():
                    kept.append(a)
                    if len(kept) == count:
                        break
            return kept
        closeness, ia = close
        cover = np.zeros((count if count > 0 else len(ranked), closeness.shape[0]), dtype=bool)
        kept = []
        for a in range(len(ranked)):
            if kept and cover[: len(kept), ia[a]].all(axis=1).any():
                continue
            cover[len(kept)] = closeness[:, ia[a]].any(axis=1)
            kept.append(a)
            if len(kept) == count:
                break
        return kept

    def _close(self, sets: list[tuple[int, ...]]):
        """(U, U) bool ``|p_a - p_b|^2 < min_distance^2`` between the U points the index
        sets use and (len(sets), n) their rows in it (:meth:`near_matrix`'s distances);
        None when the sets differ in size or the rule has no distance."""
        if not sets or self.positions is None or self.d2 == 0 or len({len(a) for a in sets}) > 1:
            return None
        IA = np.asarray(sets)
        used, inverse = np.unique(IA.ravel(), return_inverse=True)
        P = self.positions[used]
        diff = P[:, None, :] - P[None, :, :]
        return np.einsum("ijk,ijk->ij", diff, diff) < self.d2, inverse.reshape(IA.shape)

    def near_matrix(self, A: list[tuple[int, ...]], B: list[tuple[int, ...]]) -> np.ndarray:
        """(len(A), len(B)) bool: whether index set ``A[a]`` is a near-duplicate of
        ``B[b]`` (:meth:`near_duplicate`), from the distances of the points they use."""
        if not A or not B:
            return np.zeros((len(A), len(B)), dtype=bool)
        if (
            self.positions is None
            or self.d2 == 0
            or len({len(a) for a in A}) > 1
            or len({len(b) for b in B}) > 1
        ):
            return np.array([[self._near(a, b) for b in B] for a in A], dtype=bool)
        IA, IB = np.asarray(A), np.asarray(B)
        used, inverse = np.unique(np.concatenate([IA.ravel(), IB.ravel()]), return_inverse=True)
        P = self.positions[used]
        diff = P[:, None, :] - P[None, :, :]
        close = np.einsum("ijk,ijk->ij", diff, diff) < self.d2  # (U, U)
        ia = inverse[: IA.size].reshape(IA.shape)
        ib = inverse[IA.size :].reshape(IB.shape)
        return close[ia[:, None, :, None], ib[None, :, None, :]].any(axis=3).all(axis=2)

    def near_duplicate(self, a: SiteSet, b: SiteSet) -> bool:
        """Every point of a lies within min_distance of a point of b (or a == b as sets)."""
        return self.near_any(a.indices, [b.indices])

    def near_any(self, a: tuple[int, ...], others: list[tuple[int, ...]]) -> bool:
        """Whether ``a`` is a near-duplicate of one of the index sets ``others``: every
        i of a closer than min_distance to some j of it (a == b as sets counts)."""
        if not others:
            return False
        if self.positions is None or self.d2 == 0 or len({len(b) for b in others}) > 1:
            return any(self._near(a, b) for b in others)
        Pa = self.positions[list(a)]  # (na, 3)
        diff = Pa[None, :, None, :] - self.positions[np.asarray(others)][:, None, :, :]
        d2 = np.einsum("...k,...k->...", diff, diff)  # (K, na, nb)
        return bool(np.any(np.all(np.any(d2 < self.d2, axis=2), axis=1)))

    def _near(self, a: tuple[int, ...], b: tuple[int, ...]) -> bool:
        if set(a) == set(b):
            return True
        if self.positions is None or self.d2 == 0:
            return False
        # every i of a closer than min_distance to some j of b (the memoised masks)
        return all(any(not self.far_from(j)[i] for j in b) for i in a)

    def diverse(self, ranked, width: int) -> list:
        """The beam of the next depth: the best ``width`` of ``ranked`` (extensions, best
        first), none a near-duplicate of a better kept one, filled up with the best of
        the rest when fewer remain. Without this the beam fills with one partial set's
        neighbours, and the final sets collapse into one after the swaps."""
        chosen = self.greedy([e[0] for e in ranked], width)
        kept = [ranked[a] for a in chosen]
        if len(kept) == width:
            return kept
        rest = [e for e in ranked if all(e is not k for k in kept)]
        return kept + rest[: width - len(kept)]


def select_sets(
    C,
    thresholds,
    weights,
    n_free: int,
    *,
    count: int = 8,
    base=None,
    positions=None,
    fixed_positions=None,
    min_distance: float = 0.0,
    beam_width: int = BEAM_WIDTH,
    swap_passes: int = SWAP_PASSES,
    emphasis=None,
    keep: int | None = None,
) -> list[SiteSet]:
    """The ``count`` best distinct start sets of ``n_free`` points (module docstring).

    Args:
        C: (N, D) contributions [N] of the sample points to the D task directions.
        thresholds, weights: (D,) t_j [N] and w_j of the task.
        n_free: points per set (the free sites).
        count: how many sets to return (fewer if fewer distinct sets exist).
        base: (D,) supports of the fixed sites [N] (zeros if None).
        positions: (N, 3) sample positions [m], for the diversity rule.
        fixed_positions: (m, 3) fixed sites [m]: chosen points keep min_distance from them.
        min_distance: smallest distance between two points of a set [m].
        beam_width: B (1: greedy); swap_passes: 1-swap passes per final set.
        emphasis: (N,) positive weights m_i (:func:`start_emphasis`): the search runs on
            ``m_i C[i, j]``, and the sets it finds are scored and ordered by the true C.
            None: the search on C itself.
        keep: return up to this many sets (at least ``count``): the last beam's best
            distinct sets, only the first ``count`` of them improved by swaps (a pool for
            :func:`dexqp.planning.candidates.candidate_order` to rescore).

    Returns:
        list of :class:`SiteSet`, best first; deterministic (ties by the lower index).
    """
    if n_free < 1:
        raise ValueError("n_free must be >= 1")
    if emphasis is not None:
        C = np.asarray(C, dtype=float)
        m = np.asarray(emphasis, dtype=float)
        found = select_sets(
            m[:, None] * C,
            thresholds,
            weights,
            n_free,
            count=count,
            base=base,
            positions=positions,
            fixed_positions=fixed_positions,
            min_distance=min_distance,
            beam_width=beam_width,
            swap_passes=swap_passes,
            keep=keep,
        )
        true = [evaluate_set(s.indices, C, thresholds, weights, base) for s in found]
        return sorted(true, key=lambda s: (s.key, tuple(sorted(s.indices))))
    sel = _Selector(C, thresholds, weights, base, positions, fixed_positions, min_distance)
    width = max(int(beam_width), int(count), 1)
    beam = [((), sel.base.copy())]
    finals: list[tuple] = []
    for _ in range(n_free):
        pool = {}
        for chosen, h in beam:
            for ext in sel.extensions(chosen, h, width):
                key = tuple(sorted(ext[0]))
                if key not in pool:
                    pool[key] = ext
        if not pool:
            break
        finals = sorted(pool.values(), key=lambda e: (-e[2], e[3], tuple(sorted(e[0]))))
        beam = [(e[0], e[1]) for e in sel.diverse(finals, width)]
    sets = [SiteSet(c, h, float(s), float(p)) for c, h, s, p in finals if len(c) == n_free]
    total = count if keep is None else max(int(keep), count)
    out: list[SiteSet] = []
    for i, s in enumerate(sel.distinct(sets, total)):
        # a swap that turns the set into a near-duplicate of a better one is not taken;
        # the sets kept beyond ``count`` are not swapped (their swaps would cost more
        # than the whole search)
        t = sel.swapped(s, swap_passes) if i < count else s
        for candidate in (t, s):
            if not sel.near_any(candidate.indices, [o.indices for o in out]):
                out.append(candidate)
                break
    return sel.distinct(out, total)
