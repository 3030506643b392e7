"""Surfaces: the local geometry a site needs, and the interface every surface implements.

A site's local geometry (docs/definitions.md) is its position ``p`` [m], outward unit
normal ``n``, tangents ``(t1, t2)`` with ``t1 x t2 = n``, the principal
curvatures and the derivatives of all of these with respect to the tangent
coordinates ``s = (du, dv)`` [m] of a displacement ``dp = du t1 + dv t2``.

Curvature convention. ``K`` is the 3 x 3 curvature tensor of the tangent plane
with ``dn = K dp`` for tangent ``dp`` (``K = P K P``, ``P = I - n n^T``). The
shape operator of docs/definitions.md, ``dn = -S ds``, is therefore ``S = -[t1 t2]^T K
[t1 t2]``. The principal curvatures ``kappa1 >= kappa2`` are the eigenvalues of
``K`` in the tangent plane: positive where the surface bends away from its
outward normal (a sphere of radius R has ``kappa = 1/R``).

Tangent frame. Where the principal curvatures are distinct (``kappa1 -
kappa2 > umbilic_tol * max(|kappa1|, |kappa2|, 1/L)`` with L the surface's
length scale), ``t1`` is the principal direction of ``kappa1`` (for a
cylinder: around the axis), its sign such that ``t1 . P a > 0`` for the
reference axis ``a`` below (where ``t1`` is perpendicular to it, as around a
cylinder about ``a``, ``t1`` points along ``a x n``). Elsewhere
(umbilic points: spheres, planes) ``t1`` is the projection of a fixed
reference axis onto the tangent plane, ``t1 = P a / |P a|``, with ``a = e_z``,
or ``e_x`` within ``asin(0.05)`` of the poles where ``P e_z`` vanishes. The
frame's rotation about ``n`` under a displacement (its twist ``tau``) is part
of the derivative: ``dt1 = -(t1 . dn) n + tau t2``, ``dt2 = -(t2 . dn) n - tau t1``
with, for the principal field, ``tau = t2^T dK t1 / (kappa1 - kappa2)`` (the
derivative of an eigenvector of a symmetric matrix), and for the reference
field ``tau = -(a . n)(t2 . dn) / |P a|``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

REFERENCE_AXES = (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
POLE_TOL = 0.05  # |P a| below which the second reference axis is used
UMBILIC_TOL = 0.05  # relative separation of principal curvatures below which a point is umbilic
SIGN_TOL = 1e-9  # |t1 . e1| below which the sign of t1 is set by e2


@dataclass(frozen=True)
class SurfacePoint:
    """Local geometry of a surface at a point; all vectors in the object frame.

    Attributes:
        position: (3,) p [m].
        normal: (3,) outward unit normal n.
        t1, t2: (3,) unit tangents, ``t1 x t2 = n``.
        curvatures: (2,) principal curvatures (kappa1, kappa2) [1/m], kappa1 >= kappa2.
        dp, dn, dt1, dt2: (3, 2) derivatives of p, n, t1, t2 with respect to s = (du, dv).
        patch: surface-specific locator (face and barycentric coordinates of a mesh,
            the piece of a capped cylinder); opaque to callers.
    """

    position: np.ndarray
    normal: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    curvatures: np.ndarray
    dp: np.ndarray
    dn: np.ndarray
    dt1: np.ndarray
    dt2: np.ndarray
    patch: object = field(default=None, compare=False)

    @property
    def tangents(self) -> np.ndarray:
        """(2, 3) rows t1, t2."""
        return np.stack([self.t1, self.t2])

    @property
    def shape_operator(self) -> np.ndarray:
        """(2, 2) shape operator S (docs/definitions.md) in the (t1, t2) basis: ``dn = -S ds``,
        ``S_ab = -t_a . dn_b``."""
        return -self.tangents @ self.dn


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(v @ v)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross is several times slower on single vectors)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def build_point(
    position,
    normal,
    K,
    Dp,
    Dn,
    DK,
    length_scale: float,
    patch=None,
    umbilic_tol: float = UMBILIC_TOL,
) -> SurfacePoint:
    """Assemble a :class:`SurfacePoint` from ambient first- and second-order data.

    Args:
        position: (3,) p [m] on the surface.
        normal: (3,) outward unit normal n.
        K: (3, 3) symmetric tangent curvature tensor, ``dn = K dp`` [1/m].
        Dp: (3, 3) linear map from a tangent displacement to the actual motion of
            the point (identity for analytic surfaces, the face-plane projector on a mesh).
        Dn: (3, 3) linear map from a tangent displacement to dn [1/m].
        DK: (3, 3, 3) derivative of K: ``dK(v) = DK @ v`` for a tangent v [1/m^2], or a
            callable returning it (evaluated only where the frame is principal)
            (may be None where the frame is not principal-curvature driven).
        length_scale: L [m], the scale used to decide whether a point is umbilic.

    The principal directions are those of the 2 x 2 matrix ``[a b; b c] = E^T K E``
    in a reference tangent basis E = (e1, e2): ``kappa = (a + c)/2 +- sqrt(((a - c)/2)^2
    + b^2)``, the larger one's direction at the angle ``atan2(2 b, a - c) / 2`` from e1.
    """
    n = _unit(np.asarray(normal, dtype=float))
    K = np.asarray(K, dtype=float)
    # a tangent basis from the reference axis: e1 = P a / |P a|, e2 = n x e1
    a_ref = REFERENCE_AXES[0]
    pa = a_ref - n[2] * n
    npa = np.sqrt(pa @ pa)
    if npa < POLE_TOL:
        a_ref = REFERENCE_AXES[1]
        pa = a_ref - n[0] * n
        npa = np.sqrt(pa @ pa)
    e1 = pa / npa
    e2 = _cross(n, e1)
    # K restricted to the tangent plane (P K P symmetrised, seen through e1, e2)
    Ke1, Ke2 = K @ e1, K @ e2
    a, c = e1 @ Ke1, e2 @ Ke2
    b = 0.5 * (e1 @ Ke2 + e2 @ Ke1)
    mean, half = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
    kappa1, kappa2 = mean + half, mean - half
    scale = max(abs(kappa1), abs(kappa2), 1.0 / length_scale)
    principal = DK is not None and (kappa1 - kappa2) > umbilic_tol * scale
    if principal:
        ang = 0.5 * np.arctan2(2.0 * b, a - c)
        c1, s1 = np.cos(ang), np.sin(ang)  # t1 = c1 e1 + s1 e2
        # sign: t1 . e1 > 0; where t1 is perpendicular to e1 (a cylinder about the
        # reference axis), t1 points along e1 x n, i.e. around the axis
        if c1 < -SIGN_TOL or (abs(c1) <= SIGN_TOL and s1 > 0):
            c1, s1 = -c1, -s1
        t1 = c1 * e1 + s1 * e2
    else:
        t1 = e1
    t2 = _cross(n, t1)
    T = np.stack([t1, t2], axis=1)  # (3, 2)
    dp = np.asarray(Dp, dtype=float) @ T
    dn = np.asarray(Dn, dtype=float) @ T  # (3, 2)
    if principal:
        DK = np.asarray(DK() if callable(DK) else DK, dtype=float)
        dK = DK @ T  # (3, 3, 2): dK along t1, t2
        tau = np.einsum("i,ija,j->a", t2, dK, t1) / (kappa1 - kappa2)
    else:
        tau = -(a_ref @ n) * (t2 @ dn) / npa
    dt1 = -np.outer(n, t1 @ dn) + np.outer(t2, tau)
    dt2 = -np.outer(n, t2 @ dn) - np.outer(t1, tau)
    return SurfacePoint(
        position=np.asarray(position, dtype=float),
        normal=n,
        t1=t1,
        t2=t2,
        curvatures=np.array([kappa1, kappa2]),
        dp=dp,
        dn=dn,
        dt1=dt1,
        dt2=dt2,
        patch=patch,
    )


class Surface(ABC):
    """A closed (or open) surface in the object frame on which sites live and migrate.

    Subclasses implement closest-point projection, local geometry and the
    retraction that moves a site along the surface.
    """

    #: short name used in task files and outputs
    kind: str = "surface"

    @abstractmethod
    def project(self, points) -> np.ndarray:
        """Closest points on the surface, (m, 3) [m], for points (m, 3) [m]."""

    def distance(self, points) -> np.ndarray:
        """Unsigned distance [m] of points (m, 3) to the surface, (m,)."""
        x = np.atleast_2d(np.asarray(points, dtype=float))
        return np.linalg.norm(self.project(x) - x, axis=1)

    @abstractmethod
    def locate(self, point) -> SurfacePoint:
        """Local geometry at the surface point closest to ``point`` (3,)."""

    def locate_points(self, points) -> list[SurfacePoint]:
        """:meth:`locate` of each of points (m, 3), in order (a surface may answer them
        in one batch; the answers are each point's own)."""
        return [self.locate(x) for x in np.asarray(points, dtype=float).reshape(-1, 3)]

    @abstractmethod
    def move(self, site: SurfacePoint, ds) -> SurfacePoint:
        """Retraction: the site moved by the tangent displacement ``ds = (du, dv)`` [m].

        Its derivative at ``ds = 0`` is ``site.dp``; the result lies on the surface.
        """

    @property
    @abstractmethod
    def length_scale(self) -> float:
        """A characteristic size [m] (used for tolerances)."""

    @property
    def watertight(self) -> bool:
        """Whether the surface bounds a solid (so a centre of mass is defined)."""
        return True

    @abstractmethod
    def default_center_of_mass(self) -> np.ndarray | None:
        """Centre of mass of the enclosed solid of uniform density, or None if undefined."""

    @abstractmethod
    def default_torque_scale(self, center) -> float:
        """The default rho [m] (docs/definitions.md): the largest distance from ``center`` to
        the surface."""

    def describe(self) -> dict:
        """Parameters as a JSON-ready dict (kind first)."""
        return {"kind": self.kind}

    def sample(self, count: int, seed: int = 0):
        """An area-uniform :class:`dexqp.geometry.sampling.SurfaceSample` of ``count`` points.

        Deterministic for (surface, count, seed); each point's frame is the one
        :meth:`locate` gives there. Every surface of the package implements it (see
        :mod:`dexqp.geometry.sampling`); a surface that cannot be sampled raises
        NotImplementedError.
        """
        raise NotImplementedError(f"{type(self).__name__} cannot be sampled")
