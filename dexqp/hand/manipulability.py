"""Manipulability of a finger (paper section 2.3): ellipsoids, measures, and the error.

For a fingertip position Jacobian ``J`` (3, m) [m/rad], rows in the object frame,
with singular value decomposition ``J = U S V^T`` (s_1 >= s_2 >= s_3 >= 0):

* velocity ellipsoid ``{J w : |w| <= 1}``: semi-axes ``s_i u_i`` [m/s per rad/s];
* force ellipsoid ``{f : |J^T f| <= 1}``: semi-axes ``u_i / s_i`` [N per N m];
* Yoshikawa's measure ``w = prod_i s_i = sqrt(det(J J^T))``;
* transmission ratios along a unit direction d:
  velocity ``alpha(d) = (d^T (J J^T)^-1 d)^(-1/2)`` (the ellipsoid's radius along d),
  force ``beta(d) = (d^T J J^T d)^(-1/2) = 1 / |J^T d|``.

Derivatives take ``dJ`` (3, m, n) with ``dJ[:, :, l] = dJ / dq_l`` along n
tangent directions (from :meth:`dexqp.hand.model.Hand.finger_jacobian_derivative`),
and return gradients (n,). With ``M = J J^T``, ``G = M^-1`` and
``dM_l = dJ_l J^T + J dJ_l^T``:

    dw/dq_l     = w tr(G dJ_l J^T)
    dalpha/dq_l = alpha^3 (G d)^T dJ_l J^T (G d)
    dbeta/dq_l  = -beta^3 d^T dJ_l J^T d

The 3-D manipulability error (docs/manipulability.md) compares, per finger, the
joint effort needed to deliver what the task asks with what the joints can give:

    rho_k = w_k F T^-1 J^T d_k              (m,)  k = 1..3: d = -n, t1, t2; w = 1, mu, mu
    nu_j  = s_j J_V^+ e_j                    (m,)  j = 1..K task velocity directions e_j
    phi_l = T^-1 J^T f_l                     (m,)  l = 1..L task forces f_l [N]
    r     = [rho_1; rho_2; rho_3; nu_1; ...; nu_K; phi_1; ...; phi_L]  ((3 + K + L) m,)
    E     = |r|^2 = sum_k (w_k F / beta_T(d_k))^2 + sum_j (s_j / alpha_V(e_j))^2

with ``T = diag(tau_max)`` [N m], ``J_T = J T^-1``, ``Q = diag(qdot_max)`` [rad/s],
``J_V = J Q`` and ``J_V^+ = J_V^T (J_V J_V^T)^-1``; ``F`` [N] is the normal force and
``s_j`` [m/s] the speeds asked. ``rho_k`` are the joint torques, as fractions of
their limits, that apply the force ``w_k F`` along ``d_k``; ``nu_j`` the least joint
rates, as fractions of their limits, that move the tip at ``s_j`` along ``e_j``.
``|rho_k| <= 1`` and ``|nu_j| <= 1`` mean the finger can transmit what is asked.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dexqp.errors import InputError, SingularJacobian

__all__ = [
    "Ellipsoids",
    "ellipsoids",
    "yoshikawa",
    "yoshikawa_gradient",
    "velocity_ratio",
    "velocity_ratio_gradient",
    "force_ratio",
    "force_ratio_gradient",
    "FingerDemand",
    "ManipulabilityResidual",
    "manipulability_residual",
    "HandManipulability",
    "hand_manipulability",
]

#: Relative singular-value threshold below which J J^T counts as singular.
RCOND = 1e-9


def _jacobian(J) -> np.ndarray:
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] != 3 or J.shape[1] < 1:
        raise InputError("jacobian", "a (3, m) fingertip position Jacobian", J.shape)
    return J


def _direction(d, key: str = "direction") -> np.ndarray:
    d = np.asarray(d, dtype=float).reshape(-1)
    norm = np.linalg.norm(d)
    if d.shape != (3,) or not np.isfinite(norm) or norm == 0:
        raise InputError(key, "a non-zero 3-vector", d.tolist())
    return d / norm


def _dJ(dJ, J: np.ndarray) -> np.ndarray:
    dJ = np.asarray(dJ, dtype=float)
    if dJ.ndim != 3 or dJ.shape[:2] != J.shape:
        raise InputError("jacobian_derivative", f"a (3, {J.shape[1]}, n) array", dJ.shape)
    return dJ


def _gram_inverse(J: np.ndarray, what: str) -> np.ndarray:
    """``(J J^T)^-1`` (3, 3), or SingularJacobian if ``s_3 <= RCOND s_1``."""
    s = np.linalg.svd(J, compute_uv=False)
    if J.shape[1] < 3 or s[-1] <= RCOND * max(s[0], np.finfo(float).tiny):
        smin = 0.0 if J.shape[1] < 3 else s[-1]
        raise SingularJacobian(
            f"{what} needs J J^T invertible, but J (3 x {J.shape[1]}) has smallest singular"
            f" value {smin:.3g} (largest {s[0]:.3g}): the fingertip cannot move along some"
            " direction"
        )
    return np.linalg.inv(J @ J.T)


# ------------------------------------------------------------------ ellipsoids


@dataclass(frozen=True)
class Ellipsoids:
    """The SVD of J (3, m) and the ellipsoids it defines.

    Attributes:
        singular_values: (3,) s_1 >= s_2 >= s_3 >= 0 [m/rad] (zeros when m < 3).
        U: (3, 3) left singular vectors (columns u_i, object frame).
        V: (m, m) right singular vectors (columns v_i, joint space).
        velocity_axes: (3, 3) columns ``s_i u_i``: the fingertip velocity [m/s] for
            the unit joint rate ``v_i`` [rad/s].
    """

    singular_values: np.ndarray
    U: np.ndarray
    V: np.ndarray
    velocity_axes: np.ndarray

    @property
    def yoshikawa(self) -> float:
        """``w = prod_i s_i``."""
        return float(np.prod(self.singular_values))

    @property
    def force_axes(self) -> np.ndarray:
        """(3, 3) columns ``u_i / s_i`` [N per N m]; SingularJacobian if some s_i is 0."""
        s = self.singular_values
        if s[-1] <= RCOND * max(s[0], np.finfo(float).tiny):
            raise SingularJacobian(
                f"force ellipsoid is unbounded: smallest singular value {s[-1]:.3g}"
                f" (largest {s[0]:.3g})"
            )
        return self.U / s[None, :]


def ellipsoids(J) -> Ellipsoids:
    """SVD ``J = U S V^T`` and the velocity ellipsoid's axes ``s_i u_i`` (3, 3)."""
    J = _jacobian(J)
    U, s, Vt = np.linalg.svd(J, full_matrices=True)
    s3 = np.zeros(3)
    s3[: s.size] = s
    return Ellipsoids(s3, U, Vt.T, U * s3[None, :])


