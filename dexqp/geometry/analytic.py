"""Analytic surfaces: sphere, ellipsoid, infinite cylinder and finite capped cylinder.

The smooth ones are quadrics ``F(x) = (x - x0)^T M (x - x0) - 1 = 0`` with
``M = R diag(a) R^T`` (``a_i = 1 / r_i^2``; ``a_3 = 0`` for the infinite
cylinder, whose axis is R's third column). With ``g = grad F = 2 M (x - x0)``
and ``H = 2 M``:

    n = g / |g|,   K = P H P / |g|,   P = I - n n^T           (dn = K dp)
    dK(v) = (dP H P + P H dP) / |g| - K (n^T H v) / |g|,   dP = -(dn n^T + n dn^T),  dn = K v

Retractions are exact: along great circles on the sphere, along the unrolled
surface (helices) on the cylinders, and by closest-point projection of
``p + du t1 + dv t2`` on the ellipsoid. The capped cylinder's rims are creases:
a site that reaches a rim continues on the neighbouring piece along the
unfolded straight line, so migration crosses between the side and the caps.
"""

from __future__ import annotations

import numpy as np

from dexqp import limits as L
from dexqp.errors import InputError
from dexqp.geometry.sampling import SurfaceSample, check_count, kronecker_sequence
from dexqp.geometry.surface import Surface, SurfacePoint, build_point


def _positive(name: str, value) -> float:
    """A length of the surface [m], within :data:`dexqp.limits.LENGTH`."""
    return L.LENGTH.check(name, value)


def _vec3(name: str, value, limit: L.Limit = L.COORDINATE) -> np.ndarray:
    """A point [m] (or, with ``limit`` DIRECTION, an axis) as a (3,) array."""
    if isinstance(value, np.ndarray):
        value = value.reshape(-1) if value.size == 3 else value
    return np.array(limit.vector(name, value, 3))


