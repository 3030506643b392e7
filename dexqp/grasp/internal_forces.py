"""Internal (squeeze) forces of a grasp: contact forces with zero net wrench, as far inside
the friction cones as they can be.

Site i has position ``p_i`` [m] and outward unit normal ``n_i``; the force it applies to the
object is, in the site frame (``t1_i, t2_i`` tangents, ``t1 x t2 = n``),

    f_i = -f_n,i n_i + a_i t1_i + b_i t2_i           [N]

Its friction reserve is the tangential force [N] it can still take before it slips,

    r_i = mu f_n,i - sqrt(a_i^2 + b_i^2)                                (cone = "soc")
    r_i = min_j (mu cos(pi/k) f_n,i - (a_i cos th_j + b_i sin th_j))   (cone = "pyramid")

with ``th_j = 2 pi j / k + pi / k`` the outward normals of the k facets of the contact
model's pyramid (edges at ``2 pi j / k``, :func:`dexqp.grasp.contact.pyramid_edges`; the
facets lie ``mu cos(pi/k)`` from the axis per newton of normal force). Its friction
utilisation is ``u_i = 1 - r_i / (mu f_n,i)`` (``mu cos(pi/k)`` for the pyramid): 0 for a
purely normal push, 1 on the cone.

The internal forces solve one second-order cone program (Clarabel, the interior-point
solver of :mod:`dexqp.grasp.forces`):

    maximise   r + REGULARISATION * mean_i r_i
    subject to G f = 0  (sum f_i = 0, sum (p_i - c) x f_i = 0),
               r_i >= r,   0 <= f_n,i <= 1      (i active)

then are scaled by ``grip / max_i f_n,i`` so that the largest normal force is the grip
force. That is: the squeeze whose weakest contact has the largest friction reserve for a
given largest normal force. The small second term (weight 1e-3) picks, among the squeezes
of (nearly) the best smallest reserve, the one with more reserve everywhere, so that the
answer is unique in practice. For an antipodal pair the answer is the pair of normal
pushes ``+-grip n``; for three contacts 120 degrees apart on an equator, three normal
pushes of ``grip``.

Why not the smallest largest utilisation ``min max_i u_i`` (a bisection on SOCP
feasibility problems)? Utilisation is a ratio, blind to the size of each normal force:
its optimum can make one contact's normal force vanish (measured on the Utah/MIT sphere
example: 0.0002 N beside 3 N, utilisation 0.04 everywhere), and such a contact resists
nothing. The reserve is in newtons, the unit of the disturbance it must resist.

Which contacts can squeeze: the set of contacts that carry a positive normal force in
some internal force in the cones is found first by one conic LP (maximise ``sum s_i``,
``0 <= s_i <= 1``, ``s_i <= f_n,i``, ``G f = 0``, ``u_i <= 1``; the cone constraints
being homogeneous, a sum of internal forces is one, so every such contact reaches
``s_i = 1`` at the optimum). Contacts outside that set are idle (force 0); fewer than
two active contacts means the grasp has no internal force (a single contact, all
contacts on one side): status ``"none"``, a finding, not an error.

Soft contacts' torsional moments are not used: a squeeze is made of forces.

Squeezes that carry loads. A squeeze held by position servos does not choose its forces
when a load comes: the contacts share the load as sticking springs
(:mod:`dexqp.grasp.load_share`), contact i's force changing by ``g_ki`` [N] under load
``w_k`` (linear in the load, independent of the squeeze). Given loads ``w_1..w_D`` at c,
the squeeze is the one whose weakest contact keeps the largest reserve in every loaded
state, with every normal force at most ``grip``::

    maximise   r + REGULARISATION * mean_i r_i(f_i)
    subject to G f = 0,   0 <= f_n,i <= grip,   r_i(f_i) >= max(r, 0),
               r_i(f_i + g_ki) >= r          (every active contact i, every load k)

(each reserve is concave along the segment from no load to ``w_k``, so the end points
bound it), and ``load_reserve`` is the smallest reserve over every contact and load,
idle contacts included (their reserve under load is their share's alone). A
non-negative ``load_reserve`` predicts that the squeeze holds every load without a slip
(measured in MuJoCo: docs/validation.md). :func:`passive_hold_margin` is this program at
``grip = 1`` for the six axis loads, the planner's ``task.hold`` criterion.
"""