def yoshikawa(J) -> float:
    """Yoshikawa's measure ``w = sqrt(det(J J^T)) = prod_i s_i`` [m^3/rad^3]."""
    J = _jacobian(J)
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


def yoshikawa_gradient(J, dJ) -> np.ndarray:
    """``dw/dq_l = w tr((J J^T)^-1 dJ_l J^T)`` (n,); SingularJacobian where w = 0."""
    J = _jacobian(J)
    dJ = _dJ(dJ, J)
    G = _gram_inverse(J, "the gradient of Yoshikawa's measure")
    w = yoshikawa(J)
    # tr(G dJ_l J^T) = sum_ab (G J)_ab dJ_l[a, b], G symmetric; (G J) is (3, m)
    return w * np.einsum("ab,abl->l", G @ J, dJ)


def velocity_ratio(J, d) -> float:
    """``alpha(d) = (d^T (J J^T)^-1 d)^(-1/2)`` [m/s per rad/s], d normalised.

    The largest fingertip speed along d for joint rates ``|w| <= 1``.
    SingularJacobian where J J^T is singular.
    """
    J = _jacobian(J)
    d = _direction(d)
    G = _gram_inverse(J, "the velocity transmission ratio alpha(d)")
    return float(1.0 / np.sqrt(d @ G @ d))


def velocity_ratio_gradient(J, dJ, d) -> np.ndarray:
    """``dalpha/dq_l = alpha^3 (G d)^T dJ_l J^T (G d)``, G = (J J^T)^-1; (n,)."""
    J = _jacobian(J)
    dJ = _dJ(dJ, J)
    d = _direction(d)
    G = _gram_inverse(J, "the velocity transmission ratio alpha(d)")
    alpha = 1.0 / np.sqrt(d @ G @ d)
    g = G @ d  # (3,)
    return alpha**3 * np.einsum("a,abl,b->l", g, dJ, J.T @ g)