def _axis_frame(axis) -> np.ndarray:
    """Rotation R whose third column is the unit ``axis`` (first column deterministic)."""
    z = np.asarray(axis, dtype=float)
    nz = np.linalg.norm(z)
    if not np.isfinite(nz) or nz == 0:
        raise InputError("axis", "a nonzero 3-vector", axis)
    z = z / nz
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = helper - (helper @ z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


class _Quadric(Surface):
    """Shared local geometry of quadric surfaces (see module docstring)."""

    center: np.ndarray
    M: np.ndarray

    def _geometry(self, p: np.ndarray):
        """n, K and a callable for DK at a surface point p (module docstring)."""
        H = 2.0 * self.M
        g = H @ (p - self.center)
        gn = np.linalg.norm(g)
        n = g / gn
        P = np.eye(3) - np.outer(n, n)
        K = P @ H @ P / gn

        def dK():
            DK = np.empty((3, 3, 3))
            for a in range(3):
                v = P[:, a]  # tangent part of e_a; DK acts on tangent vectors only
                dn = K @ v
                dP = -(np.outer(dn, n) + np.outer(n, dn))
                DK[:, :, a] = (dP @ H @ P + P @ H @ dP) / gn - K * (n @ H @ v) / gn
            return DK

        return n, K, dK

    def locate(self, point) -> SurfacePoint:
        p = self.project(np.asarray(point, dtype=float)[None])[0]
        n, K, DK = self._geometry(p)
        return build_point(p, n, K, np.eye(3), K, DK, self.length_scale)

    def _sample_of(self, positions: np.ndarray, area: float, seed: int) -> SurfaceSample:
        """The sample of surface points ``positions`` (N, 3) with :meth:`locate`'s frames:
        n and K of :meth:`_geometry` vectorised over the points, framed by
        :func:`~dexqp.geometry.sampling.tangent_frames` (build_point's rule, vectorised)."""
        n, K = self._normals_and_curvatures(positions)
        return SurfaceSample.from_geometry(positions, n, K, self.length_scale, area, seed)

    def _unit_gradients(self, positions: np.ndarray):
        """``(H, n, |g|)`` at surface points (N, 3): the Hessian ``H = 2 M`` of the quadric,
        the unit gradients ``n = g / |g|`` (N, 3) with ``g = H (p - center)``, and ``|g|``
        (N,) [1/m]."""
        H = 2.0 * self.M
        g = (positions - self.center) @ H  # H symmetric
        gn = np.linalg.norm(g, axis=1)
        return H, g / gn[:, None], gn

    def _normals(self, positions: np.ndarray) -> np.ndarray:
        """:meth:`_normals_and_curvatures`' n (N, 3) alone (the same numbers)."""
        return self._unit_gradients(positions)[1]

    def _normals_and_curvatures(self, positions: np.ndarray):
        """:meth:`_geometry`'s n (N, 3) and K (N, 3, 3) [1/m] at surface points (N, 3)."""
        H, n, gn = self._unit_gradients(positions)
        P = np.eye(3) - n[:, :, None] * n[:, None, :]
        return n, P @ H @ P / gn[:, None, None]


class Sphere(_Quadric):
    """Sphere of radius ``radius`` [m] about ``center`` [m]."""

    kind = "sphere"

    def __init__(self, radius: float, center=(0.0, 0.0, 0.0)):
        self.radius = _positive("radius", radius)
        self.center = _vec3("center", center)
        self.M = np.eye(3) / self.radius**2

    @property
    def length_scale(self) -> float:
        return self.radius

    def project(self, points) -> np.ndarray:
        x = np.atleast_2d(np.asarray(points, dtype=float)) - self.center
        r = np.linalg.norm(x, axis=1, keepdims=True)
        safe = np.where(r > 0, x, np.array([0.0, 0.0, 1.0]))
        return self.center + self.radius * safe / np.linalg.norm(safe, axis=1, keepdims=True)

    def move(self, site: SurfacePoint, ds) -> SurfacePoint:
        """Geodesic: rotate about ``n x d`` by the angle ``|ds| / R`` [rad]."""
        d = ds[0] * site.t1 + ds[1] * site.t2
        L = np.linalg.norm(d)
        if L == 0:
            return site
        ang = L / self.radius
        n = site.normal
        new = self.center + self.radius * (np.cos(ang) * n + np.sin(ang) * d / L)
        return self.locate(new)

    def default_center_of_mass(self):
        return self.center.copy()

    def default_torque_scale(self, center) -> float:
        return float(self.radius + np.linalg.norm(np.asarray(center) - self.center))

    def sample(self, count: int, seed: int = 0) -> SurfaceSample:
        """Area-uniform by Archimedes' theorem: ``z = R (2 u - 1)`` is uniform on [-R, R] and
        the azimuth ``2 pi v`` uniform, (u, v) from :func:`kronecker_sequence`; area 4 pi R^2."""
        u = kronecker_sequence(check_count(count), 2, seed)
        z = 2.0 * u[:, 0] - 1.0
        ring = np.sqrt(np.maximum(0.0, 1.0 - z * z))
        phi = 2.0 * np.pi * u[:, 1]
        unit = np.stack([ring * np.cos(phi), ring * np.sin(phi), z], axis=1)
        return self._sample_of(self.center + self.radius * unit, 4.0 * np.pi * self.radius**2, seed)

    def describe(self) -> dict:
        return {"kind": self.kind, "radius": self.radius, "center": self.center.tolist()}


class Ellipsoid(_Quadric):
    """Ellipsoid with semi-axes ``radii`` [m] along the columns of ``rotation``, at ``center``."""

    kind = "ellipsoid"

    def __init__(self, radii, center=(0.0, 0.0, 0.0), rotation=None):
        self.radii = _vec3("radii", radii, L.LENGTH)
        self.center = _vec3("center", center)
        try:
            R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        except (TypeError, ValueError):
            R = np.zeros(0)
        if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-9):
            raise InputError("rotation", "a 3 x 3 rotation matrix", rotation)
        self.R = R
        self.M = R @ np.diag(1.0 / self.radii**2) @ R.T

    @property
    def length_scale(self) -> float:
        return float(self.radii.max())

    def _project_local(self, y: np.ndarray) -> np.ndarray:
        """Closest point on ``sum (x_i / r_i)^2 = 1`` to y (local axes), by the Lagrange multiplier.

        x_i = r_i^2 y_i / (r_i^2 + t); t solves f(t) = sum (r_i y_i / (r_i^2 + t))^2 - 1 = 0,
        on the bracket (-r_min^2, inf) where f decreases; bisection safeguarded Newton.
        """
        r2 = self.radii**2
        if np.all(np.abs(y) < 1e-15 * self.radii.max()):
            x = np.zeros(3)
            x[np.argmin(self.radii)] = self.radii.min()
            return x
        i_min = int(np.argmin(r2))
        f = lambda t: np.sum((self.radii * y / (r2 + t)) ** 2) - 1.0  # noqa: E731
        lo = -r2[i_min]
        if abs(y[i_min]) < 1e-12 * self.radii.max() and f(lo + 1e-300 + abs(lo) * 1e-15) <= 0:
            # degenerate interior case: the closest point leaves the plane y_min = 0
            x = np.where(np.arange(3) == i_min, 0.0, r2 * y / (r2 - r2[i_min] + 1e-300))
            rest = 1.0 - np.sum((x / self.radii) ** 2)
            x[i_min] = self.radii[i_min] * np.sqrt(max(rest, 0.0))
            return x
        hi = max(np.linalg.norm(y) * self.radii.max(), 1e-12)
        while f(hi) > 0:
            hi *= 2.0
        t = 0.0 if f(0.0) * f(hi) <= 0 and f(0.0) >= 0 else 0.5 * (lo + hi)
        for _ in range(200):
            ft = f(t)
            if abs(ft) < 1e-15 or hi - lo <= 1e-16 * max(r2.max(), abs(t)):
                break
            if ft > 0:
                lo = t
            else:
                hi = t
            dft = -2.0 * np.sum((self.radii * y) ** 2 / (r2 + t) ** 3)
            tn = t - ft / dft if dft != 0 else 0.5 * (lo + hi)
            t = tn if lo < tn < hi else 0.5 * (lo + hi)
        x = r2 * y / (r2 + t)
        # polish onto the surface exactly (radial rescale changes the point by O(1e-16))
        return x / np.sqrt(np.sum((x / self.radii) ** 2))

    def project(self, points) -> np.ndarray:
        x = np.atleast_2d(np.asarray(points, dtype=float))
        local = (x - self.center) @ self.R
        out = np.array([self._project_local(y) for y in local])
        return self.center + out @ self.R.T

    def move(self, site: SurfacePoint, ds) -> SurfacePoint:
        if ds[0] == 0 and ds[1] == 0:
            return site
        return self.locate(site.position + ds[0] * site.t1 + ds[1] * site.t2)

    def default_center_of_mass(self):
        return self.center.copy()

    def default_torque_scale(self, center) -> float:
        c = np.asarray(center, dtype=float)
        if np.allclose(c, self.center):
            return float(self.radii.max())
        # farthest point: maximise |x - c| on the surface by dense sampling refined by projection
        u = np.random.default_rng(0).normal(size=(4000, 3))
        pts = self.project(self.center + u)
        return float(np.max(np.linalg.norm(pts - c, axis=1)))

    #: Gauss-Legendre nodes in z and trapezoid nodes in the azimuth of :meth:`area`
    AREA_NODES = (96, 192)

    def _area_ratio(self, unit: np.ndarray) -> np.ndarray:
        """Area element of ``x = diag(r) u`` from the unit sphere, ``dA_x / dA_u = r1 r2 r3
        |u / r|`` (the cofactor rule ``|det D| |D^-T n|`` with n = u), for unit rows u."""
        return np.prod(self.radii) * np.linalg.norm(unit / self.radii, axis=1)

    def area(self) -> float:
        """Surface area [m^2], ``integral over the unit sphere of the area ratio``: Gauss-Legendre
        in z, trapezoid in the azimuth (spectrally accurate: the integrand is smooth and
        periodic); exact to rounding for a sphere, 1e-12 relative for axis ratios up to 10."""
        nz, nphi = self.AREA_NODES
        z, wz = np.polynomial.legendre.leggauss(nz)
        phi = 2.0 * np.pi * np.arange(nphi) / nphi
        Z, PHI = np.meshgrid(z, phi, indexing="ij")
        ring = np.sqrt(1.0 - Z * Z)
        unit = np.stack([ring * np.cos(PHI), ring * np.sin(PHI), Z], axis=-1).reshape(-1, 3)
        ratio = self._area_ratio(unit).reshape(nz, nphi)
        return float(np.sum(wz[:, None] * ratio) * 2.0 * np.pi / nphi)

    def sample(self, count: int, seed: int = 0) -> SurfaceSample:
        """Area-uniform by rejection on the area element: candidate directions u uniform on
        the unit sphere (Archimedes, from the first two coordinates of a 3-D
        :func:`kronecker_sequence`) mapped to ``x = c + R diag(r) u``, each kept when its third
        coordinate is below ``ratio(u) / max ratio`` (``max = r1 r2 r3 / r_min``; acceptance
        >= r_min / r_max). The sequence is extended until ``count`` are kept; its prefix does
        not depend on its length, so the sample is deterministic."""
        count = check_count(count)
        top = np.prod(self.radii) / self.radii.min()
        length = 2 * count
        while True:
            u = kronecker_sequence(length, 3, seed)
            z = 2.0 * u[:, 0] - 1.0
            ring = np.sqrt(np.maximum(0.0, 1.0 - z * z))
            phi = 2.0 * np.pi * u[:, 1]
            unit = np.stack([ring * np.cos(phi), ring * np.sin(phi), z], axis=1)
            keep = np.flatnonzero(u[:, 2] * top < self._area_ratio(unit))
            if len(keep) >= count:
                break
            length *= 2
        local = unit[keep[:count]] * self.radii
        return self._sample_of(self.center + local @ self.R.T, self.area(), seed)

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "radii": self.radii.tolist(),
            "center": self.center.tolist(),
            "rotation": self.R.tolist(),
        }


