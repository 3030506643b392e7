"""Area-uniform samples of a surface: points with their frames (the sample of the object model).

A :class:`SurfaceSample` of ``N`` points of a surface of area ``A`` [m^2] holds, per point,
the position ``p`` [m], the outward unit normal ``n``, the tangents ``(t1, t2)`` and the
principal curvatures, built by the same frame rule as
:func:`dexqp.geometry.surface.build_point` (so a sampled point's frame equals
``surface.locate(p)``'s). Its resolution is

    spacing = sqrt(A / N)                                                      [m]

the side of the square of area ``A / N`` that each point stands for: neighbouring points
are about that far apart, so a surface feature wider than a few ``spacing`` holds a point.

Points are drawn area-uniformly through measure-preserving maps from the unit square
(or cube) to the surface, fed with a low-discrepancy sequence instead of independent
uniforms (stratification at no cost): the additive recurrence of the generalised golden
ratio ("R_d" Kronecker sequence, M. Roberts 2018), ``u_i = frac(s + (i + 1) alpha)`` with
``alpha_j = phi_d^-(j+1)``, ``phi_d`` the real root of ``x^(d+1) = x + 1``, randomised by a
shift ``s`` drawn from ``numpy.random.default_rng(seed)`` (Cranley-Patterson rotation:
every point is uniform on the cube, the set is evenly spread). The same
``(surface, count, seed)`` gives the same sample.

:data:`SAMPLING_VERSION` names the algorithm; it is part of the object model's cache key
(:mod:`dexqp.grasp.object_model`) and must be bumped when a sample would change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexqp.errors import InputError

__all__ = [
    "SAMPLING_VERSION",
    "SurfaceSample",
    "check_count",
    "kronecker_sequence",
    "triangle_points",
]

#: bump when the points drawn for a (surface, count, seed) change
SAMPLING_VERSION = 1
#: arrays of a sample (each (N, 3), curvatures (N, 2))
ARRAY_NAMES = ("position", "normal", "t1", "t2", "curvatures")


def check_count(count) -> int:
    """A sample size: an integer >= 1."""
    try:
        n = int(count)
    except (TypeError, ValueError):
        raise InputError("count", "an integer >= 1", count) from None
    if n != count or n < 1:
        raise InputError("count", "an integer >= 1", count)
    return n


def _generalised_golden_ratio(d: int) -> float:
    """The real root > 1 of ``x^(d+1) = x + 1`` (d = 1: the golden ratio), by fixed point."""
    x = 2.0
    for _ in range(64):
        x = (1.0 + x) ** (1.0 / (d + 1))
    return x


def kronecker_sequence(count: int, dim: int, seed: int = 0) -> np.ndarray:
    """``count`` points (count, dim) in [0, 1)^dim: the shifted R_d sequence (module docstring).

    ``u_i = frac(s + (i + 1) alpha)``, ``alpha_j = phi^-(j+1)``, ``s ~ U[0, 1)^dim`` from
    ``numpy.random.default_rng(seed)``.
    """
    phi = _generalised_golden_ratio(dim)
    alpha = phi ** -np.arange(1, dim + 1)
    shift = np.random.default_rng(seed).random(dim)
    i = np.arange(1, count + 1, dtype=float)[:, None]
    return np.mod(shift + i * alpha, 1.0)


def triangle_points(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (N, 3) of area-uniform points of a triangle from u, v in [0, 1).

    ``b = (1 - sqrt(u), sqrt(u) (1 - v), sqrt(u) v)``: the density of ``sqrt(u)`` is
    ``2 r`` on [0, 1], the length of the triangle's cross-section at that distance from
    the first corner.
    """
    r = np.sqrt(u)
    return np.stack([1.0 - r, r * (1.0 - v), r * v], axis=1)


def _unit_rows(a, name: str) -> None:
    if not np.allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-9):
        raise InputError("sample", f"unit vectors in {name}")


@dataclass(frozen=True, eq=False)
class SurfaceSample:
    """N points of a surface, area-uniform, with their frames (module docstring).

    Attributes:
        position: (N, 3) points p on the surface [m].
        normal: (N, 3) outward unit normals n.
        t1, t2: (N, 3) unit tangents, ``t1 x t2 = n`` (the frame rule of
            :func:`dexqp.geometry.surface.build_point`).
        curvatures: (N, 2) principal curvatures (kappa1 >= kappa2) [1/m].
        spacing: the resolution ``sqrt(area / N)`` [m].
        area: area of the sampled surface [m^2] (for an infinite cylinder, of the band
            that was sampled).
        seed: the seed it was drawn with.

    The arrays are read-only.
    """

    position: np.ndarray
    normal: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    curvatures: np.ndarray
    spacing: float
    area: float
    seed: int

    def __post_init__(self):
        n = None
        for name in ARRAY_NAMES:
            a = np.array(getattr(self, name), dtype=float)
            width = 2 if name == "curvatures" else 3
            if a.ndim != 2 or a.shape[1] != width or (n is not None and len(a) != n):
                raise InputError("sample", f"{name} of shape (N, {width})", a.shape)
            if not np.all(np.isfinite(a)):
                raise InputError("sample", f"finite {name}")
            n = len(a)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        for name in ("normal", "t1", "t2"):
            _unit_rows(getattr(self, name), name)
        object.__setattr__(self, "spacing", float(self.spacing))
        object.__setattr__(self, "area", float(self.area))
        object.__setattr__(self, "seed", int(self.seed))

    @classmethod
    def from_points(cls, points, area: float, seed: int) -> SurfaceSample:
        """A sample of :class:`dexqp.geometry.surface.SurfacePoint` values (their position,
        normal, t1, t2, curvatures), with ``spacing = sqrt(area / N)``."""
        points = list(points)
        arrays = {name: np.array([getattr(q, name) for q in points]) for name in ARRAY_NAMES}
        return cls(
            **arrays, spacing=float(np.sqrt(area / len(points))), area=float(area), seed=seed
        )

    def __len__(self) -> int:
        return self.position.shape[0]

    @property
    def count(self) -> int:
        """N, the number of points."""
        return self.position.shape[0]

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays keyed by name (position, normal, t1, t2, curvatures): the layout
        :meth:`dexqp.grasp.contact.Contacts.from_arrays` reads."""
        return {name: getattr(self, name) for name in ARRAY_NAMES}