def force_ratio(J, d) -> float:
    """``beta(d) = (d^T J J^T d)^(-1/2) = 1 / |J^T d|`` [N per N m], d normalised.

    The largest fingertip force along d for joint torques ``|tau| <= 1``; ``inf``
    where ``J^T d = 0`` (the joints take no load from a force along d).
    """
    J = _jacobian(J)
    d = _direction(d)
    norm = np.linalg.norm(J.T @ d)
    return float(np.inf) if norm == 0 else float(1.0 / norm)


def force_ratio_gradient(J, dJ, d) -> np.ndarray:
    """``dbeta/dq_l = -beta^3 d^T dJ_l J^T d`` (n,); SingularJacobian where J^T d = 0."""
    J = _jacobian(J)
    dJ = _dJ(dJ, J)
    d = _direction(d)
    beta = force_ratio(J, d)
    if not np.isfinite(beta):
        raise SingularJacobian("the force transmission ratio beta(d) is infinite (J^T d = 0)")
    return -(beta**3) * np.einsum("a,abl,b->l", d, dJ, J.T @ d)


# ------------------------------------------------------------------ the error


@dataclass(frozen=True)
class FingerDemand:
    """What the task asks of one finger at its contact site.

    Attributes:
        normal: (3,) outward unit surface normal n at the site (object frame).
        t1, t2: (3,) unit tangents, ``t1 x t2 = n``.
        mu: friction coefficient; the tangent directions are weighted mu.
        force: F [N], the normal force to transmit (> 0).
        velocity_directions: (K, 3) object-frame directions e_j of fingertip motion
            the task asks for (normalised here); may be empty.
        speeds: (K,) [m/s] speed asked along each e_j (default 1 each).
        task_forces: (L, 3) [N] object-frame forces the task asks the fingertip to apply
            on top of its contact directions (e.g. a pull or a twist it must deliver);
            may be empty.
    """

    normal: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    mu: float
    force: float = 1.0
    velocity_directions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    speeds: np.ndarray | None = None
    task_forces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self):
        set_ = object.__setattr__
        for key in ("normal", "t1", "t2"):
            set_(self, key, _direction(getattr(self, key), key))
        if not np.isfinite(self.mu) or self.mu < 0:
            raise InputError("friction", "a finite number >= 0", self.mu)
        if not np.isfinite(self.force) or self.force <= 0:
            raise InputError("force", "a finite normal force > 0 [N]", self.force)
        E = np.asarray(self.velocity_directions, dtype=float).reshape(-1, 3)
        E = np.array([_direction(e, "velocity_directions") for e in E]).reshape(-1, 3)
        set_(self, "velocity_directions", E)
        speeds = np.ones(len(E)) if self.speeds is None else np.asarray(self.speeds, float)
        speeds = speeds.reshape(-1)
        if speeds.shape != (len(E),) or np.any(~np.isfinite(speeds)) or np.any(speeds < 0):
            raise InputError("speeds", f"{len(E)} finite speeds >= 0 [m/s]", speeds.tolist())
        set_(self, "speeds", speeds)
        Ft = np.asarray(self.task_forces, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(Ft)):
            raise InputError("task_forces", "finite forces [N]", Ft.tolist())
        set_(self, "task_forces", Ft)

    @property
    def force_directions(self) -> np.ndarray:
        """(3, 3) rows ``d_k``: the inward normal -n, then t1, t2."""
        return np.array([-self.normal, self.t1, self.t2])

    @property
    def force_weights(self) -> np.ndarray:
        """(3,) ``w_k = (1, mu, mu)``."""
        return np.array([1.0, self.mu, self.mu])