class InfiniteCylinder(_Quadric):
    """Infinite circular cylinder of radius ``radius`` [m] about the line ``center + t axis``."""

    kind = "infinite_cylinder"

    def __init__(self, radius: float, center=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)):
        self.radius = _positive("radius", radius)
        self.center = _vec3("center", center)
        self.R = _axis_frame(_vec3("axis", axis, L.DIRECTION))
        self.axis = self.R[:, 2]
        self.M = (np.eye(3) - np.outer(self.axis, self.axis)) / self.radius**2

    @property
    def length_scale(self) -> float:
        return self.radius

    @property
    def watertight(self) -> bool:
        return False

    def _split(self, x):
        rel = x - self.center
        along = rel @ self.axis
        radial = rel - np.outer(along, self.axis)
        return along, radial

    def project(self, points) -> np.ndarray:
        x = np.atleast_2d(np.asarray(points, dtype=float))
        along, radial = self._split(x)
        rn = np.linalg.norm(radial, axis=1, keepdims=True)
        safe = np.where(rn > 0, radial, self.R[:, 0])
        safe = safe / np.linalg.norm(safe, axis=1, keepdims=True)
        return self.center + np.outer(along, self.axis) + self.radius * safe

    def move(self, site: SurfacePoint, ds) -> SurfacePoint:
        """Exact (unrolled plane): ``d theta = (d . e_theta) / R``, ``dz = d . axis``."""
        d = ds[0] * site.t1 + ds[1] * site.t2
        n = site.normal
        e_theta = np.cross(self.axis, n)
        ang = (d @ e_theta) / self.radius
        dz = d @ self.axis
        radial = np.cos(ang) * n + np.sin(ang) * e_theta
        along = (site.position - self.center) @ self.axis + dz
        return self.locate(self.center + along * self.axis + self.radius * radial)

    def default_center_of_mass(self):
        return self.center.copy()

    def default_torque_scale(self, center) -> float:
        """docs/definitions.md: the radius (the largest distance is unbounded)."""
        return self.radius

    def sample(self, count: int, seed: int = 0) -> SurfaceSample:
        """Area-uniform on the band ``|(x - center) . axis| <= L`` with ``L = length_scale``
        (the radius): the surface is infinite, so the band of axial half-length one length
        scale about the centre stands for it; area ``4 pi R L``. Axial position
        ``L (2 u - 1)`` and azimuth ``2 pi v`` uniform, (u, v) from :func:`kronecker_sequence`."""
        u = kronecker_sequence(check_count(count), 2, seed)
        half = self.length_scale
        phi = 2.0 * np.pi * u[:, 1]
        local = np.stack(
            [
                self.radius * np.cos(phi),
                self.radius * np.sin(phi),
                half * (2.0 * u[:, 0] - 1.0),
            ],
            axis=1,
        )
        area = 2.0 * np.pi * self.radius * 2.0 * half
        return self._sample_of(self.center + local @ self.R.T, area, seed)

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "radius": self.radius,
            "center": self.center.tolist(),
            "axis": self.axis.tolist(),
        }


