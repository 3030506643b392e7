"""Point contact with friction: the pyramid's edges and the primitive wrenches.

Definitions (docs/definitions.md). Site i has position ``p_i`` [m], outward unit normal
``n_i`` and tangents ``t1_i, t2_i`` with ``t1 x t2 = n``. With friction
coefficient ``mu`` and a pyramid of ``k`` edges, edge j (j = 0..k-1) is

    f_ij = -n_i + mu * (cos(2 pi j / k) t1_i + sin(2 pi j / k) t2_i)       [N per N of normal force]
    w_ij = [ f_ij ; (p_i - c) x f_ij / rho ]                                  (6,)

``c`` is the centre of mass [m] and ``rho`` the torque scale [m], so that both
halves of ``w`` are in newtons.

Derivative wrench systems (paper 2.2). For a tangent displacement
``ds = (du, dv)`` of site i along ``(t1, t2)`` the surface gives the
derivatives ``dp, dn, dt1, dt2`` (each (3, 2), one column per coordinate), and

    d f_ij = -dn + mu (cos(phi_j) dt1 + sin(phi_j) dt2)
    d w_ij = [ d f_ij ; (dp x f_ij + (p_i - c) x d f_ij) / rho ]            (6, 2)

Soft-finger contact (torsional friction coefficient ``gamma`` [m], see
:mod:`dexqp.grasp.soft_contact`): each edge is taken with both signs ``s = +-1`` of the
largest moment about the normal, index ``2 j + (0|1)``,

    w_ij^s   = [ f_ij ; ((p_i - c) x f_ij + s gamma n_i) / rho ]              (6,)
    d w_ij^s = d w_ij + [ 0 ; s gamma dn / rho ]                              (6, 2)

Grasp matrix (Li & Sastry 1988): ``G = [G_1 .. G_n]``, ``G_i = [I_3 ; [p_i - c]x / rho]``
(6, 3n), with soft fingers a 4th column ``[0 ; n_i]`` per site acting on ``m_i / rho``.

Everything here is vectorised over sites: arrays carry a leading site axis, and
:class:`Contacts` holds the site arrays once, checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexqp.errors import InputError

FRAME_NAMES = ("positions", "normals", "t1", "t2")
DERIVATIVE_NAMES = ("dp", "dn", "dt1", "dt2")


def edge_angles(k: int) -> np.ndarray:
    """Angles ``phi_j = 2 pi j / k`` [rad] of the pyramid's edges, shape (k,)."""
    if int(k) != k or k < 3:
        raise InputError("cone_edges", "an integer >= 3", k)
    return 2.0 * np.pi * np.arange(int(k)) / int(k)


def pyramid_edges(normals, t1, t2, mu: float, k: int) -> np.ndarray:
    """Edges ``f_ij = -n_i + mu (cos phi_j t1_i + sin phi_j t2_i)``.

    Args:
        normals, t1, t2: (n, 3) outward unit normals and tangents.
        mu: friction coefficient (> 0).
        k: number of edges (>= 3).

    Returns:
        (n, k, 3) edges; each has unit normal component and tangential norm ``mu``.
    """
    if not np.isfinite(mu) or mu <= 0:
        raise InputError("friction", "a finite number > 0", mu)
    phi = edge_angles(k)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    a = np.asarray(t1, dtype=float).reshape(-1, 3)
    b = np.asarray(t2, dtype=float).reshape(-1, 3)
    tang = np.cos(phi)[None, :, None] * a[:, None, :] + np.sin(phi)[None, :, None] * b[:, None, :]
    return -n[:, None, :] + mu * tang