@dataclass(frozen=True)
class ManipulabilityResidual:
    """The residual r of one finger (module docstring) and its derivatives.

    Attributes:
        r: ((3 + K + L) m,) ``[rho_1; rho_2; rho_3; nu_1..nu_K; phi_1..phi_L]`` (dimensionless).
        dr_dq: ((3 + K + L) m, n) ``dr/dq`` along the n tangent directions of dJ, or None.
        dr_dn, dr_dt1, dr_dt2: ((3 + K + L) m, 3) derivatives with respect to the site's
            normal and tangents (so that the caller can chain with dn/ds, dt/ds).
        force_utilisation: (3,) ``|rho_k| = w_k F / beta_T(d_k)``.
        velocity_utilisation: (K,) ``|nu_j| = s_j / alpha_V(e_j)``.
        task_force_utilisation: (L,) ``|phi_l| = |T^-1 J^T f_l|`` for the task forces.
        m: number of the finger's joints.
    """

    r: np.ndarray
    dr_dq: np.ndarray | None
    dr_dn: np.ndarray
    dr_dt1: np.ndarray
    dr_dt2: np.ndarray
    force_utilisation: np.ndarray
    velocity_utilisation: np.ndarray
    task_force_utilisation: np.ndarray
    m: int

    @property
    def error(self) -> float:
        """``E = |r|^2``."""
        return float(self.r @ self.r)

    @property
    def error_gradient(self) -> np.ndarray:
        """``dE/dq = 2 r^T dr/dq`` (n,)."""
        if self.dr_dq is None:
            raise InputError("jacobian_derivative", "dJ to differentiate the error")
        return 2.0 * self.r @ self.dr_dq

    @property
    def sufficient(self) -> bool:
        """True if every utilisation is <= 1: the finger can transmit what is asked."""
        u = np.concatenate(
            [self.force_utilisation, self.velocity_utilisation, self.task_force_utilisation]
        )
        return bool(np.all(u <= 1.0))


def _scales(limits, m: int, key: str) -> np.ndarray:
    """Per-joint scale: the limit where finite and > 0, else 1 (unit scaling)."""
    if limits is None:
        return np.ones(m)
    lim = np.asarray(limits, dtype=float).reshape(-1)
    if lim.shape != (m,):
        raise InputError(key, f"{m} joint limits", lim.shape)
    return np.where(np.isfinite(lim) & (lim > 0), lim, 1.0)


def manipulability_residual(
    J,
    demand: FingerDemand,
    dJ=None,
    torque_limits: Sequence[float] | None = None,
    velocity_limits: Sequence[float] | None = None,
) -> ManipulabilityResidual:
    """The manipulability residual of one finger (module docstring, docs/manipulability.md).

    Args:
        J: (3, m) finger-only fingertip position Jacobian, object-frame rows [m/rad].
        demand: the site's directions and what the task asks.
        dJ: (3, m, n) ``dJ/dq_l``; if given, ``dr_dq`` (r rows, n) is returned.
        torque_limits: (m,) tau_max [N m]; None or non-finite entries: 1 N m.
        velocity_limits: (m,) qdot_max [rad/s]; None or non-finite entries: 1 rad/s.

    Raises:
        SingularJacobian: velocity directions are asked and ``J_V J_V^T`` is singular.
    """
    J = _jacobian(J)
    m = J.shape[1]
    tau = _scales(torque_limits, m, "torque_limits")  # (m,) [N m]
    qdot = _scales(velocity_limits, m, "velocity_limits")  # (m,) [rad/s]
    D = demand.force_directions  # (3, 3) rows d_k
    c = demand.force * demand.force_weights  # (3,) [N] w_k F
    E = demand.velocity_directions  # (K, 3)
    s = demand.speeds  # (K,) [m/s]
    K = len(E)
    JT = J / tau[None, :]  # (3, m) J T^-1
    JV = J * qdot[None, :]  # (3, m) J Q

    rho = c[:, None] * (D @ JT)  # (3, m): rho_k = w_k F T^-1 J^T d_k
    if K:
        GV = _gram_inverse(JV, "the velocity part of the manipulability error")
        JVp = JV.T @ GV  # (m, 3) J_V^+
        nu = s[:, None] * (E @ JVp.T)  # (K, m): nu_j = s_j J_V^+ e_j
    else:
        nu = np.zeros((0, m))
    Ft = demand.task_forces  # (L, 3) [N]
    L = len(Ft)
    phi = Ft @ JT  # (L, m): phi_l = T^-1 J^T f_l
    r = np.concatenate([rho.reshape(-1), nu.reshape(-1), phi.reshape(-1)])  # ((3+K+L) m,)

    rows = (3 + K + L) * m
    dr_dn = np.zeros((rows, 3))
    dr_dt1 = np.zeros((rows, 3))
    dr_dt2 = np.zeros((rows, 3))
    dr_dn[0:m] = -c[0] * JT.T  # d_1 = -n
    dr_dt1[m : 2 * m] = c[1] * JT.T
    dr_dt2[2 * m : 3 * m] = c[2] * JT.T

    dr_dq = None
    if dJ is not None:
        dJ = _dJ(dJ, J)
        n = dJ.shape[2]
        dJT = dJ / tau[None, :, None]  # (3, m, n)
        drho = c[:, None, None] * np.einsum("ka,abl->kbl", D, dJT)  # (3, m, n)
        parts = [drho.reshape(3 * m, n)]
        if K:
            dJV = dJ * qdot[None, :, None]  # (3, m, n)
            # d(J^+) = (I - J^+ J) dJ^T G - J^+ dJ J^+   (J full row rank, G = (J J^T)^-1)
            P = np.eye(m) - JVp @ JV  # (m, m)
            a = GV @ E.T  # (3, K): G e_j
            b = JVp @ E.T  # (m, K): J^+ e_j
            term1 = np.einsum("bc,acl,aj->jbl", P, dJV, a)  # (K, m, n): P dJ^T G e_j
            term2 = np.einsum("ba,acl,cj->jbl", JVp, dJV, b)  # (K, m, n): J^+ dJ J^+ e_j
            dnu = s[:, None, None] * (term1 - term2)
            parts.append(dnu.reshape(K * m, n))
        if L:
            parts.append(np.einsum("la,abn->lbn", Ft, dJT).reshape(L * m, n))
        dr_dq = np.concatenate(parts, axis=0)  # (rows, n)

    return ManipulabilityResidual(
        r=r,
        dr_dq=dr_dq,
        dr_dn=dr_dn,
        dr_dt1=dr_dt1,
        dr_dt2=dr_dt2,
        force_utilisation=np.linalg.norm(rho, axis=1),
        velocity_utilisation=np.linalg.norm(nu, axis=1),
        task_force_utilisation=np.linalg.norm(phi, axis=1),
        m=m,
    )