from __future__ import annotations

from dataclasses import dataclass

import clarabel
import numpy as np
from scipy import sparse

from dexqp.errors import InputError
from dexqp.grasp.contact import grasp_matrix

#: weight of the mean reserve beside the smallest one in the objective
REGULARISATION = 1e-3
#: s_i above this in the support LP marks contact i as active (s_i is 0 or 1 at the optimum)
ACTIVE_THRESHOLD = 0.5


@dataclass(frozen=True)
class InternalForces:
    """Internal forces of a grasp (see the module docstring for the formulas).

    Attributes:
        forces: (n, 3) force each site applies to the object [N], object frame; zero rows
            for idle contacts and for status "none".
        normal_forces: (n,) ``f_n,i = -n_i . f_i`` [N].
        utilisation: (n,) ``u_i`` (0 for idle contacts).
        active: (n,) which contacts squeeze.
        status: "full" (every contact squeezes), "partial" (some are idle) or "none".
        grip: the largest normal force [N] the forces were scaled to.
        cone: "soc" or "pyramid".
        friction: mu.
        residual: ``|G f|`` of the returned forces [N, N m] (torques about c).
        message: one line: what was found.
        reserve: the smallest friction reserve ``min_i r_i`` [N] over the active contacts
            (0 for status "none").
        loads: (D, 3) [N] the loads the squeeze was chosen to carry, or None.
        load_reserve: the smallest reserve [N] over every contact and load (negative:
            some contact is predicted to slip under some load), or None (no loads, or
            contacts that leave a motion free).
    """

    forces: np.ndarray
    normal_forces: np.ndarray
    utilisation: np.ndarray
    active: np.ndarray
    status: str
    grip: float
    cone: str
    friction: float
    residual: float
    message: str
    reserve: float = 0.0
    loads: np.ndarray | None = None
    load_reserve: float | None = None

    @property
    def exists(self) -> bool:
        return self.status != "none"

    @property
    def max_utilisation(self) -> float:
        return float(self.utilisation.max()) if self.exists else float("inf")

    def to_json(self) -> dict:
        return {
            "status": self.status,
            "grip": self.grip,
            "cone": self.cone,
            "friction": self.friction,
            "forces": self.forces.tolist(),
            "normal_forces": self.normal_forces.tolist(),
            "utilisation": self.utilisation.tolist(),
            "max_utilisation": self.max_utilisation if self.exists else None,
            "active": self.active.tolist(),
            "reserve": self.reserve,
            "loads": None if self.loads is None else self.loads.tolist(),
            "load_reserve": self.load_reserve,
            "residual": self.residual,
            "message": self.message,
        }


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents ``t1, t2`` with ``t1 x t2 = n`` for each (n, 3) unit normal: ``t1`` is
    the normalised component of the world axis least aligned with n, orthogonal to n."""
    n = normals
    axes = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    t1 = axes - (axes * n).sum(axis=1, keepdims=True) * n
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(n, t1)


class _Problem:
    """The sites in frame coordinates ``y_i = (f_n,i, a_i, b_i)``: ``f = T y``."""

    def __init__(self, positions, normals, t1, t2, mu, center, cone, edges):
        self.n = len(positions)
        self.mu, self.cone, self.k = mu, cone, edges
        T = np.zeros((3 * self.n, 3 * self.n))
        for i in range(self.n):
            T[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = np.column_stack([-normals[i], t1[i], t2[i]])
        self.T = T
        extent = float(np.max(np.linalg.norm(positions - center, axis=1))) or 1.0
        self.GT = grasp_matrix(positions, center, rho=extent) @ T  # (6, 3n), well scaled
        th = 2.0 * np.pi * np.arange(edges) / edges + np.pi / edges
        self.facets = np.column_stack([np.cos(th), np.sin(th)])  # (k, 2)
        self.apothem = np.cos(np.pi / edges)

    def cone_rows(self, i: int, t: float, nv: int) -> tuple[np.ndarray, object]:
        """Rows ``A`` (``s = -A x`` in the cone) of ``u_i <= t`` over nv variables."""
        fn, a, b = 3 * i, 3 * i + 1, 3 * i + 2
        if self.cone == "soc":
            A = np.zeros((3, nv))
            A[0, fn], A[1, a], A[2, b] = -t * self.mu, -1.0, -1.0
            return A, clarabel.SecondOrderConeT(3)
        A = np.zeros((self.k, nv))  # t mu cos(pi/k) f_n - m_j . (a, b) >= 0
        A[:, fn] = -t * self.mu * self.apothem
        A[:, a], A[:, b] = self.facets[:, 0], self.facets[:, 1]
        return A, clarabel.NonnegativeConeT(self.k)

    def reserve_rows(
        self, i: int, e: int, nv: int, offset=None
    ) -> tuple[np.ndarray, np.ndarray, object]:
        """Rows ``A, b`` (``s = b - A x`` in the cone) of ``r_i(y_i + h) >= x_e`` over nv
        variables, h (3,) a constant offset of site i's frame coordinates (default 0)."""
        fn, a, b = 3 * i, 3 * i + 1, 3 * i + 2
        h = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
        if self.cone == "soc":  # (mu (f_n + h_n) - x_e, a + h_a, b + h_b) in the cone
            A = np.zeros((3, nv))
            A[0, fn], A[0, e], A[1, a], A[2, b] = -self.mu, 1.0, -1.0, -1.0
            return A, np.array([self.mu * h[0], h[1], h[2]]), clarabel.SecondOrderConeT(3)
        A = np.zeros((self.k, nv))  # mu cos(pi/k) (f_n + h_n) - m_j . (a + h_a, b + h_b) - x_e
        A[:, fn] = -self.mu * self.apothem
        A[:, a], A[:, b] = self.facets[:, 0], self.facets[:, 1]
        A[:, e] = 1.0
        off = self.mu * self.apothem * h[0] - self.facets @ h[1:]
        return A, off, clarabel.NonnegativeConeT(self.k)

    def reserve(self, y: np.ndarray) -> np.ndarray:
        """r_i [N per unit of y] of frame coordinates y."""
        Y = y.reshape(-1, 3)
        if self.cone == "soc":
            return self.mu * Y[:, 0] - np.linalg.norm(Y[:, 1:], axis=1)
        return self.mu * self.apothem * Y[:, 0] - (Y[:, 1:] @ self.facets.T).max(axis=1)

    def utilisation(self, y: np.ndarray) -> np.ndarray:
        Y = y.reshape(-1, 3)
        fn = np.maximum(Y[:, 0], 1e-300)
        if self.cone == "soc":
            tang = np.linalg.norm(Y[:, 1:], axis=1)
            return tang / (self.mu * fn)
        return np.maximum((Y[:, 1:] @ self.facets.T).max(axis=1), 0.0) / (
            self.mu * self.apothem * fn
        )