def primitive_wrenches(positions, normals, t1, t2, mu: float, k: int, center, rho: float):
    """Primitive wrenches ``w_ij = [f_ij ; (p_i - c) x f_ij / rho]``.

    Args:
        positions: (n, 3) site positions p_i [m].
        normals, t1, t2: (n, 3) frames of the sites.
        mu, k: friction coefficient and number of pyramid edges.
        center: (3,) centre of mass c [m].
        rho: torque scale [m] (> 0).

    Returns:
        (n, k, 6) wrenches [N, N] (torques divided by rho).
    """
    if not np.isfinite(rho) or rho <= 0:
        raise InputError("torque_scale", "a finite number > 0", rho)
    f = pyramid_edges(normals, t1, t2, mu, k)  # (n, k, 3)
    r = np.asarray(positions, dtype=float).reshape(-1, 3) - np.asarray(center, dtype=float)
    m = np.cross(r[:, None, :], f) / rho
    return np.concatenate([f, m], axis=-1)


def primitive_wrench_derivatives(
    positions, normals, t1, t2, dp, dn, dt1, dt2, mu: float, k: int, center, rho: float
):
    """Derivatives of ``w_ij`` with respect to the site's tangent coordinates (du, dv).

    Args:
        positions, normals, t1, t2: (n, 3) site geometry.
        dp, dn, dt1, dt2: (n, 3, 2) derivatives of p, n, t1, t2 with respect to (du, dv).
        mu, k, center, rho: as in :func:`primitive_wrenches`.

    Returns:
        (n, k, 6, 2): ``dW[i, j, :, a] = d w_ij / d s_a`` with s = (du, dv) [m].
    """
    phi = edge_angles(k)
    c, s = np.cos(phi), np.sin(phi)
    f = pyramid_edges(normals, t1, t2, mu, k)  # (n, k, 3)
    dn = np.asarray(dn, float).reshape(-1, 3, 2)
    dt1 = np.asarray(dt1, float).reshape(-1, 3, 2)
    dt2 = np.asarray(dt2, float).reshape(-1, 3, 2)
    dp = np.asarray(dp, float).reshape(-1, 3, 2)
    # df[i, j, :, a] = -dn[i, :, a] + mu (c_j dt1[i, :, a] + s_j dt2[i, :, a])
    df = -dn[:, None] + mu * (
        c[None, :, None, None] * dt1[:, None] + s[None, :, None, None] * dt2[:, None]
    )  # (n, k, 3, 2)
    r = np.asarray(positions, float).reshape(-1, 3) - np.asarray(center, float)
    # cross products along axis 2 of (n, k, 3, 2) arrays
    dpx = np.cross(np.moveaxis(dp, 1, 2)[:, None], f[:, :, None, :])  # (n, k, 2, 3)
    rdf = np.cross(r[:, None, None, :], np.moveaxis(df, 2, 3))  # (n, k, 2, 3)
    dm = np.moveaxis(dpx + rdf, 2, 3) / rho  # (n, k, 3, 2)
    return np.concatenate([df, dm], axis=2)


def check_gamma(gamma: float) -> float:
    """Validate a torsional friction coefficient ``gamma`` [m] (finite, > 0)."""
    try:
        value = float(gamma)
    except (TypeError, ValueError):
        raise InputError("torsional_friction", "a finite number > 0 [m]", gamma) from None
    if not np.isfinite(value) or value <= 0:
        raise InputError("torsional_friction", "a finite number > 0 [m]", gamma)
    return value


def torsion_signs(k: int) -> np.ndarray:
    """Signs ``s`` of the soft-finger generators, ``(+1, -1)`` per edge, shape (2k,)."""
    return np.tile(np.array([1.0, -1.0]), int(k))


