"""The start sets a guided plan tries, in order: guided sets and the user's own starts.

Every candidate is scored with the same evaluation (:mod:`dexqp.planning.guidance`):
its twelve supports h_j [N] at the candidate's sites, the score
``min_{t_j > 0} h_j / t_j`` and ``Phi = sum_j w_j max(0, t_j - h_j)^2`` [N^2]. A guided
set's supports are the object model's contributions of its sample points plus the
fixed sites' own (true) supports; the user's start sites (and ``planner.multistart``
extra starts) are scored by their true supports at the projected points. The list is
ordered by (-score, Phi); on a tie a user start comes before a guided set. The first
candidate that already meets the task in force closure then goes first
(:func:`closure_first`): meeting the twelve thresholds does not imply closure, and a
met set without it can cost its whole run in the closure phase.

``planner.candidates`` is how many start sets are tried at most: the user's start and
the multistart starts always, the best guided sets for the rest.

The user's good starts go first. A user (or multistart) start that scores at least
:data:`USER_FRACTION` = 0.9 of the best guided set's score (and more than 0) is tried
before every guided set, closure-first included, so that a start that is nearly as
good as the model's best is the one planned from (the 10 % is a choice, not tuned: the
score is a ratio of supports to thresholds, and a run from a start that misses by that
much is cut short by the stop rule if it stagnates).
On the benchmark meshes with random starts a user start went first in 2 of 280 plans; Figure 3-1
with guidance reaches the top from all 12 starts either way.

With ``planner.diversity = "starts"`` (the default) the guided sets are searched with
the pull towards the user's free starts (:func:`dexqp.planning.guidance.start_emphasis`,
measured there); when none of them meets the task in force closure the plain search's
best sets are used instead. The plain search is memoised per sample and task
(:func:`best_sets`): every plan of an object (a batch) asks for the same sets.

With a task epsilon (``task.min_epsilon`` > 0) the thresholds are not the whole task:
:func:`candidate_order` keeps a pool of :data:`EPSILON_POOL` sets per search and puts a
set that meets the thresholds and the epsilon first (the epsilon from the object
model's wrenches at the set's sample points, one hull a set, checked lazily), or, when
none does, rescores every candidate by ``min(score, e / t_e)`` (:func:`with_epsilon`)
and improves the first one by 1-swaps of its sample points (:func:`epsilon_swapped`).
A hull is built only where an upper bound on the epsilon from facets already known
(:func:`dexqp.grasp.epsilon.epsilon_bound`) leaves the answer open.
A set meeting the epsilon is in force closure (the epsilon proves it,
:func:`dexqp.grasp.metrics.epsilon_proves_closure`): no closure LP is needed to put it
first, and the candidates behind it are ordered only when asked for
(:class:`CandidateOrder`).

Points of a guided set keep :data:`DIVERSITY_SPACINGS` sample spacings from each other
and from the fixed sites: closer sites would act as one (their wrenches nearly equal),
and three spacings still lets two sites share a fingertip-scale feature.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence

import numpy as np

from dexqp.geometry.surface import SurfacePoint
from dexqp.grasp.epsilon import FacetStore, epsilon_bound, epsilon_model, signed_epsilon
from dexqp.planning.guidance import (
    START_PULL_LENGTH,
    order_key,
    scores,
    select_sets,
    start_emphasis,
)
from dexqp.planning.state import PlanContext

#: smallest distance between two sites of a guided set, in sample spacings
DIVERSITY_SPACINGS = 3.0
#: a user (or multistart) start scoring at least this fraction of the best guided set's
#: score is tried before every guided set (module docstring)
USER_FRACTION = 0.9
SOURCES = ("user", "multistart", "guided")
#: with a task epsilon, how many guided sets are rescored by it when the first candidate
#: misses the target (:func:`candidate_order`; measured: docs/planner.md)
EPSILON_POOL = 32
#: at most this many hulls (1-2 ms each with 4 sites) and passes for
#: :func:`epsilon_swapped`: about the time of one candidate's run that stagnates (0.3-2 s
#: measured on blob_848), spent on the model before the runs when no set meets the
#: thresholds and the epsilon
EPSILON_SWAP_HULLS = 256
EPSILON_SWAP_PASSES = 3
#: how many swaps' bounds :func:`epsilon_swapped` computes at once (:class:`SwapBound`)
SWAP_BOUND_CHUNK = 32
#: how many guided sets' epsilons an object model keeps (:func:`epsilon_of`; one float each)
EPSILON_MEMO_SIZE = 1 << 16
#: a known signed epsilon below minus this [N] says the origin is outside the hull (no
#: force closure, :func:`meets_in_closure`; round-off is far below it)
EPSILON_OUTSIDE = 1e-9
#: how many facet normals of the candidates' hulls an object model keeps for the epsilon
#: bounds (:func:`facet_store`). A bound costs about 2 F k n flops (30 us at 1024 for 4
#: sites); measured over 80 plans (4 meshes, 4 sites, robustness 0.5 and 1.0): 2092 hulls
#: without the store, 1669 at 512 normals, 1630 at 1024, 1567 at 4096
FACET_STORE_SIZE = 1024
#: how many plain (unpulled) searches :func:`best_sets` keeps
BEST_SETS_MEMO_SIZE = 16
_BEST_SETS: OrderedDict[tuple, tuple] = OrderedDict()


def best_sets(positions, search, key: tuple) -> list:
    """``search()`` (the plain search on the object model's sample ``positions``),
    memoised: the same object and task ask for the same best sets on every plan (a
    batch: every grasp of an object), and the search is most of a guided plan's
    selection time. ``key`` holds everything else the search depends on (the contact
    parameters that give C, the task, the fixed sites, the count and the distance);
    ``positions`` (the cached sample's read-only array) is compared by identity and kept
    alive with the entry, so an equal id cannot alias another sample."""
    full = (id(positions),) + key
    entry = _BEST_SETS.get(full)
    if entry is not None and entry[0] is positions:
        _BEST_SETS.move_to_end(full)
        return entry[1]
    sets = search()
    _BEST_SETS[full] = (positions, sets)
    while len(_BEST_SETS) > BEST_SETS_MEMO_SIZE:
        _BEST_SETS.popitem(last=False)
    return sets


class Candidate:
    """One start set: its sites, where it came from, its score and Phi (module docstring).

    A guided set's sites are located on the surface when first asked for (``locate``):
    most plans converge from the first candidate, and locating on a mesh costs about half
    a millisecond a point.
    """

    __slots__ = (
        "_sites",
        "_locate",
        "_closure",
        "_epsilon",
        "_hold",
        "source",
        "score",
        "objective",
        "indices",
    )

    def __init__(
        self, sites, source: str, score: float, objective: float, locate=None, indices=None
    ):
        self._sites = None if sites is None else tuple(sites)
        self._locate = locate
        self._closure = None  # memo of meets_in_closure's LP
        self._epsilon = None  # memo of epsilon_of
        self._hold = None  # memo of holds
        self.source = source
        self.score = score
        self.objective = objective
        self.indices = indices  # a guided set's sample points (free sites, in order)

    @property
    def sites(self) -> tuple[SurfacePoint, ...]:
        if self._sites is None:
            self._sites = tuple(self._locate())
        return self._sites

    @property
    def positions(self) -> np.ndarray:
        return np.stack([p.position for p in self.sites])

    def key(self) -> tuple:
        """Sort key: (-score, Phi, user before guided)."""
        return order_key(self.score, self.objective) + (self.source == "guided",)


def scored(context: PlanContext, sites, source: str) -> Candidate:
    """A candidate scored by the true supports at ``sites``."""
    h = context.supports(list(sites))
    s, phi = scores(h[None], context.thresholds, context.weights)
    return Candidate(tuple(sites), source, float(s[0]), float(phi[0]))


def guided(
    context: PlanContext, model, starts, count: int, keep=None, pull: bool | None = None
) -> list[Candidate]:
    """The ``count`` best guided sets of the object model ``model``
    (:class:`dexqp.grasp.object_model.ObjectModel`): the free sites chosen among its
    sample points, the fixed ones at their projected ``starts``. ``keep``: return up to
    that many sets of the same search (its last beam's distinct sets,
    :func:`dexqp.planning.guidance.select_sets`). ``pull``: None, the pulled search
    falling back to the plain one when no pulled set meets the task in closure (module
    docstring); True, the pulled search's sets (the plain search's without a pull);
    False, the plain search's."""
    problem = context.problem
    c = problem.contact
    C = model.contributions(
        c.friction,
        c.cone_edges,
        problem.center,
        problem.rho,
        c.torsional_friction,
        context.directions,
    )
    fixed = [p for p, free in zip(starts, context.free) if not free]
    base = context.supports(fixed) if fixed else np.zeros(C.shape[1])
    sample = model.sample
    emphasis = None
    free_starts = [p.position for p, free in zip(starts, context.free) if free]
    if context.settings.diversity == "starts" and free_starts:
        emphasis = start_emphasis(
            sample.position, np.stack(free_starts), START_PULL_LENGTH * problem.rho
        )

    def search(emphasis):
        return select_sets(
            C,
            context.thresholds,
            context.weights,
            int(context.free.sum()),
            count=count,
            base=base,
            positions=sample.position,
            fixed_positions=np.stack([p.position for p in fixed]) if fixed else None,
            min_distance=DIVERSITY_SPACINGS * sample.spacing,
            emphasis=emphasis,
            keep=keep,
        )

    def locator(indices):
        return sample_locator(context, model, starts, indices)

    def located(sets):
        return [
            Candidate(None, "guided", s.score, s.objective, locator(s.indices), s.indices)
            for s in sets
        ]

    def plain():
        key = (
            float(c.friction),
            int(c.cone_edges),
            np.asarray(problem.center, dtype=float).tobytes(),
            float(problem.rho),
            float(c.torsional_friction or 0.0),
            np.asarray(context.directions, dtype=float).tobytes(),
            context.thresholds.tobytes(),
            context.weights.tobytes(),
            np.asarray(base, dtype=float).tobytes(),
            int(context.free.sum()),
            int(count),
            keep,
            b"" if not fixed else np.stack([p.position for p in fixed]).tobytes(),
            float(DIVERSITY_SPACINGS * sample.spacing),
        )
        return best_sets(sample.position, lambda: search(None), key)

    if emphasis is None or pull is False:
        return located(plain())
    found = located(search(emphasis))
    if pull:
        return found
    if not any(meets_in_closure(context, c) for c in found):
        found = located(plain())  # no pulled set meets the task: the best sets
    return found


def sample_locator(context: PlanContext, model, starts, indices):
    """A function giving the sites of a guided set: its free sites at the sample points
    ``indices`` (in order), located all at once, the fixed ones at their ``starts``.

    A surface whose sample points carry more than their position locates them by (p,
    n): the offset surface of :mod:`dexqp.geometry.offset` (the contact normal at an
    edge), a mesh (:meth:`~dexqp.geometry.mesh.MeshSurface.locate_samples`: the face the
    point was drawn on where faces coincide)."""
    surface, sample = context.problem.surface, model.sample
    at_samples = getattr(surface, "locate_samples", None)
    at_sample = getattr(surface, "locate_sample", None)

    def locate():
        idx = list(indices)
        if at_samples is not None:
            sites = at_samples(sample.position[idx], sample.normal[idx])
        elif at_sample is not None:
            sites = [at_sample(sample.position[i], sample.normal[i]) for i in idx]
        else:
            sites = [surface.locate(sample.position[i]) for i in idx]
        chosen = iter(sites)
        return [next(chosen) if free else p for p, free in zip(starts, context.free)]

    return locate


def candidate_wrenches(context: PlanContext, model, c: Candidate, fixed=()) -> np.ndarray:
    """(m, 6) the primitive wrenches [N] of candidate ``c``: a guided set's from the
    object model at its sample points and the ``fixed`` sites' own, a user start's at its
    sites."""
    if c.indices is None:
        return context.wrenches(list(c.sites))[0].reshape(-1, 6)
    k = context.problem.contact
    params = (k.friction, k.cone_edges, context.center, context.rho, k.torsional_friction)
    W = model.wrenches(*params)[list(c.indices)].reshape(-1, 6)
    if len(fixed):
        W = np.concatenate([W, context.wrenches(list(fixed))[0].reshape(-1, 6)])
    return W


def facet_store(context: PlanContext, model) -> FacetStore:
    """The object model's :class:`dexqp.grasp.epsilon.FacetStore` at the problem's
    contact parameters and epsilon target: the facets ``b_f <= t_e`` of every hull the
    candidates built (:func:`epsilon_of`, :func:`epsilon_swapped`), shared by the plans
    of the object."""
    k = context.problem.contact
    params = (k.friction, k.cone_edges, context.center, context.rho, k.torsional_friction)
    memo = model.memo("epsilon facets", *params)
    store = memo.get(float(context.min_epsilon))
    if store is None:
        store = memo[float(context.min_epsilon)] = FacetStore(FACET_STORE_SIZE)
    return store


def _known_epsilon(context: PlanContext, model, c: Candidate, fixed=()):
    """(the model's memo of ``c``'s epsilon or None when it has none to keep, the
    cached value or None)."""
    if c._epsilon is not None:
        return None, c._epsilon
    if c.indices is None or len(fixed):
        return None, None
    k = context.problem.contact
    params = (k.friction, k.cone_edges, context.center, context.rho, k.torsional_friction)
    memo = model.memo("epsilon", *params)
    if len(memo) > EPSILON_MEMO_SIZE:
        memo.clear()
    e = memo.get(c.indices)
    if e is not None:
        c._epsilon = e
    return memo, e


def epsilon_of(context: PlanContext, model, c: Candidate, fixed=(), store=None) -> float:
    """The signed epsilon e [N] of candidate ``c`` (:func:`dexqp.grasp.epsilon.signed_epsilon`):
    a guided set's from the object model's primitive wrenches at its sample points and
    the ``fixed`` sites' own (no surface look-up), a user start's at its sites. Memoised
    on the candidate, and a guided set without fixed sites also in the object model
    (:meth:`dexqp.grasp.object_model.ObjectModel.memo`, by its sample points in order:
    the same points in the same order give qhull the same input, so the same value),
    since the plans of one object meet the same good sets again. ``store``: a
    :class:`dexqp.grasp.epsilon.FacetStore` that keeps the hull's facets ``b_f <= t_e``."""
    memo, e = _known_epsilon(context, model, c, fixed)
    if e is not None:
        return e
    W = candidate_wrenches(context, model, c, fixed)
    if store is None:
        c._epsilon = signed_epsilon(W)
    else:
        hull = epsilon_model(W[None], level=context.min_epsilon)
        store.add(hull.normals)
        c._epsilon = hull.value
    if memo is not None:
        memo[c.indices] = c._epsilon
    return c._epsilon


def epsilon_upper(context: PlanContext, model, c: Candidate, fixed=(), store=None) -> float:
    """An upper bound [N] on :func:`epsilon_of` without a hull: the value itself when it
    is memoised, else the ``store``'s facet bound (:func:`dexqp.grasp.epsilon.
    epsilon_bound`; inf without a store)."""
    _, e = _known_epsilon(context, model, c, fixed)
    if e is not None:
        return e
    if store is None:
        return np.inf
    return store.bound(candidate_wrenches(context, model, c, fixed))


def epsilon_swapped(context: PlanContext, model, starts, c: Candidate) -> Candidate | None:
    """The guided set ``c`` after 1-swaps of its sample points that raise

        score_e = min(score, e / t_e)

    (:func:`with_epsilon`), best improvement per site, at most :data:`EPSILON_SWAP_PASSES`
    passes and :data:`EPSILON_SWAP_HULLS` hulls, stopping once score_e >= 1: the swapped
    set as a rescored candidate, or None when no swap improves it (or ``c`` is a user
    start, or the task asks no epsilon).

    The thresholds' score of every swap is one row sum (the beam's); its epsilon needs a
    hull, so the swaps are tried in the order of an upper bound and only while it can
    beat the best found: with the unit normals a_f of the current set's hull, a swap S'
    has ``e(S') <= max(0, min_f h_S'(a_f))``, ``h_S'(a) = max over the wrenches of S'
    (and the fixed sites) of a . w`` (when the origin is inside, each unit direction
    bounds the inscribed radius; else e < 0), so ``score_e(S') <= min(score(S'),
    max(0, min_f h_S'(a_f)) / t_e)``: the answer is that of building every hull (the
    pattern search's bound, :class:`dexqp.planning.strategies.PatternSearch`); only the
    facets the other sites support below ``best t_e`` are used (the others cannot bound
    a swap below the best found, and any subset of unit directions still bounds e).
    Points keep
    :data:`DIVERSITY_SPACINGS` sample spacings from the others and the fixed sites."""
    if c.indices is None or context.min_epsilon <= 0:
        return None
    k = context.problem.contact
    params = (k.friction, k.cone_edges, context.center, context.rho, k.torsional_friction)
    Wm = model.wrenches(*params)
    C = model.contributions(*params, context.directions)
    fixed = [p for p, free in zip(starts, context.free) if not free]
    base = context.supports(fixed) if fixed else np.zeros(C.shape[1])
    Wf = context.wrenches(fixed)[0].reshape(-1, 6) if fixed else np.zeros((0, 6))
    P = model.sample.position
    d2 = (DIVERSITY_SPACINGS * model.sample.spacing) ** 2
    free_mask = np.ones(len(P), dtype=bool)
    for p in fixed:
        free_mask &= np.einsum("ij,ij->i", P - p.position, P - p.position) >= d2
    t_e, hulls = context.min_epsilon, 0
    store = facet_store(context, model)
    memo, memo_key = None, None
    if not fixed:  # sample points alone: the same swaps on every plan of the object
        memo = model.memo("epsilon swaps", *params)
        if len(memo) > EPSILON_MEMO_SIZE:
            memo.clear()
        memo_key = (
            tuple(c.indices),
            context.thresholds.tobytes(),
            context.weights.tobytes(),
            np.asarray(context.directions, dtype=float).tobytes(),
            float(t_e),
            float(d2),
            EPSILON_SWAP_HULLS,
            EPSILON_SWAP_PASSES,
        )
        if memo_key in memo:
            return _swapped_candidate(context, model, starts, c, *memo[memo_key])

    def value(idx):
        """((score_e, score, Phi, e), the normals of the facets b_f <= t_e (and the
        lowest), every facet's normal): one hull."""
        h = base + C[list(idx)].sum(axis=0)
        s, phi = scores(h[None], context.thresholds, context.weights)
        hull = epsilon_model(np.concatenate([Wm[list(idx)].reshape(-1, 6), Wf])[None])
        e = hull.value
        low = hull.normals[hull.offsets <= max(t_e, e)]  # epsilon_model's level t_e
        return (min(float(s[0]), e / t_e), float(s[0]), float(phi[0]), e), low, hull.normals

    idx = list(c.indices)
    # the facets of the current set's hull: its own hull's, built when it was valued
    best, _, normals_best = value(idx)
    for _ in range(EPSILON_SWAP_PASSES):
        improved = False
        for r in range(len(idx)):
            if best[0] >= 1.0 or hulls >= EPSILON_SWAP_HULLS:
                break
            others = idx[:r] + idx[r + 1 :]
            normals = normals_best
            if normals.shape[0] == 0:
                continue
            rest = (np.concatenate([Wm[others].reshape(-1, 6), Wf]) @ normals.T).max(axis=0)
            # a facet the other sites already support beyond best t_e cannot bound any
            # swap below the best: only the others are used (a subset: still a bound)
            useful = rest <= best[0] * t_e
            if useful.any():
                a = normals[useful]
                point = (Wm.reshape(-1, 6) @ a.T).reshape(Wm.shape[0], -1, len(a)).max(axis=1)
                h_e = np.maximum(point, rest[useful]).min(axis=1)  # (N,)
            else:
                h_e = np.full(Wm.shape[0], np.inf)
            score, _ = scores(base + C[others].sum(axis=0) + C, context.thresholds, context.weights)
            ub = np.minimum(score, np.maximum(h_e, 0.0) / t_e)
            allowed = free_mask.copy()
            for o in others:
                allowed &= np.einsum("ij,ij->i", P - P[o], P - P[o]) >= d2
            ub[~allowed] = -np.inf
            # only this search's own hulls bound the swaps: what the budget of hulls buys
            # must not depend on the plans before (the store's facets would skip more)
            seen = SwapBound(np.concatenate([Wm[others].reshape(-1, 6), Wf]))
            ranked = np.argsort(-ub, kind="stable")
            chunk, chunk_at, version = np.zeros(0), 0, -1  # bounds of ranked[chunk_at:]
            for pos, i in enumerate(ranked):
                if ub[i] <= best[0] or hulls >= EPSILON_SWAP_HULLS:
                    break
                if version != seen.version or pos >= chunk_at + chunk.size:
                    chunk_at, version = pos, seen.version  # the next points' bounds at once
                    chunk = seen.bounds(Wm[ranked[pos : pos + SWAP_BOUND_CHUNK]])
                if chunk[pos - chunk_at] / t_e <= best[0]:
                    continue  # the facets of the swaps tried bound it below the best
                trial = others[:r] + [int(i)] + others[r:]
                found, normals_found, normals_all = value(trial)
                hulls += 1
                seen.add(normals_found)
                store.add(normals_found)
                if found[0] > best[0]:
                    best, idx, improved = found, trial, True
                    normals_best = normals_all
        if not improved or best[0] >= 1.0:
            break
    if memo is not None:
        memo[memo_key] = (tuple(idx), best)
    return _swapped_candidate(context, model, starts, c, tuple(idx), best)


def _swapped_candidate(context, model, starts, c: Candidate, idx: tuple, best) -> Candidate | None:
    """The candidate of :func:`epsilon_swapped`'s answer: the sample points ``idx`` with
    ``best`` = (score_e, score, Phi, e); None when they are ``c``'s own."""
    if tuple(idx) == tuple(c.indices):
        return None
    score_e, _, phi, e = best
    out = Candidate(
        None,
        "guided",
        score_e,
        phi + context.epsilon_weight * max(0.0, context.min_epsilon - e) ** 2,
        sample_locator(context, model, starts, tuple(idx)),
        tuple(idx),
    )
    out._epsilon = e
    return out


class SwapBound:
    """An upper bound on the signed epsilon of the sets ``R + {i}`` (the rest R of a set
    with one site replaced by sample point i) from unit facet normals ``a`` of hulls
    already built (:func:`dexqp.grasp.epsilon.epsilon_bound`): ``e(R + {i}) <= max(0,
    min_a max(h_R(a), max_j a . w_ij))`` [N], ``h_R(a)`` the rest's support along a.
    The swaps of :func:`epsilon_swapped` are tried in the order of a first bound; each
    hull built adds its low facets here, and a swap this bound puts at or below the best
    found is skipped: no hull it would have built could have beaten the best."""

    def __init__(self, rest: np.ndarray):
        self.rest = np.asarray(rest, dtype=float).reshape(-1, 6)  # (m, 6) R's wrenches
        self.normals = np.zeros((0, 6))
        self.support = np.zeros(0)  # h_R(a) of each normal
        self.version = 0  # how many times normals were added

    def add(self, normals: np.ndarray) -> None:
        """Keep unit normals (F, 6)."""
        a = np.asarray(normals, dtype=float).reshape(-1, 6)
        if a.shape[0] == 0:
            return
        self.normals = np.concatenate([self.normals, a])
        self.version += 1
        if self.rest.shape[0]:
            self.support = np.concatenate([self.support, (self.rest @ a.T).max(axis=0)])
        else:
            self.support = np.concatenate([self.support, np.full(a.shape[0], -np.inf)])

    def bound(self, W: np.ndarray) -> float:
        """The bound [N] on ``e(R + {i})`` with ``W`` (k, 6) point i's wrenches (inf
        before any normal)."""
        return epsilon_bound(W, self.normals, self.support)

    def bounds(self, W: np.ndarray) -> np.ndarray:
        """(c,) :meth:`bound` of c points at once, ``W`` (c, k, 6)."""
        W = np.asarray(W, dtype=float)
        if self.normals.shape[0] == 0:
            return np.full(W.shape[0], np.inf)
        h = np.maximum((W @ self.normals.T).max(axis=1), self.support)  # (c, F)
        return np.maximum(h.min(axis=1), 0.0)


def with_epsilon(context: PlanContext, model, c: Candidate, fixed=(), store=None) -> Candidate:
    """``c`` rescored with the task's epsilon target t_e (``task.min_epsilon``): its
    epsilon e (:func:`epsilon_of`) is one more ratio of the score and one more term of
    Phi, as in the planner's objective::

        score_e = min(score, e / t_e),   Phi_e = Phi + w_e max(0, t_e - e)^2

    so that score_e >= 1 says the set meets the thresholds and the epsilon target
    (``store``: :func:`epsilon_of`'s)."""
    e = epsilon_of(context, model, c, fixed, store)
    t = context.min_epsilon
    out = Candidate(
        c._sites,
        c.source,
        min(c.score, e / t),
        c.objective + context.epsilon_weight * max(0.0, t - e) ** 2,
        c._locate,
        c.indices,
    )
    out._closure, out._epsilon = c._closure, e
    return out


#: relative margin of the bounds that let a hull be skipped (:func:`rescored_best`,
#: :func:`candidate_order`): a bound equal to the value up to round-off never decides
BOUND_MARGIN = 1e-9


def rescored_best(context: PlanContext, model, sets, room: int, fixed=(), store=None):
    """The first ``room`` of ``sorted((with_epsilon(c) for c in sets), key=Candidate.key)``
    (:func:`with_epsilon`), with a hull only for the sets that can be among them: the
    sets are taken in the order of the bound ``min(score, u / t_e)`` on score_e (u:
    :func:`epsilon_upper`), and the rest is skipped once the bound of the next is below
    the ``room``-th best score_e found (it sorts behind them whatever its epsilon)."""
    sets = list(sets)
    if room <= 0:
        return []
    t_e = context.min_epsilon
    bounds = [min(c.score, epsilon_upper(context, model, c, fixed, store) / t_e) for c in sets]
    done: list[tuple[int, Candidate]] = []
    for j in sorted(range(len(sets)), key=lambda j: -bounds[j]):
        if len(done) >= room:
            kth = sorted(done, key=lambda d: (d[1].key(), d[0]))[room - 1][1].score
            if bounds[j] < kth - BOUND_MARGIN * abs(kth):
                break
        done.append((j, with_epsilon(context, model, sets[j], fixed, store)))
    done.sort(key=lambda d: (d[1].key(), d[0]))
    return [c for _, c in done[:room]]


def holds(context: PlanContext, c: Candidate) -> bool:
    """Whether candidate ``c``'s sites (the fixed ones included) meet the task's
    passive-hold criterion (``task.hold``, :meth:`PlanContext.hold_margin`: one small
    SOCP); True when the task asks none. Memoised on the candidate."""
    if context.hold <= 0:
        return True
    if c._hold is None:
        # closure known: its LP said so, or the set meets an epsilon target t_e > 0 (a
        # guided set's epsilon is the object model's, whose wrenches are its sites' to
        # round-off, ~1e-15 N, far below any t_e: their hull holds the ball too)
        t_e = context.min_epsilon
        closed = bool(c._closure) or (t_e > 0 and c._epsilon is not None and c._epsilon >= t_e)
        c._hold = bool(context.hold_margin(list(c.sites), closed) >= 0)
    return c._hold


def candidate_order(context: PlanContext, model, starts, user: list[Candidate], count: int):
    """The candidates a guided plan tries, in order (module docstring): the user's
    ``user`` candidates and the ``count`` best guided sets, ordered by :func:`ordered`
    behind the good user starts, the first met one in closure first
    (:func:`closure_first`).

    With a task epsilon (``task.min_epsilon = t_e > 0``) the twelve thresholds are not
    the whole task, and the order must find a set that meets both. The searches keep
    :data:`EPSILON_POOL` sets (their last beam's distinct sets), the pulled search's
    first, then the plain one's; within each, in the order above and then by key, the
    first candidate that meets the thresholds (score >= 1) with an epsilon >= t_e
    (:func:`epsilon_of`, one hull a candidate, stopping at the first) goes first, before
    the order above. When none does, every candidate is rescored with its epsilon
    (:func:`with_epsilon`) and ordered the same way by the new scores, behind the first
    candidate of the order above if it meets the thresholds (only its epsilon is
    missing, and a run from a met set often closes it; measured: docs/planner.md).

    The search for the set that meets both runs over the order without the closure-first
    move, with no closure LP: a set with e >= t_e > 0 is in force closure
    (:func:`dexqp.grasp.metrics.epsilon_proves_closure`), so the first such set is at or
    behind the first met set in closure, and every set the move would have put before it
    is either that set or one without the epsilon; the same set is found. (A guided
    set's e is the model's, whose sample frames are those its sites are located with.)
    The candidates behind it are ordered only when the plan asks for them
    (:class:`CandidateOrder`): a plan that converges from the first pays for no other.

    When no set meets both, the first candidate of the rescored order is improved by
    1-swaps of its sample points for score_e (:func:`epsilon_swapped`, a bounded number
    of hulls); the swapped set, when better, goes first (it has the best score_e found,
    the order's own key), the others keep their order behind it, computed only when the
    plan asks for them (no score_e then reaches 1, so the closure-first move keeps the
    rescored order and its first candidate needs only the best rescored set). Measured
    on blob_848 at robustness 1.0 (4 sites, 10 seeded starts): 10 of 10 converge from
    the first candidate, against 7 of 10 after 2-8 candidates without it
    (benchmarks/RESULTS.md).

    Hulls that cannot change the answer are skipped: a candidate's epsilon is bounded
    above by the facets of the object's earlier hulls (:func:`facet_store`,
    :func:`epsilon_upper`), so a set whose bound is below t_e is not checked further,
    and the rescored order is built best bound first (:func:`rescored_best`).

    With a passive-hold load (``task.hold > 0``) the same pools are searched for the
    first candidate that meets the thresholds, the epsilon (if asked) and the hold
    criterion (:func:`holds`, one small SOCP a candidate, stopping at the first); when
    none does, the order is the one without it (with an epsilon, rescored as above)."""
    if context.min_epsilon <= 0 and context.hold <= 0:
        return _order(context, user, guided(context, model, starts, count), count)
    fixed = [p for p, free in zip(starts, context.free) if not free]
    t_e = context.min_epsilon
    store = facet_store(context, model) if t_e > 0 else None

    met_epsilon = []  # the candidates met the thresholds and the epsilon (not the hold)

    def meets_epsilon(c: Candidate) -> bool:  # the facet bound first: a hull only if it may
        if epsilon_upper(context, model, c, fixed, store) < t_e * (1.0 - BOUND_MARGIN):
            return False
        if epsilon_of(context, model, c, fixed, store) < t_e:
            return False
        met_epsilon.append(c)
        return True

    seen: list[Candidate] = []
    pools: list[tuple[bool, list[Candidate]]] = []
    for pull in (True, False):
        pool = guided(context, model, starts, count, keep=EPSILON_POOL, pull=pull)
        if pull is False and [c.indices for c in pool] == [c.indices for c in seen]:
            break  # no pull: the plain search's sets were the first pool
        seen = seen + pool
        pools.append((pull, pool))
        listed = _order(context, user, pool, count, closure=False)
        rest = sorted((c for c in pool if all(c is not o for o in listed)), key=Candidate.key)
        for c in listed + rest:
            if c.score >= 1.0 and (t_e <= 0 or meets_epsilon(c)) and holds(context, c):

                def tail(c=c, pool=pool):
                    order = _order(context, user, pool, count)
                    return [o for o in order if o is not c][: count - 1]

                return CandidateOrder([c], tail)
    first = None  # where the plan without the epsilon would start: the first pool's
    for pull, pool in pools:  # first candidate, from the pulled pool if one of it is met
        if pull is False or any(meets_in_closure(context, c) for c in pool):
            first = _order(context, user, pool, count)
            break
    if t_e <= 0:  # only the hold was asked, and no candidate meets it: the plain order
        return first if first is not None else _order(context, user, seen, count)
    first = None if first is None else first[0]
    given, user = user, [with_epsilon(context, model, c, fixed, store) for c in user]
    unique = {c.indices: c for c in reversed(seen)}  # the first of equal sets
    room = max(0, count - len(user))  # how many guided sets the order takes (:func:`ordered`)
    if first is None:  # no pull: the one pool
        first = _order(context, given, seen, count)[0]

    def rescored_order(room):
        rescored = rescored_best(context, model, unique.values(), room, fixed, store)
        order = _order(context, user, rescored, count)
        if first.score >= 1.0:  # it meets the thresholds: only the epsilon is missing
            same = [o for o in order if o.indices == first.indices and o.source == first.source]
            keep = same[0] if same else with_epsilon(context, model, first, fixed, store)
            order = [keep] + [o for o in order if o is not keep][: count - 1]
        return order

    # no candidate meets the thresholds and the epsilon: no score_e reaches 1, the
    # closure-first move keeps the rescored order, and its first candidate is the best of
    # the user's and the best rescored set (room 1); the others only when asked for
    head = rescored_order(min(room, 1) if not met_epsilon else room)
    swapped = epsilon_swapped(context, model, starts, head[0])
    if met_epsilon:
        order = head
        return [swapped] + order[: count - 1] if swapped is not None else order

    def tail(swapped=swapped):
        order = rescored_order(room)
        return order[: count - 1] if swapped is not None else order[1:]

    # the first candidate, swapped until it meets both
    return CandidateOrder([swapped if swapped is not None else head[0]], tail)


class CandidateOrder(Sequence):
    """The candidates in the order they are tried: the first ones known, the rest
    (``tail()``) computed when first asked for (iterating past the known ones, indexing
    beyond them, ``len``). A plan that converges from its first candidate never orders
    the others (their closure LPs, :func:`closure_first`)."""

    def __init__(self, head, tail=None):
        self._items = list(head)
        self._tail = tail

    def _all(self) -> list[Candidate]:
        if self._tail is not None:
            tail, self._tail = self._tail, None
            self._items.extend(tail())
        return self._items

    def __iter__(self):
        i = 0
        while i < len(self._items) or self._tail is not None:
            if i == len(self._items):
                self._all()
                continue
            yield self._items[i]
            i += 1

    def __getitem__(self, i):
        if isinstance(i, int) and 0 <= i < len(self._items):
            return self._items[i]
        return self._all()[i]

    def __len__(self) -> int:
        return len(self._all())


def _order(
    context: PlanContext, user, guided_sets, count: int, closure: bool = True
) -> list[Candidate]:
    """:func:`ordered`, the good user starts first, then (with ``closure``)
    :func:`closure_first`."""
    order = ordered(user, guided_sets, count)
    if not closure:
        return order
    good = len(good_user(user, guided_sets[: max(0, count - len(user))]))
    return order[:good] + closure_first(context, order[good:])


def meets_in_closure(context: PlanContext, c: Candidate) -> bool:
    """Whether ``c`` already meets the task (score >= 1) and, with
    ``planner.require_force_closure``, its sites are in force closure (decided once per
    candidate: by its signed epsilon e where e proves closure,
    :func:`dexqp.grasp.metrics.epsilon_proves_closure`, or e < -:data:`EPSILON_OUTSIDE`
    puts the origin outside the hull; else by the closure LP)."""
    if c.score < 1.0:
        return False
    if not context.settings.require_force_closure:
        return True
    if c._closure is None:
        from dexqp.grasp.metrics import epsilon_proves_closure, force_closure

        W, _ = context.wrenches(list(c.sites))
        # an epsilon decides without the LP when it can: the candidate's own if known,
        # else the hull of these wrenches (a third of the LP's time), not kept (a guided
        # set's own epsilon is the object model's)
        e = c._epsilon if c._epsilon is not None else signed_epsilon(W)
        if epsilon_proves_closure(W, e):
            c._closure = True
        elif e < -EPSILON_OUTSIDE:
            c._closure = False  # the origin lies outside the hull: no closure
        else:
            c._closure = bool(force_closure(W, distance=False).force_closure)
    return c._closure


def closure_first(context: PlanContext, order: list[Candidate]) -> list[Candidate]:
    """``order`` with the first candidate that already meets the task (score >= 1) in
    force closure moved to the front: a plan that converges at once. The candidates are
    checked in order and the search stops at the first such one (one closure LP per
    candidate that meets the task without closure before it); the rest keep their
    order. Without ``planner.require_force_closure`` the order is returned unchanged.
    The planner applies it behind the good user starts (:func:`good_user`)."""
    if not context.settings.require_force_closure:
        return order
    for i, c in enumerate(order):
        if meets_in_closure(context, c):
            return [c, *order[:i], *order[i + 1 :]]
    return order


def good_user(user: list[Candidate], guided_sets: list[Candidate]) -> list[Candidate]:
    """The user's candidates that score at least :data:`USER_FRACTION` of the best
    guided set's score (all of them without guided sets; none if that score is not
    positive, as for a partial set with a direction no point contributes to)."""
    if not guided_sets:
        return [c for c in user if c.score > 0]
    best = max(c.score for c in guided_sets)
    if not best > 0:
        return []
    return [c for c in user if c.score > 0 and c.score >= USER_FRACTION * best]


def ordered(user: list[Candidate], guided_sets: list[Candidate], count: int) -> list[Candidate]:
    """The user's candidates and the best guided sets, at most ``count`` (at least the
    user's): first the good user starts (:func:`good_user`), in :meth:`Candidate.key`
    order, then the rest ordered by :meth:`Candidate.key`."""
    room = max(0, count - len(user))
    good = sorted(good_user(user, guided_sets[:room]), key=Candidate.key)
    rest = [c for c in user if all(c is not g for g in good)] + guided_sets[:room]
    return good + sorted(rest, key=Candidate.key)