def _settings():
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_feas = 1e-9
    st.tol_gap_abs = 1e-10
    st.tol_gap_rel = 1e-10
    return st


def _solve(P, q, blocks, b, cones):
    A = sparse.csc_matrix(np.vstack(blocks))
    sol = clarabel.DefaultSolver(P, q, A, np.asarray(b, float), cones, _settings()).solve()
    ok = sol.status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
    return (np.array(sol.x) if ok else None), sol


def _support(S: _Problem) -> np.ndarray:
    """The contacts that carry a positive normal force in some internal force in the
    cones (the support LP of the module docstring): (n,) bool."""
    n, nv = S.n, 4 * S.n
    Ay = np.hstack([S.GT, np.zeros((6, n))])
    rows, b, cones = [Ay], [0.0] * 6, [clarabel.ZeroConeT(6)]
    lin = []
    for i in range(n):  # s_i >= 0, 1 - s_i >= 0, f_n,i - s_i >= 0
        r = np.zeros((3, nv))
        r[0, 3 * n + i] = -1.0
        r[1, 3 * n + i] = 1.0
        r[2, 3 * i], r[2, 3 * n + i] = -1.0, 1.0
        lin.append(r)
        b += [0.0, 1.0, 0.0]
    rows.append(np.vstack(lin))
    cones.append(clarabel.NonnegativeConeT(3 * n))
    for i in range(n):
        A, cone = S.cone_rows(i, 1.0, nv)
        rows.append(A)
        b += [0.0] * A.shape[0]
        cones.append(cone)
    q = np.concatenate([np.zeros(3 * n), -np.ones(n)])
    x, _ = _solve(sparse.csc_matrix((nv, nv)), q, rows, b, cones)
    if x is None:
        return np.zeros(n, dtype=bool)
    return x[3 * n :] > ACTIVE_THRESHOLD