class CappedCylinder(Surface):
    """Finite circular cylinder with flat caps: radius, height [m], centred at ``center``.

    Pieces: ``"side"`` (|z| <= h/2, local z along ``axis``), ``"top"`` (z = h/2) and
    ``"bottom"`` (z = -h/2). The caps are flat (umbilic: reference-axis frame), the
    side has the infinite cylinder's geometry. A point on a rim belongs to the side.
    """

    kind = "cylinder"

    def __init__(self, radius: float, height: float, center=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)):
        self.radius = _positive("radius", radius)
        self.height = _positive("height", height)
        self.center = _vec3("center", center)
        self.R = _axis_frame(_vec3("axis", axis, L.DIRECTION))
        self.axis = self.R[:, 2]
        self._side = InfiniteCylinder(radius, center, self.axis)

    @property
    def length_scale(self) -> float:
        return max(self.radius, 0.5 * self.height)

    def _local(self, x):
        return (np.atleast_2d(x) - self.center) @ self.R

    def _world(self, y):
        return self.center + np.atleast_2d(y) @ self.R.T

    def _project_local(self, y: np.ndarray):
        """Closest point and piece for a local point y = (x, y, z)."""
        R, h2 = self.radius, 0.5 * self.height
        rxy = np.hypot(y[0], y[1])
        u = y[:2] / rxy if rxy > 0 else np.array([1.0, 0.0])
        side = np.array([R * u[0], R * u[1], np.clip(y[2], -h2, h2)])
        capxy = y[:2] if rxy <= R else R * u
        top = np.array([capxy[0], capxy[1], h2])
        bottom = np.array([capxy[0], capxy[1], -h2])
        cands = [
            (np.linalg.norm(y - side), 0, side, "side"),
            (np.linalg.norm(y - top), 1, top, "top"),
            (np.linalg.norm(y - bottom), 1, bottom, "bottom"),
        ]
        d, _, q, piece = min(cands, key=lambda c: (c[0] - 1e-15 * c[1], c[1]))
        if piece != "side" and np.hypot(q[0], q[1]) >= R * (1 - 1e-15):
            piece = "side"  # a rim point belongs to the side
        return q, piece

    def project(self, points) -> np.ndarray:
        ys = self._local(np.asarray(points, dtype=float))
        return self._world(np.array([self._project_local(y)[0] for y in ys]))

    def _cap_point(self, p: np.ndarray, piece: str) -> SurfacePoint:
        n = self.axis if piece == "top" else -self.axis
        Z = np.zeros((3, 3))
        P = np.eye(3) - np.outer(n, n)
        return build_point(p, n, Z, P, Z, None, self.length_scale, patch=piece)

    def _point(self, p: np.ndarray, piece: str) -> SurfacePoint:
        if piece == "side":
            n, K, DK = self._side._geometry(p)
            return build_point(p, n, K, np.eye(3), K, DK, self.length_scale, patch="side")
        return self._cap_point(p, piece)

    def locate(self, point) -> SurfacePoint:
        y = self._local(np.asarray(point, dtype=float))[0]
        q, piece = self._project_local(y)
        return self._point(self._world(q)[0], piece)

    def move(self, site: SurfacePoint, ds) -> SurfacePoint:
        """Walk the unfolded surface: a straight line on each piece, continued across rims."""
        d = (
            self._local(site.position + ds[0] * site.t1 + ds[1] * site.t2)[0]
            - self._local(site.position)[0]
        )
        y = self._local(site.position)[0]
        piece = (
            site.patch
            if site.patch in ("side", "top", "bottom")
            else self.locate(site.position).patch
        )
        R, h2 = self.radius, 0.5 * self.height
        for _ in range(16):
            if np.linalg.norm(d) <= 1e-300:
                break
            if piece == "side":
                th = np.arctan2(y[1], y[0])
                e_th = np.array([-np.sin(th), np.cos(th), 0.0])
                a, b = d @ e_th, d[2]  # arc length and height components
                zt = y[2] + b
                if -h2 <= zt <= h2:
                    th2 = th + a / R
                    y = np.array([R * np.cos(th2), R * np.sin(th2), zt])
                    d = np.zeros(3)
                    break
                zb = h2 if b > 0 else -h2
                lam = (zb - y[2]) / b
                th2 = th + lam * a / R
                y = np.array([R * np.cos(th2), R * np.sin(th2), zb])
                a, b = (1 - lam) * a, (1 - lam) * abs(b)
                e_th = np.array([-np.sin(th2), np.cos(th2), 0.0])
                inward = -np.array([np.cos(th2), np.sin(th2), 0.0])
                d = a * e_th + b * inward
                piece = "top" if zb > 0 else "bottom"
            else:
                zc = h2 if piece == "top" else -h2
                xy = y[:2] + d[:2]
                if np.hypot(*xy) <= R:
                    y = np.array([xy[0], xy[1], zc])
                    d = np.zeros(3)
                    break
                # exit through the rim: |y + t d| = R with t in (0, 1]
                A = d[:2] @ d[:2]
                B = 2 * y[:2] @ d[:2]
                C = y[:2] @ y[:2] - R**2
                t = (-B + np.sqrt(max(B * B - 4 * A * C, 0.0))) / (2 * A)
                t = min(max(t, 0.0), 1.0)
                q = y[:2] + t * d[:2]
                q = R * q / np.linalg.norm(q)
                rem = (1 - t) * d[:2]
                outward = np.array([q[0], q[1]]) / R
                e_th = np.array([-outward[1], outward[0]])
                a, b = rem @ e_th, rem @ outward  # b > 0: going over the rim
                y = np.array([q[0], q[1], zc])
                down = -1.0 if piece == "top" else 1.0
                d = np.array([a * e_th[0], a * e_th[1], down * b])
                piece = "side"
        return self._point(self._world(y)[0], piece)

    def default_center_of_mass(self):
        return self.center.copy()

    def default_torque_scale(self, center) -> float:
        """Distance to the farthest rim point [m] (docs/definitions.md: 'to a rim')."""
        c = self._local(np.asarray(center, dtype=float))[0]
        h2 = 0.5 * self.height
        rxy = np.hypot(c[0], c[1])
        return float(max(np.hypot(self.radius + rxy, h2 + abs(c[2])), 0.0))

    def area(self) -> float:
        """Surface area [m^2]: side ``2 pi R h`` plus two caps ``pi R^2``."""
        return 2.0 * np.pi * self.radius * (self.height + self.radius)

    def sample(self, count: int, seed: int = 0) -> SurfaceSample:
        """Area-uniform through one measure-preserving map of the unit square: ``s = u A``
        (A the area) walks the side (``s < 2 pi R h``: height ``s / (2 pi R) - h/2``), then
        the top and the bottom cap (radius ``R sqrt(s' / (pi R^2))`` for the remainder s' on
        the cap), the azimuth is ``2 pi v``; (u, v) from :func:`kronecker_sequence`. The
        fraction on the caps is ``2 pi R^2 / A`` to within 1 / count. Frames are
        :meth:`locate`'s (a point on a rim belongs to the side; the flat caps have no
        curvature derivative, so their frame is the reference one)."""
        u = kronecker_sequence(check_count(count), 2, seed)
        R, h = self.radius, self.height
        side, cap = 2.0 * np.pi * R * h, np.pi * R**2
        s = u[:, 0] * (side + 2.0 * cap)
        phi = 2.0 * np.pi * u[:, 1]
        on_side = s < side
        on_top = ~on_side & (s < side + cap)
        rest = np.where(on_top, s - side, s - side - cap)
        r = np.where(on_side, R, R * np.sqrt(np.clip(rest / cap, 0.0, 1.0)))
        z = np.where(on_side, s / (2.0 * np.pi * R) - 0.5 * h, np.where(on_top, 0.5, -0.5) * h)
        local = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
        on_side |= r >= R * (1 - 1e-15)  # a rim point belongs to the side (locate's rule)
        pos = self._world(local)
        n_side, K_side = self._side._normals_and_curvatures(pos)
        n_cap = np.where(z[:, None] > 0, self.axis, -self.axis)
        n = np.where(on_side[:, None], n_side, n_cap)
        K = np.where(on_side[:, None, None], K_side, 0.0)
        return SurfaceSample.from_geometry(
            pos, n, K, self.length_scale, self.area(), seed, principal=on_side
        )

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "radius": self.radius,
            "height": self.height,
            "center": self.center.tolist(),
            "axis": self.axis.tolist(),
        }


#: the analytic surfaces by their ``kind`` (the ``object`` block of a result JSON)
ANALYTIC_KINDS = {cls.kind: cls for cls in (Sphere, Ellipsoid, InfiniteCylinder, CappedCylinder)}


def from_description(description: dict) -> Surface:
    """The analytic surface of a :meth:`Surface.describe` dict (``kind`` and the
    constructor's arguments), checked like any constructor call."""
    if not isinstance(description, dict):
        raise InputError("object", "a table {kind, ...}", description)
    kind = description.get("kind")
    if not isinstance(kind, str) or kind not in ANALYTIC_KINDS:
        raise InputError("object.kind", f"one of {sorted(ANALYTIC_KINDS)}", kind)
    args = {k: v for k, v in description.items() if k != "kind"}
    try:
        return ANALYTIC_KINDS[kind](**args)
    except TypeError:  # a missing or an unknown argument
        raise InputError("object", f"the arguments of a {kind}", sorted(args)) from None