# ------------------------------------------------------------------ a whole hand


@dataclass(frozen=True)
class HandManipulability:
    """The stacked residual of the fingers that have a demand.

    Attributes:
        fingers: finger names, in the hand's order.
        residuals: one :class:`ManipulabilityResidual` per finger (``dr_dq`` has the
            hand's 6 + m tangent columns: palm rotation turns every J_f).
        r: (N,) the stacked residuals; ``error = |r|^2``.
        dr_dq: (N, 6 + m) or None.
        slices: ``{finger: slice}`` of each finger's rows in r.
    """

    fingers: tuple[str, ...]
    residuals: tuple[ManipulabilityResidual, ...]
    r: np.ndarray
    dr_dq: np.ndarray | None
    slices: dict[str, slice]

    @property
    def error(self) -> float:
        """``E = sum_f |r_f|^2``."""
        return float(self.r @ self.r)

    @property
    def sufficient(self) -> bool:
        """True if every finger can transmit what is asked of it."""
        return all(res.sufficient for res in self.residuals)


def hand_manipulability(
    hand, q, demands: Mapping[str, FingerDemand], derivatives: bool = True
) -> HandManipulability:
    """The manipulability residual of each finger of ``hand`` with a demand, stacked.

    Uses the finger-only Jacobian ``J_f`` (3, m_f) of :meth:`Hand.finger_jacobian`,
    the hand's efforts and velocity limits as ``tau_max`` and ``qdot_max``, and, if
    ``derivatives``, ``dJ_f / dq`` (3, m_f, 6 + m) for ``dr/dq`` (N, 6 + m), so that
    ``r(integrate(q, dq)) ~ r + dr_dq @ dq``.
    """
    names, residuals, slices, start = [], [], {}, 0
    for name in hand.finger_names:
        if name not in demands:
            continue
        f = hand.finger(name)
        J = hand.finger_jacobian(q, name)
        dJ = hand.finger_jacobian_derivative(q, name) if derivatives else None
        idx = list(f.joint_indices)
        try:
            res = manipulability_residual(
                J, demands[name], dJ, hand.effort[idx], hand.velocity_limit[idx]
            )
        except SingularJacobian as exc:
            raise SingularJacobian(f"finger {name}: {exc}") from None
        names.append(name)
        residuals.append(res)
        slices[name] = slice(start, start + res.r.size)
        start += res.r.size
    unknown = set(demands) - set(hand.finger_names)
    if unknown:
        raise InputError("demands", f"finger names of {hand.name}", sorted(unknown))
    r = np.concatenate([res.r for res in residuals]) if residuals else np.zeros(0)
    dr_dq = None
    if derivatives:
        dr_dq = (
            np.concatenate([res.dr_dq for res in residuals], axis=0)
            if residuals
            else np.zeros((0, hand.nv))
        )
    return HandManipulability(tuple(names), tuple(residuals), r, dr_dq, slices)