def _max_reserve(S: _Problem, offsets=None) -> np.ndarray | None:
    """Frame coordinates y (3n,) of the squeeze of largest smallest reserve (module
    docstring) with ``0 <= f_n,i <= 1``; None when the solver finds none. With
    ``offsets`` (D, n, 3), the loaded states' changes of the frame coordinates, the
    smallest reserve is taken over the loaded states ``y + h_k`` and the unloaded
    squeeze is kept in the cones (``r_i(y) >= 0``)."""
    n = S.n
    nv = 4 * n + 1  # y (3n), the reserves' lower bounds e_i (n), r
    ir = nv - 1
    lin = np.zeros((3 * n, nv))
    b_lin = np.zeros(3 * n)
    for i in range(n):
        fn, e = 3 * i, 3 * n + i
        lin[3 * i, fn] = -1.0  # f_n >= 0
        lin[3 * i + 1, fn], b_lin[3 * i + 1] = 1.0, 1.0  # 1 - f_n >= 0
        lin[3 * i + 2, e], lin[3 * i + 2, ir] = -1.0, 1.0  # e_i - r >= 0
    rows = [np.hstack([S.GT, np.zeros((6, n + 1))]), lin]
    b = [np.zeros(6), b_lin]
    cones = [clarabel.ZeroConeT(6), clarabel.NonnegativeConeT(3 * n)]
    for i in range(n):
        A, off, cone = S.reserve_rows(i, 3 * n + i, nv)
        rows.append(A)
        b.append(off)
        cones.append(cone)
    if offsets is not None:  # the loaded states: r_i(y_i + h_ki) >= r, and r_i(y_i) >= 0
        rows.append(np.eye(nv)[3 * n : 4 * n] * -1.0)
        b.append(np.zeros(n))
        cones.append(clarabel.NonnegativeConeT(n))
        for h in offsets:
            for i in range(n):
                A, off, cone = S.reserve_rows(i, ir, nv, h[i])
                rows.append(A)
                b.append(off)
                cones.append(cone)
    q = np.zeros(nv)
    q[ir] = -1.0
    q[3 * n : 4 * n] = -REGULARISATION / n
    x, _ = _solve(sparse.csc_matrix((nv, nv)), q, rows, np.concatenate(b), cones)
    return None if x is None else x[: 3 * n]


