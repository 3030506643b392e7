"""The augmented object model (paper sections 2.2 and 3): what every point of the object can do.

Sampled model. :class:`ObjectModel` holds an area-uniform sample of the surface
(:meth:`dexqp.geometry.surface.Surface.sample`: ``N`` points with frames, resolution
``spacing = sqrt(area / N)``) as :class:`dexqp.grasp.contact.Contacts`, and per task
parameters (``mu``, ``k``, centre ``c``, ``rho``, torsional friction ``gamma``) the
primitive wrenches ``w_ie`` of every sample point i (:meth:`Contacts.wrenches`: the ``k``
pyramid edges for hard contacts, the ``2k`` soft-finger wrenches of
:mod:`dexqp.grasp.soft_contact` for ``gamma > 0``) and its contribution to the support of
each of the task's directions ``D_j`` (the twelve of
:data:`dexqp.grasp.wrench_set.DIRECTIONS`, or the task's larger set),

    C[i, j] = max(0, max_e D_j . w_ie)                                       (N, D) [N]

so that the support of a set S of sites is ``h_S(D_j) = sum_{i in S} C[i, j]``
(:func:`dexqp.grasp.wrench_set.site_supports`): a start set is scored by summing rows.

Cache. The sample is computed once per surface content and sample parameters: in memory
for every surface (keyed by ``surface.describe()``, ``count``, ``seed`` and
:data:`dexqp.geometry.sampling.SAMPLING_VERSION`), and for meshes also on disk next to the
mesh model (:func:`dexqp.cache.cache_directory`, ``$DEXQP_CACHE_DIR``), in
``object-model-<sha256>.npz`` keyed by the mesh's content key
(:attr:`~dexqp.geometry.mesh.MeshSurface.cache_key`), ``count``, ``seed`` and the sampling
version. :data:`CACHE_STATS` counts builds and hits. Every model built on a sample held in
memory shares its :class:`~dexqp.grasp.contact.Contacts` and its memo of wrenches and
contributions (:meth:`ObjectModel.wrenches`, :meth:`ObjectModel.contributions`): the
plans of one object compute them once.

Per-vertex table. :func:`vertex_wrenches` keeps the older per-vertex form of the model for
a mesh: for every vertex ``v`` at its smooth vertex frame
(:meth:`~dexqp.geometry.mesh.MeshSurface.vertex_frames`)

    W[v, j]  = [ f_vj ; (V_v - c) x f_vj / rho ]                  (V, k, 6)   [N, N]
    dW[v, j] = d W[v, j] / d (du, dv)                              (V, k, 6, 2) [N/m]

kept in the mesh's generic memo (``mesh.memo``), read-only.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from dexqp.cache import load_arrays, save_arrays
from dexqp.errors import InputError
from dexqp.geometry.sampling import ARRAY_NAMES, SAMPLING_VERSION, SurfaceSample, check_count
from dexqp.grasp.contact import Contacts, check_gamma
from dexqp.grasp.wrench_set import DIRECTIONS, site_supports

__all__ = [
    "CACHE_STATS",
    "DEFAULT_COUNT",
    "ObjectModel",
    "clear_memory_cache",
    "vertex_contacts",
    "vertex_wrenches",
]

MEMO_KEY = "dexqp.grasp.object_model.vertex_wrenches"

#: Default sample size N. Spacing sqrt(A / N) at N = 2000 is 2.4-4.2 mm on meshes of
#: 3-12 cm (4.0 mm on a sphere of radius 5 cm): fingertip-scale. Measured: the best min
#: support over 4 sampled points at mu 0.5, k 4, thresholds 1 (greedy from the 16 best
#: first points, then 1-swap local search; mean of seeds 0, 1) on 7 watertight meshes of
#: 3-12 cm, averaged: 1.078 at N = 500, 1.099 at 1000, 1.124 at 2000, 1.133 at 4000, 1.128
#: at 8000 (on trimesh.creation box, cylinder, capsule, icosphere: within 1.2% from 1000 on):
#: beyond 2000 the gain is under 1%, below it 2-4%. Building it costs 3-8 ms per mesh.
DEFAULT_COUNT = 2000

#: counters of sample builds and cache hits (tests and benchmarks read them)
#: the kind of cache file (dexqp.cache): object-model-<key>.npz
CACHE_KIND = "object-model"
CACHE_STATS = {"builds": 0, "memory_hits": 0, "disk_hits": 0, "disk_writes": 0}
_MEMORY_CACHE: OrderedDict[str, SurfaceSample] = OrderedDict()
_MEMORY_CACHE_SIZE = 32
#: per sample in memory: its Contacts and the memo of its wrenches and contributions,
#: shared by every model built on it (a batch of plans of one object computes them once)
_DERIVED: OrderedDict[str, tuple] = OrderedDict()


def clear_memory_cache() -> None:
    """Forget every sample held in memory (the disk cache is left alone)."""
    _MEMORY_CACHE.clear()
    _DERIVED.clear()


def _sample_key(surface, count: int, seed: int) -> tuple[str, bool]:
    """(SHA-256 hex key, whether the sample goes to disk): by the mesh content key for a
    mesh, by ``surface.describe()`` otherwise."""
    content = getattr(surface, "cache_key", None)
    on_disk = isinstance(content, str)
    if not on_disk:
        content = json.dumps(surface.describe(), sort_keys=True)
    text = f"dexqp-object-model/{SAMPLING_VERSION}/{surface.kind}/{content}/{count}/{seed}"
    return hashlib.sha256(text.encode()).hexdigest(), on_disk


def _load_disk(key: str) -> SurfaceSample | None:
    data = load_arrays(CACHE_KIND, key, SAMPLING_VERSION)
    if data is None:
        return None
    try:  # SurfaceSample checks the arrays' shapes and finiteness
        sample = SurfaceSample(
            **{name: data[name] for name in ARRAY_NAMES},
            spacing=float(data["spacing"]),
            area=float(data["area"]),
            seed=int(data["seed"]),
        )
    except Exception:  # an array missing or malformed: rebuild
        return None
    sound = np.isfinite(sample.spacing) and sample.spacing > 0 and np.isfinite(sample.area)
    return sample if sound and sample.area > 0 else None


def _save_disk(key: str, sample: SurfaceSample) -> None:
    arrays = dict(sample.arrays(), spacing=sample.spacing, area=sample.area, seed=sample.seed)
    if save_arrays(CACHE_KIND, key, SAMPLING_VERSION, arrays):
        CACHE_STATS["disk_writes"] += 1


def _sample_for(surface, count: int, seed: int) -> tuple[SurfaceSample, str, str]:
    """(sample, source, key) with source "memory", "disk" or "built" and the sample's
    cache key (:func:`_sample_key`)."""
    key, on_disk = _sample_key(surface, count, seed)
    sample = _MEMORY_CACHE.get(key)
    if sample is not None:
        _MEMORY_CACHE.move_to_end(key)
        CACHE_STATS["memory_hits"] += 1
        return sample, "memory", key
    sample = _load_disk(key) if on_disk else None
    if sample is not None:
        CACHE_STATS["disk_hits"] += 1
        source = "disk"
    else:
        sample = surface.sample(count, seed)
        CACHE_STATS["builds"] += 1
        source = "built"
        if on_disk:
            _save_disk(key, sample)
    _MEMORY_CACHE[key] = sample
    while len(_MEMORY_CACHE) > _MEMORY_CACHE_SIZE:
        _MEMORY_CACHE.popitem(last=False)
    return sample, source, key


def _parameters(mu, k, center, rho, gamma) -> tuple:
    """The memo key of the wrench parameters, checked (gamma 0 means hard contacts)."""
    c = np.asarray(center, dtype=float).reshape(-1)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise InputError("center_of_mass", "3 finite numbers", center)
    g = 0.0 if gamma is None or float(gamma) == 0.0 else check_gamma(gamma)
    return float(mu), int(k), tuple(c.tolist()), float(rho), g


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """The sampled augmented object model of a surface (module docstring).

    Build with :meth:`build`. Attributes:
        surface: the sampled :class:`dexqp.geometry.surface.Surface`.
        sample: the :class:`dexqp.geometry.sampling.SurfaceSample` (N points).
        contacts: the sample as :class:`dexqp.grasp.contact.Contacts` (frames only).
        build_s: seconds spent building this model (sampling, or reading a cache) [s].
        source: where the sample came from: "memory", "disk", "built" (:meth:`build`) or
            "given" (:meth:`from_sample`).
    """

    surface: object
    sample: SurfaceSample
    contacts: Contacts
    build_s: float
    source: str
    _memo: dict = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, surface, count: int | None = None, seed: int = 0) -> ObjectModel:
        """The model of ``surface`` with ``count`` sample points (default
        :data:`DEFAULT_COUNT`), drawn with ``seed``; cached (module docstring)."""
        t0 = time.perf_counter()
        count = check_count(DEFAULT_COUNT if count is None else count)
        sample, source, key = _sample_for(surface, count, int(seed))
        derived = _DERIVED.get(key)
        if derived is None or derived[0] is not sample:
            derived = (sample, Contacts.from_arrays(sample.arrays()), {})
        _DERIVED[key] = derived
        _DERIVED.move_to_end(key)
        while len(_DERIVED) > _MEMORY_CACHE_SIZE:
            _DERIVED.popitem(last=False)
        return cls(
            surface=surface,
            sample=sample,
            contacts=derived[1],
            build_s=time.perf_counter() - t0,
            source=source,
            _memo=derived[2],
        )

    @classmethod
    def from_sample(cls, surface, sample: SurfaceSample) -> ObjectModel:
        """The model of given points of ``surface`` (e.g. located start points,
        :meth:`SurfaceSample.from_points`); not cached."""
        t0 = time.perf_counter()
        contacts = Contacts.from_arrays(sample.arrays())
        return cls(surface, sample, contacts, time.perf_counter() - t0, "given")

    def __len__(self) -> int:
        return len(self.sample)

    @property
    def count(self) -> int:
        """N, the number of sample points."""
        return len(self.sample)

    def wrenches(self, mu: float, k: int, center, rho: float, gamma: float = 0.0) -> np.ndarray:
        """Primitive wrenches of the sample points, (N, k, 6) for hard contacts
        (``gamma = 0``) or (N, 2k, 6) soft-finger ones (``gamma > 0`` [m]), read-only,
        memoised per parameters (:meth:`dexqp.grasp.contact.Contacts.wrenches`)."""
        key = ("wrenches",) + _parameters(mu, k, center, rho, gamma)
        W = self._memo.get(key)
        if W is None:
            mu_, k_, c, rho_, g = key[1:]
            W = self.contacts.wrenches(mu_, k_, np.array(c), rho_, g or None)
            W.setflags(write=False)
            self._memo[key] = W
        return W

    def memo(self, name: str, mu: float, k: int, center, rho: float, gamma: float = 0.0) -> dict:
        """A dict kept with the model's sample for the quantities its users derive from
        the wrenches at these parameters (``name`` tells them apart), shared like the
        wrenches by every model of the sample (module docstring)."""
        key = (name,) + _parameters(mu, k, center, rho, gamma)
        return self._memo.setdefault(key, {})

    def contributions(
        self, mu: float, k: int, center, rho: float, gamma: float = 0.0, directions=None
    ) -> np.ndarray:
        """``C[i, j] = max(0, max_e D_j . w_ie)`` (N, D) [N] (module docstring), columns in
        the order of ``directions`` (D, 6) (default :data:`dexqp.grasp.wrench_set.DIRECTIONS`,
        ``Fx+ .. Mz+, Fx- .. Mz-``); read-only, memoised per parameters and directions."""
        D = DIRECTIONS if directions is None else np.asarray(directions, dtype=float)
        key = ("contributions",) + _parameters(mu, k, center, rho, gamma)
        if directions is not None and not np.array_equal(D, DIRECTIONS):
            key = key + (D.tobytes(),)
        C = self._memo.get(key)
        if C is None:
            C = np.ascontiguousarray(site_supports(self.wrenches(mu, k, center, rho, gamma), D).T)
            C.setflags(write=False)
            self._memo[key] = C
        return C


def vertex_contacts(mesh) -> Contacts:
    """:class:`dexqp.grasp.contact.Contacts` of the mesh's vertex frames, with derivatives."""
    return Contacts.from_arrays(mesh.vertex_frames())


def vertex_wrenches(mesh, mu: float, k: int, center, rho: float):
    """Per-vertex primitive wrenches and their derivatives (the per-vertex object model).

    Args:
        mesh: a :class:`dexqp.geometry.mesh.MeshSurface`.
        mu: friction coefficient (> 0); k: pyramid edges (>= 3).
        center: (3,) centre of mass c [m]; rho: torque scale [m] (> 0).

    Returns:
        (W, dW): W (V, k, 6) and dW (V, k, 6, 2) (:meth:`Contacts.wrenches`,
        :meth:`Contacts.wrench_derivatives` at the vertex frames), read-only, memoised
        per mesh and (mu, k, center, rho).
    """
    c = np.asarray(center, dtype=float).reshape(3)
    key = (MEMO_KEY, float(mu), int(k), tuple(c.tolist()), float(rho))
    hit = mesh.memo.get(key)
    if hit is not None:
        return hit
    contacts = vertex_contacts(mesh)
    W = contacts.wrenches(mu, k, c, rho)
    dW = contacts.wrench_derivatives(mu, k, c, rho)
    W.setflags(write=False)
    dW.setflags(write=False)
    mesh.memo[key] = (W, dW)
    return W, dW