def grasp_matrix(positions, center, rho: float = 1.0, soft_normals=None) -> np.ndarray:
    """Grasp matrix ``G = [G_1 .. G_n]``, ``G_i = [I_3 ; [p_i - c]x / rho]``.

    Args:
        positions: (n, 3) contact points p_i [m].
        center: (3,) reference point c [m] (the centre of mass).
        rho: torque scale [m]; ``rho = 1`` gives the unscaled matrix (torques in N m).
        soft_normals: (n, 3) outward normals for soft fingers: each site then has a 4th
            column ``[0 ; n_i]`` acting on ``m_i / rho`` (``m_i`` [N m] about ``n_i``).

    Returns:
        (6, 3n), or (6, 4n) with soft normals. With ``x_i = (f_i [N], m_i / rho [N])``
        stacked per site, ``G @ x = [sum f_i ; sum ((p_i - c) x f_i + m_i n_i) / rho]``, the
        scaled object wrench (with rho = 1: ``x_i = (f_i, m_i)``, the wrench in N, N m).
    """
    if not np.isfinite(rho) or rho <= 0:
        raise InputError("torque_scale", "a finite number > 0", rho)
    r = np.asarray(positions, dtype=float).reshape(-1, 3) - np.asarray(center, dtype=float)
    n_sites = r.shape[0]
    cross = np.zeros((n_sites, 3, 3))  # [r]x per site
    cross[:, 0, 1], cross[:, 0, 2] = -r[:, 2], r[:, 1]
    cross[:, 1, 0], cross[:, 1, 2] = r[:, 2], -r[:, 0]
    cross[:, 2, 0], cross[:, 2, 1] = -r[:, 1], r[:, 0]
    blocks = np.concatenate(
        [np.broadcast_to(np.eye(3), (n_sites, 3, 3)), cross / rho], axis=1
    )  # (n, 6, 3)
    if soft_normals is not None:
        nrm = np.asarray(soft_normals, dtype=float).reshape(-1, 3)
        if nrm.shape[0] != n_sites:
            raise InputError("normals", f"{n_sites} normals", nrm.shape)
        col = np.concatenate([np.zeros((n_sites, 3)), nrm], axis=1)[:, :, None]  # (n, 6, 1)
        blocks = np.concatenate([blocks, col], axis=2)  # (n, 6, 4)
    return np.concatenate(list(blocks), axis=1)  # (6, 3n) or (6, 4n)