def internal_forces(
    positions,
    normals,
    friction: float,
    grip: float,
    center=(0.0, 0.0, 0.0),
    cone: str = "soc",
    cone_edges: int = 4,
    tangents=None,
    loads=None,
    stiffness=None,
    squeezing=None,
) -> InternalForces:
    """The internal forces of the grasp at ``positions`` (module docstring).

    Args:
        positions: (n, 3) sites [m], object frame.
        normals: (n, 3) outward unit normals.
        friction: mu > 0.
        grip: the largest normal force [N] (> 0) of the returned forces.
        center: c [m], the point torques are taken about.
        cone: "soc" (exact circular cone) or "pyramid" (the contact model's k-edge pyramid).
        cone_edges: k for the pyramid.
        tangents: optional ``(t1, t2)``, each (n, 3): the pyramid's orientation (the
            result's site tangents); default :func:`tangent_frames`.
        loads: optional (D, 3) [N] external forces at c that the squeeze must carry
            (module docstring, "Squeezes that carry loads"); then every normal force is
            at most ``grip``.
        stiffness: the contacts' stiffnesses for the loads' shares
            (:func:`dexqp.grasp.load_share.load_share`; default equal).
        squeezing: True when every contact is known to carry a positive normal force in
            some internal force in the cones (the support LP's answer, then not solved:
            :func:`passive_hold_margin`'s ``closed``); None: the LP decides.
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=float).reshape(-1, 3)
    if nrm.shape != p.shape or not np.all(np.isfinite(p)) or not np.all(np.isfinite(nrm)):
        raise InputError("normals", f"{len(p)} finite 3-vectors beside the positions", nrm.shape)
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    if not np.isfinite(friction) or friction <= 0:
        raise InputError("friction", "a finite number > 0", friction)
    if not np.isfinite(grip) or grip <= 0:
        raise InputError("grip", "a finite force > 0 [N]", grip)
    if cone not in ("soc", "pyramid"):
        raise InputError("cone", '"soc" or "pyramid"', cone)
    if int(cone_edges) != cone_edges or cone_edges < 3:
        raise InputError("cone_edges", "an integer >= 3", cone_edges)
    c = np.asarray(center, dtype=float).reshape(3)
    t1, t2 = tangent_frames(nrm) if tangents is None else (np.asarray(t) for t in tangents)
    t1 = np.asarray(t1, dtype=float).reshape(-1, 3)
    t2 = np.asarray(t2, dtype=float).reshape(-1, 3)
    n = len(p)
    zeros = np.zeros(n)
    active = np.zeros(n, dtype=bool)
    if squeezing and n >= 2:
        active = np.ones(n, dtype=bool)
    elif n >= 2:
        active = _support(_Problem(p, nrm, t1, t2, float(friction), c, cone, int(cone_edges)))
    if active.sum() < 2:
        return InternalForces(
            np.zeros((n, 3)),
            zeros,
            zeros,
            active,
            "none",
            float(grip),
            cone,
            float(friction),
            0.0,
            f"no internal force: {n} contact(s), no two of which can squeeze each other within the "
            f"friction cones (mu {friction:g})",
        )
    idx = np.flatnonzero(active)
    S = _Problem(p[idx], nrm[idx], t1[idx], t2[idx], float(friction), c, cone, int(cone_edges))
    shares = None if loads is None else _load_shares(p, nrm, t1, t2, friction, loads, c, stiffness)
    offsets = None if shares is None else shares[:, idx] / float(grip)
    y = _max_reserve(S, offsets)
    if y is None or y.reshape(-1, 3)[:, 0].max() <= 0:
        return InternalForces(
            np.zeros((n, 3)),
            zeros,
            zeros,
            np.zeros(n, dtype=bool),
            "none",
            float(grip),
            cone,
            float(friction),
            0.0,
            "no internal force: the reserve program has no solution",
        )
    Y = y.reshape(-1, 3)
    scale = grip if shares is not None else grip / Y[:, 0].max()
    forces = np.zeros((n, 3))
    forces[idx] = (S.T @ y).reshape(-1, 3) * scale
    util = np.zeros(n)
    util[idx] = np.clip(S.utilisation(y), 0.0, None)
    fn = np.zeros(n)
    fn[idx] = Y[:, 0] * scale
    reserve = float(S.reserve(y).min() * scale)
    G = grasp_matrix(p, c, rho=1.0)
    residual = float(np.linalg.norm(G @ forces.reshape(-1)))
    status = "full" if active.all() else "partial"
    idle = "" if active.all() else f"; idle contacts {np.flatnonzero(~active).tolist()}"
    loaded = None
    if shares is not None:
        frames = np.zeros((n, 3))
        frames[idx] = Y * scale
        Sa = _Problem(p, nrm, t1, t2, float(friction), c, cone, int(cone_edges))
        loaded = float(min(Sa.reserve((frames[None] + h).reshape(-1)).min() for h in shares))
        idle += f"; smallest reserve under the {len(shares)} loads {loaded:.3g} N"
    return InternalForces(
        forces,
        fn,
        util,
        active,
        status,
        float(grip),
        cone,
        float(friction),
        residual,
        f"internal forces on {len(idx)} of {n} contacts, smallest friction reserve "
        f"{reserve:.3g} N, largest utilisation {util.max():.3g}{idle}",
        reserve,
        None if shares is None else np.asarray(loads, dtype=float).reshape(-1, 3),
        loaded,
    )


#: the six force loads of :func:`passive_hold_margin`: +-x, +-y, +-z (object frame)
AXIS_LOADS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def passive_hold_margin(
    positions, normals, friction: float, load: float, center, closed: bool = False
) -> float:
    """The passive-hold margin [N per N]: with every normal force at most 1, the largest
    smallest friction reserve of a squeeze that carries a force ``load`` [N per N] at the
    centre of mass along each of +-x, +-y, +-z, the contacts sharing it as equal sticking
    springs (module docstring, "Squeezes that carry loads"; :mod:`dexqp.grasp.load_share`).

    Non-negative: some squeeze of largest normal force G [N] holds a load of ``load * G``
    [N] along each axis with every contact sticking (the whole model scales with G). The
    exact circular cone is used. ``-inf`` when the contacts have no internal force or
    leave a motion of the object free (fewer than three contacts off a line).

    ``closed``: the hard point contacts are known to be in force closure with a friction
    pyramid inscribed in the cone (edges on it: the planner's primitive wrenches,
    :func:`dexqp.grasp.contact.pyramid_edges`). Then the origin is inside the hull of
    the primitive wrenches, so ``0 = sum_ij lam_ij w_ij`` with every ``lam_ij > 0``: an
    internal force with every contact's force strictly inside its pyramid, hence inside
    the cone with a positive normal force, and every contact squeezes (the support LP's
    answer, not solved again; the margin is the same program's)."""
    loads = float(load) * AXIS_LOADS
    squeeze = internal_forces(
        positions, normals, friction, 1.0, center, "soc", loads=loads, squeezing=closed or None
    )
    if not squeeze.exists or squeeze.load_reserve is None:
        return float("-inf")
    return float(squeeze.load_reserve)


def _load_shares(p, nrm, t1, t2, friction, loads, center, stiffness) -> np.ndarray | None:
    """(D, n, 3) [N]: each load's change of the contact forces, in frame coordinates
    ``(f_n, a, b)`` (:func:`dexqp.grasp.load_share.load_share`); None when the contacts
    leave a motion of the object free (no stiffness carries the loads)."""
    from dexqp.grasp.load_share import load_share

    w = np.asarray(loads, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(w)):
        raise InputError("loads", "finite forces [N]", w.shape)
    try:
        share = load_share(p, nrm, np.zeros_like(p), friction, w, center, stiffness)
    except InputError:
        return None
    g = share.forces  # (D, n, 3): the zero squeeze's loaded forces are the shares
    return np.stack(
        [
            -np.einsum("dia,ia->di", g, nrm),
            np.einsum("dia,ia->di", g, t1),
            np.einsum("dia,ia->di", g, t2),
        ],
        axis=2,
    )