def _read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (the caller's array keeps its own flags)."""
    view = a.view()
    view.setflags(write=False)
    return view


@dataclass(frozen=True, eq=False)
class Contacts:
    """The contact sites of a grasp as arrays, checked once.

    Site i has position ``positions[i]`` [m], outward unit normal ``normals[i]`` and
    unit tangents ``t1[i], t2[i]`` with ``t1 x t2 = n`` (docs/definitions.md). The
    derivative frames ``dp, dn, dt1, dt2`` (n, 3, 2) [-, 1/m] are the derivatives of
    p, n, t1, t2 with respect to the tangent coordinates ``s = (du, dv)`` [m]; they are
    optional and needed only by :meth:`wrench_derivatives`.

    The arrays are stored as read-only float views; a single site may be given as (3,)
    vectors (and (3, 2) derivatives).

    Raises:
        InputError: (key ``sites``) arrays of different shapes, no site, or a non-finite
            entry; derivative frames given only in part.
    """

    positions: np.ndarray
    normals: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    dp: np.ndarray | None = None
    dn: np.ndarray | None = None
    dt1: np.ndarray | None = None
    dt2: np.ndarray | None = None

    def __post_init__(self):
        frames = [np.asarray(getattr(self, name), dtype=float) for name in FRAME_NAMES]
        if frames[0].shape == (3,):
            frames = [a[None] if a.shape == (3,) else a for a in frames]
        shape = frames[0].shape
        if (
            len(shape) != 2
            or shape[0] == 0
            or shape[1] != 3
            or any(a.shape != shape for a in frames)
        ):
            raise InputError(
                "sites",
                "positions, normals, t1, t2 of the same shape (n, 3), n >= 1",
                tuple(a.shape for a in frames),
            )
        if not all(np.isfinite(a).all() for a in frames):
            raise InputError("sites", "finite positions, normals and tangents")
        for name, a in zip(FRAME_NAMES, frames):
            object.__setattr__(self, name, _read_only(a))
        ders = [getattr(self, name) for name in DERIVATIVE_NAMES]
        if all(a is None for a in ders):
            return
        if any(a is None for a in ders):
            missing = [nm for nm, a in zip(DERIVATIVE_NAMES, ders) if a is None]
            raise InputError("sites", "all of the derivative frames dp, dn, dt1, dt2", missing)
        ders = [np.asarray(a, dtype=float) for a in ders]
        if ders[0].shape == (3, 2):
            ders = [a[None] if a.shape == (3, 2) else a for a in ders]
        if any(a.shape != (shape[0], 3, 2) for a in ders):
            raise InputError(
                "sites",
                f"derivative frames dp, dn, dt1, dt2 of shape ({shape[0]}, 3, 2)",
                tuple(a.shape for a in ders),
            )
        if not all(np.isfinite(a).all() for a in ders):
            raise InputError("sites", "finite derivative frames dp, dn, dt1, dt2")
        for name, a in zip(DERIVATIVE_NAMES, ders):
            object.__setattr__(self, name, _read_only(a))

    # -- construction ---------------------------------------------------------------------

    @classmethod
    def from_arrays(cls, arrays) -> Contacts:
        """Contacts from arrays keyed by the field names of
        :class:`dexqp.geometry.surface.SurfacePoint`: ``position``, ``normal``, ``t1``,
        ``t2`` (n, 3) and, if present, ``dp``, ``dn``, ``dt1``, ``dt2`` (n, 3, 2) (the
        layout of :meth:`dexqp.geometry.mesh.MeshSurface.vertex_frames`)."""
        try:
            frames = [arrays[name] for name in ("position", "normal", "t1", "t2")]
        except KeyError as exc:
            raise InputError("sites", "arrays position, normal, t1, t2", exc.args[0]) from None
        ders = [arrays.get(name) for name in DERIVATIVE_NAMES]
        return cls(*frames, *ders)

    @classmethod
    def from_points(cls, points, derivatives: bool = True) -> Contacts:
        """Contacts of a sequence of :class:`dexqp.geometry.surface.SurfacePoint`, with their
        derivative frames unless ``derivatives`` is False."""
        points = list(points)
        if not points:
            raise InputError("sites", "at least one site", 0)
        # one (n, 4, 3) and one (n, 4, 3, 2) array: this runs for every evaluated state
        F = np.array([(q.position, q.normal, q.t1, q.t2) for q in points], dtype=float)
        D = None
        if derivatives:
            D = np.array([(q.dp, q.dn, q.dt1, q.dt2) for q in points], dtype=float)
        if not np.isfinite(F).all() or (D is not None and not np.isfinite(D).all()):
            raise InputError("sites", "finite positions, normals, tangents and derivatives")
        F.setflags(write=False)
        contacts = object.__new__(cls)  # the shapes hold by construction: no re-check
        for i, name in enumerate(FRAME_NAMES):
            object.__setattr__(contacts, name, F[:, i])
        for i, name in enumerate(DERIVATIVE_NAMES):
            if D is not None:
                D.setflags(write=False)
            object.__setattr__(contacts, name, None if D is None else D[:, i])
        return contacts

    # -- properties -----------------------------------------------------------------------

    def __len__(self) -> int:
        return self.positions.shape[0]

    @property
    def n(self) -> int:
        """Number of sites."""
        return self.positions.shape[0]

    @property
    def has_derivatives(self) -> bool:
        """True iff the derivative frames dp, dn, dt1, dt2 are present."""
        return self.dp is not None

    @property
    def frames(self) -> np.ndarray:
        """(n, 3, 3) contact frames, columns ``(-n_i, t1_i, t2_i)``: a force in contact
        coordinates ``(f_n, a, b)`` (pressing normal force first) is ``frames[i] @ y``."""
        return np.stack([-self.normals, self.t1, self.t2], axis=2)

    def orthonormality_error(self) -> float:
        """``max_i |F_i^T F_i - I|`` of the frames (0 for orthonormal (n, t1, t2))."""
        F = self.frames
        return float(np.abs(np.einsum("nki,nkj->nij", F, F) - np.eye(3)).max())

    # -- what is computed from the sites --------------------------------------------------

    def edges(self, mu: float, k: int) -> np.ndarray:
        """(n, k, 3) pyramid edges ``f_ij`` (:func:`pyramid_edges`)."""
        return pyramid_edges(self.normals, self.t1, self.t2, mu, k)

    def wrenches(self, mu: float, k: int, center, rho: float, gamma: float | None = None):
        """Primitive wrenches: (n, k, 6) ``w_ij`` (:func:`primitive_wrenches`) for hard
        contacts (``gamma`` None), or (n, 2k, 6) soft-finger ``w_ij^s`` (module docstring)
        with the torsional friction coefficient ``gamma`` [m] (> 0)."""
        W = primitive_wrenches(self.positions, self.normals, self.t1, self.t2, mu, k, center, rho)
        if gamma is None:
            return W
        gamma = check_gamma(gamma)
        W = np.repeat(W, 2, axis=1)
        s = torsion_signs(k)
        W[:, :, 3:] += (gamma / rho) * s[None, :, None] * self.normals[:, None, :]
        return W

    def wrench_derivatives(
        self, mu: float, k: int, center, rho: float, gamma: float | None = None
    ) -> np.ndarray:
        """Derivatives of :meth:`wrenches` with respect to each site's (du, dv):
        (n, k or 2k, 6, 2) (:func:`primitive_wrench_derivatives`, plus ``s gamma dn / rho``
        in the moment rows of soft fingers). Needs the derivative frames."""
        if not self.has_derivatives:
            raise InputError(
                "sites", "the derivative frames dp, dn, dt1, dt2 (Contacts.from_points)"
            )
        dW = primitive_wrench_derivatives(
            self.positions,
            self.normals,
            self.t1,
            self.t2,
            self.dp,
            self.dn,
            self.dt1,
            self.dt2,
            mu,
            k,
            center,
            rho,
        )
        if gamma is None:
            return dW
        gamma = check_gamma(gamma)
        dW = np.repeat(dW, 2, axis=1)
        s = torsion_signs(k)
        dW[:, :, 3:, :] += (gamma / rho) * s[None, :, None, None] * self.dn[:, None]
        return dW

    def grasp_matrix(self, center, rho: float = 1.0, soft: bool = False) -> np.ndarray:
        """:func:`grasp_matrix` of the sites: (6, 3n), or (6, 4n) with ``soft`` (a column
        ``[0 ; n_i]`` per site for the moment about the normal)."""
        return grasp_matrix(self.positions, center, rho, self.normals if soft else None)


def wrenches_at(
    points, mu: float, k: int, center, rho: float, derivatives: bool = True, gamma: float = 0.0
):
    """Primitive wrenches and, if asked, their derivatives at sites.

    With ``gamma > 0`` (soft-finger contact, torsional friction coefficient [m]) the
    2k soft-finger wrenches ``[f_ij ; ((p_i - c) x f_ij + s gamma n_i) / rho]``
    (s = +-1, index 2j + (0|1)), whose derivatives add ``s gamma dn / rho`` to the moment
    rows (:meth:`Contacts.wrenches`, :meth:`Contacts.wrench_derivatives`).

    Args:
        points: sequence of :class:`dexqp.geometry.surface.SurfacePoint`.

    Returns:
        W (n, k or 2k, 6) and dW (n, k or 2k, 6, 2) or None.
    """
    contacts = Contacts.from_points(points, derivatives)
    g = gamma or None
    W = contacts.wrenches(mu, k, center, rho, g)
    dW = contacts.wrench_derivatives(mu, k, center, rho, g) if derivatives else None
    return W, dW
