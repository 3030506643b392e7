"""Grasp force optimisation: contact forces that hold a load, and their internal part.

Equilibrium. Sites i = 1..n at ``p_i`` [m] with outward normal ``n_i`` and tangents
``t1_i, t2_i`` press on the object with forces ``f_i`` [N] (object frame); soft fingers also
apply a moment ``m_i n_i`` [N m] about the normal. The external wrench ``w_ext`` (6,)
= (force [N], torque about c [N m]), *not* scaled by rho, is balanced when

    G x + w_ext = 0,   G = [G_1 .. G_n],  G_i = [I_3 ; [p_i - c]x]   (6, 3n)

with ``x = (f_1, .., f_n)``; for soft fingers each ``G_i`` has a 4th column ``[0 ; n_i]`` and
``x_i = (f_i, m_i)`` (:meth:`dexqp.grasp.contact.Contacts.grasp_matrix` with rho = 1).

Contact-frame coordinates. ``f_i = f_n (-n_i) + a t1_i + b t2_i``: the normal force
``f_n = -n_i . f_i`` [N] (pressing is positive) and the tangential components (a, b) [N].

Friction models ("cone").

- ``"soc"``: the exact Coulomb cone ``||(a, b)|| <= mu_eff f_n``, a second-order cone, with
  ``mu_eff = (1 - margin) mu`` for a safety margin in [0, 1). Soft fingers
  (``gamma`` [m] given) add, by ``soft_model``:
  ``"decoupled"`` (default): ``|m| <= gamma f_n`` (two linear inequalities), the set that the
  linearised soft-finger pyramid of :mod:`dexqp.grasp.soft_contact` converges to; or
  ``"elliptic"``: ``(a^2 + b^2) / mu_eff^2 + m^2 / gamma^2 <= f_n^2``, one 4-D second-order
  cone (the elliptic approximation of the limit surface, Howe & Cutkosky 1996), a subset of
  the decoupled set.
- ``"pyramid"``: ``f_i = sum_j lam_ij f_ij``, ``lam >= 0`` with the k edges
  ``f_ij = -n_i + mu_eff (cos phi_j t1_i + sin phi_j t2_i)`` of dexqp.grasp.contact (inscribed in
  the cone: every pyramid force satisfies the SOC), or for soft fingers the 2k generators
  ``(f_ij, +-gamma)`` of dexqp.grasp.soft_contact.

Objectives.

- ``"norm"``: ``J = sum_i w_i (||f_i||^2 + (m_i / gamma)^2)`` [N^2] with per-site weights
  ``w_i`` (default 1); strictly convex in x, so the optimal forces are unique.
- ``"max_normal"``: ``J = max_i f_n,i`` [N] (epigraph variable t, ``f_n,i <= t``); only the
  value is unique.

Solvers. The SOC problem is an SOCP (Boyd & Wegbreit 2007, "Fast computation of optimal
contact forces", IEEE T-RO 23(6); Lobo, Vandenberghe, Boyd & Lebret 1998) solved by clarabel
in its conic form ``min 1/2 x^T P x + q^T x, A x + s = b, s in K`` (``method="clarabel"``) or
through cvxpy (``method="cvxpy"``); the pyramid problem is a QP in ``lam`` solved by the QP gateway
(:func:`dexqp.solvers.solve_qp`, tolerances ``TOLERANCES["forces"]``; Kerr & Roth 1986
linearisation).

Verification. Every returned force is checked: ``||G x + w_ext||_inf <= tol * s`` and the
cone violation ``<= tol * s`` with ``s = max(1, ||w_ext||_inf)`` (tol = 1e-8). The solver's
answer is first polished: the equality is restored by the least-norm correction
``x <- x - G^+ (G x + w_ext)`` (SOC), or by alternating that correction with clipping
``lam >= 0`` (pyramid, which ends on ``lam >= 0`` so the force lies exactly in the pyramid).
If the check still fails a :class:`~dexqp.errors.SolverFailure` is raised: a wrong force is
never returned.

Infeasible loads. A load no admissible forces can balance is returned with
``status = "infeasible"`` and a Farkas certificate: a unit wrench direction ``y`` (6,) with
``y . (G x) >= 0`` for every admissible x and ``y . w_ext > 0`` (so ``G x = -w_ext`` is
impossible). For clarabel it is the zero-cone part of clarabel's dual ray
(``A^T z = 0, z in K*, b^T z < 0``); for the pyramid it comes from the LP
``max y . w_ext  s.t.  (G E)^T y >= 0, |y|_inf <= 1`` (HiGHS). It is verified before it is
reported. :meth:`ForceSolution.require` raises :class:`InfeasibleLoad` for such a result.

Internal forces (Kerr & Roth 1986; Murray, Li & Sastry 1994): the part of x in the null
space of G, ``x_int = (I - G^+ G) x``; it squeezes the object without moving it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import clarabel
import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from dexqp.errors import InputError, SolverFailure
from dexqp.grasp.contact import Contacts
from dexqp.grasp.soft_contact import check_gamma, soft_generators
from dexqp.solvers import TOLERANCES, solve_qp

STANDARD_GRAVITY = 9.81  # [m/s^2]
TOL = 1e-8

OBJECTIVES = ("norm", "max_normal")

SOFT_MODELS = ("decoupled", "elliptic")


class InfeasibleLoad(SolverFailure):
    """No admissible contact forces balance the external wrench (carries the result)."""

    def __init__(self, message: str, solution: ForceSolution | None = None):
        super().__init__(message)
        self.solution = solution


# --------------------------------------------------------------------------- loads


def gravity_wrench(
    mass: float, direction=(0.0, 0.0, -1.0), g: float = STANDARD_GRAVITY, point=None, center=None
) -> np.ndarray:
    """Wrench of gravity on a mass, about the centre c.

    ``w = [m g d ; (point - c) x (m g d)]`` with d the unit ``direction``; by default the
    force acts at c (``point = c``), so the torque is zero.

    Args:
        mass: m [kg] (>= 0).
        direction: (3,) direction of gravity in the object frame (normalised here).
        g: gravitational acceleration [m/s^2].
        point: (3,) point where the weight acts [m] (default c).
        center: (3,) c [m] (needed only with ``point``).

    Returns:
        (6,) [N, N m].
    """
    if not np.isfinite(mass) or mass < 0:
        raise InputError("mass", "a finite number >= 0 [kg]", mass)
    d = np.asarray(direction, dtype=float).reshape(3)
    norm = np.linalg.norm(d)
    if not np.isfinite(norm) or norm == 0:
        raise InputError("gravity", "a non-zero direction", direction)
    force = mass * g * d / norm  # (3,) [N]
    torque = np.zeros(3)
    if point is not None:
        c = np.zeros(3) if center is None else np.asarray(center, dtype=float).reshape(3)
        torque = np.cross(np.asarray(point, dtype=float).reshape(3) - c, force)  # [N m]
    return np.concatenate([force, torque])


def external_wrench(
    mass: float = 0.0, direction=(0.0, 0.0, -1.0), task_wrench=None, g: float = STANDARD_GRAVITY
) -> np.ndarray:
    """Gravity of ``mass`` along ``direction`` plus an optional task wrench (6,) [N, N m]."""
    w = gravity_wrench(mass, direction, g)
    if task_wrench is not None:
        t = np.asarray(task_wrench, dtype=float).reshape(-1)
        if t.shape != (6,) or not np.all(np.isfinite(t)):
            raise InputError("task_wrench", "six finite numbers [N, N m]", task_wrench)
        w = w + t
    return w


# --------------------------------------------------------------------------- the result


@dataclass(frozen=True)
class ForceSolution:
    """Optimal contact forces for a load, or an infeasibility certificate.

    Attributes:
        status: "optimal" or "infeasible".
        cone: "soc" or "pyramid".
        method: "clarabel", "cvxpy" or "qpsolvers:<solver>".
        objective_kind: "norm" or "max_normal".
        external_wrench: (6,) w_ext [N, N m].
        site_names: names of the sites.
        forces: (n, 3) f_i [N] (object frame) or None if infeasible.
        moments: (n,) m_i [N m] about the outward normals (soft fingers) or None.
        normal_forces: (n,) f_n,i [N] or None.
        internal: (n, 3|4) internal part ``(I - G^+ G) x`` of x = (f_i[, m_i]) or None.
        objective: value of J (see the module docstring) or None.
        equilibrium_residual: ``||G x + w_ext||_inf`` [N, N m] of the returned forces.
        cone_violation: largest violation of the cone by the returned forces (<= 0 inside).
        mu: friction coefficient used (``(1 - margin) mu``).
        gamma: torsional friction coefficient [m] or None.
        soft_model: "decoupled", "elliptic" or None.
        edges: pyramid edges k, or None for the SOC.
        certificate: (6,) unit Farkas direction y when infeasible, else None.
        certificate_gap: ``y . w_ext`` (> 0) when infeasible, else None.
        solver_status: the solver's own status string.
        solve_time_s: wall time of the solver call [s].
    """

    status: str
    cone: str
    method: str
    objective_kind: str
    external_wrench: np.ndarray
    site_names: tuple[str, ...]
    forces: np.ndarray | None
    moments: np.ndarray | None
    normal_forces: np.ndarray | None
    internal: np.ndarray | None
    objective: float | None
    equilibrium_residual: float | None
    cone_violation: float | None
    mu: float
    gamma: float | None
    soft_model: str | None
    edges: int | None
    certificate: np.ndarray | None
    certificate_gap: float | None
    solver_status: str
    solve_time_s: float

    def __post_init__(self):
        n = len(self.site_names)
        if np.shape(self.external_wrench) != (6,):
            raise ValueError("external_wrench must have shape (6,)")
        if self.forces is not None and np.shape(self.forces) != (n, 3):
            raise ValueError(f"forces must have shape ({n}, 3)")
        for arr in (
            self.external_wrench,
            self.forces,
            self.moments,
            self.normal_forces,
            self.internal,
            self.certificate,
        ):
            if isinstance(arr, np.ndarray):
                arr.setflags(write=False)

    @classmethod
    def _of(
        cls,
        S: _Setup,
        status: str,
        cone: str,
        method: str,
        solver_status: str,
        t_solve: float,
        edges: int | None,
        **result,
    ) -> ForceSolution:
        """A solution of the problem ``S``: its fields from S and the solver call, plus
        the ``result`` fields."""
        return cls(
            status=status,
            cone=cone,
            method=method,
            objective_kind=S.objective,
            external_wrench=S.w_ext.copy(),
            site_names=S.names,
            mu=S.mu,
            gamma=S.gamma,
            soft_model=S.soft_model,
            edges=edges,
            solver_status=solver_status,
            solve_time_s=t_solve,
            **result,
        )

    @classmethod
    def optimal(
        cls,
        S: _Setup,
        cone: str,
        method: str,
        solver_status: str,
        t_solve: float,
        edges: int | None,
        *,
        forces: np.ndarray,
        moments: np.ndarray | None,
        normal_forces: np.ndarray,
        internal: np.ndarray,
        objective: float,
        equilibrium_residual: float,
        cone_violation: float,
    ) -> ForceSolution:
        """A verified optimum (status "optimal", no certificate)."""
        return cls._of(
            S,
            "optimal",
            cone,
            method,
            solver_status,
            t_solve,
            edges,
            forces=forces,
            moments=moments,
            normal_forces=normal_forces,
            internal=internal,
            objective=objective,
            equilibrium_residual=equilibrium_residual,
            cone_violation=cone_violation,
            certificate=None,
            certificate_gap=None,
        )

    @classmethod
    def infeasible(
        cls,
        S: _Setup,
        cone: str,
        method: str,
        solver_status: str,
        t_solve: float,
        edges: int | None,
        certificate: np.ndarray | None,
    ) -> ForceSolution:
        """An infeasible load (status "infeasible", no forces), with the Farkas direction
        ``certificate`` (normalised here; its gap ``y . w_ext``) or None."""
        gap = None
        if certificate is not None:
            certificate = certificate / np.linalg.norm(certificate)
            gap = float(certificate @ S.w_ext)
        return cls._of(
            S,
            "infeasible",
            cone,
            method,
            solver_status,
            t_solve,
            edges,
            forces=None,
            moments=None,
            normal_forces=None,
            internal=None,
            objective=None,
            equilibrium_residual=None,
            cone_violation=None,
            certificate=certificate,
            certificate_gap=gap,
        )

    @property
    def feasible(self) -> bool:
        """True iff forces were found (status "optimal")."""
        return self.status == "optimal"

    @property
    def max_normal_force(self) -> float | None:
        """``max_i f_n,i`` [N], or None if infeasible."""
        return None if self.normal_forces is None else float(np.max(self.normal_forces))

    def require(self) -> ForceSolution:
        """Return self if feasible, else raise :class:`InfeasibleLoad` (carrying self)."""
        if not self.feasible:
            raise InfeasibleLoad(
                f"no admissible contact forces balance the load {list(self.external_wrench)} "
                f"({self.cone} cone, {self.solver_status})",
                self,
            )
        return self

    def to_json(self) -> dict:
        """The contract's forces block {external_wrench, contacts, cone} plus extras."""
        contacts = []
        if self.forces is not None:
            for i, name in enumerate(self.site_names):
                entry = {
                    "site": name,
                    "force": [float(v) for v in self.forces[i]],
                    "normal_force": float(self.normal_forces[i]),
                }
                if self.moments is not None:
                    entry["moment"] = float(self.moments[i])
                entry["internal"] = [float(v) for v in self.internal[i]]
                contacts.append(entry)
        return {
            "external_wrench": [float(v) for v in self.external_wrench],
            "contacts": contacts,
            "cone": self.cone,
            "status": self.status,
            "feasible": self.feasible,
            "method": self.method,
            "objective_kind": self.objective_kind,
            "objective": self.objective,
            "max_normal_force": self.max_normal_force,
            "equilibrium_residual": self.equilibrium_residual,
            "cone_violation": self.cone_violation,
            "friction": self.mu,
            "torsional_friction": self.gamma,
            "soft_model": self.soft_model,
            "cone_edges": self.edges,
            "certificate": None
            if self.certificate is None
            else [float(v) for v in self.certificate],
            "certificate_gap": self.certificate_gap,
            "solver_status": self.solver_status,
            "solve_time_s": self.solve_time_s,
        }


# --------------------------------------------------------------------------- the problem


@dataclass(frozen=True)
class _Setup:
    """Checked input in contact-frame coordinates (internal)."""

    contacts: Contacts  # the sites
    center: np.ndarray  # (3,) [m]
    w_ext: np.ndarray  # (6,) [N, N m]
    mu: float  # effective friction coefficient
    gamma: float | None  # [m]
    soft_model: str | None
    objective: str
    weights: np.ndarray  # (n,)
    names: tuple[str, ...]
    G: np.ndarray  # (6, d n) unscaled grasp matrix on x = (f_i[, m_i])
    T: np.ndarray  # (d n, d n) block-diagonal frame change x = T y, y = (f_n, a, b[, m])
    d: int  # 3 hard, 4 soft

    @property
    def n(self) -> int:
        return self.contacts.n

    @property
    def positions(self) -> np.ndarray:
        return self.contacts.positions  # (n, 3) [m]

    @property
    def normals(self) -> np.ndarray:
        return self.contacts.normals  # (n, 3)

    @property
    def t1(self) -> np.ndarray:
        return self.contacts.t1  # (n, 3)

    @property
    def t2(self) -> np.ndarray:
        return self.contacts.t2  # (n, 3)

    @property
    def scale(self) -> float:
        return max(1.0, float(np.abs(self.w_ext).max()))


def _setup(
    contacts, mu, center, w_ext, objective, weights, margin, gamma, soft_model, names
) -> _Setup:
    if not isinstance(contacts, Contacts):
        raise InputError("sites", "a dexqp.grasp.contact.Contacts", type(contacts).__name__)
    ortho = contacts.orthonormality_error()
    if ortho > 1e-6:
        raise InputError("sites", "orthonormal (normal, t1, t2) frames", f"error {ortho:.2e}")
    if not np.isfinite(mu) or mu <= 0:
        raise InputError("friction", "a finite number > 0", mu)
    if not np.isfinite(margin) or not 0.0 <= margin < 1.0:
        raise InputError("margin", "a safety margin in [0, 1)", margin)
    if objective not in OBJECTIVES:
        raise InputError("objective", f"one of {list(OBJECTIVES)}", objective)
    w = np.asarray(w_ext, dtype=float).reshape(-1)
    if w.shape != (6,) or not np.all(np.isfinite(w)):
        raise InputError("external_wrench", "six finite numbers [N, N m]", w_ext)
    c = np.asarray(center, dtype=float).reshape(3)
    n = contacts.n
    wts = np.ones(n) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if wts.shape != (n,) or not np.all(np.isfinite(wts)) or np.any(wts <= 0):
        raise InputError("weights", f"{n} finite weights > 0", weights)
    if gamma is not None:
        gamma = check_gamma(gamma)
        if soft_model not in SOFT_MODELS:
            raise InputError("soft_model", f"one of {list(SOFT_MODELS)}", soft_model)
    else:
        soft_model = None
    if names is None:
        names = tuple(f"site{i}" for i in range(n))
    names = tuple(str(s) for s in names)
    if len(names) != n:
        raise InputError("sites", f"{n} site names", names)
    d = 3 if gamma is None else 4
    G = contacts.grasp_matrix(c, 1.0, soft=gamma is not None)  # (6, d n)
    frames = contacts.frames  # (n, 3, 3) columns -n, t1, t2
    T = np.zeros((d * n, d * n))
    for i in range(n):
        T[d * i : d * i + 3, d * i : d * i + 3] = frames[i]
        if d == 4:
            T[d * i + 3, d * i + 3] = 1.0
    return _Setup(
        contacts,
        c,
        w,
        float((1.0 - margin) * mu),
        gamma,
        soft_model,
        objective,
        wts,
        names,
        G,
        T,
        d,
    )


def _finish(
    S: _Setup,
    x: np.ndarray,
    cone: str,
    method: str,
    status: str,
    t_solve: float,
    edges: int | None,
    violation: float,
) -> ForceSolution:
    """Internal forces, objective and the final check of a polished x (d n,)."""
    d, n = S.d, S.n
    residual = float(np.abs(S.G @ x + S.w_ext).max())
    if residual > TOL * S.scale or violation > TOL * S.scale:
        raise SolverFailure(
            f"{method}: returned forces violate equilibrium ({residual:.2e}) or the "
            f"{cone} cone ({violation:.2e}) beyond tol {TOL * S.scale:.1e}"
        )
    X = x.reshape(n, d)
    forces = X[:, :3].copy()  # (n, 3) [N]
    moments = X[:, 3].copy() if d == 4 else None  # (n,) [N m]
    fn = -np.einsum("ij,ij->i", forces, S.normals)  # (n,) [N]
    Gp = np.linalg.pinv(S.G)  # (d n, 6)
    internal = (x - Gp @ (S.G @ x)).reshape(n, d)
    if S.objective == "norm":
        obj = float(np.sum(S.weights * np.sum(forces**2, axis=1)))
        if moments is not None:
            obj += float(np.sum(S.weights * (moments / S.gamma) ** 2))
    else:
        obj = float(fn.max())
    return ForceSolution.optimal(
        S,
        cone,
        method,
        status,
        t_solve,
        edges,
        forces=forces,
        moments=moments,
        normal_forces=fn,
        internal=internal,
        objective=obj,
        equilibrium_residual=residual,
        cone_violation=float(violation),
    )


def _infeasible(
    S: _Setup,
    cone: str,
    method: str,
    status: str,
    t_solve: float,
    edges: int | None,
    y: np.ndarray | None,
) -> ForceSolution:
    """The infeasible result with the (verified) Farkas direction ``y`` or None."""
    return ForceSolution.infeasible(S, cone, method, status, t_solve, edges, y)


# --------------------------------------------------------------------------- SOC model


def _soc_violation(S: _Setup, y: np.ndarray) -> float:
    """Largest violation of the SOC (and soft-finger) constraints by frame coordinates y."""
    Y = y.reshape(S.n, S.d)
    fn, ft = Y[:, 0], np.linalg.norm(Y[:, 1:3], axis=1)
    v = ft - S.mu * fn  # (n,) [N]
    if S.d == 4:
        m = Y[:, 3]
        if S.soft_model == "decoupled":
            v = np.maximum(v, np.abs(m) - S.gamma * fn)
        else:  # elliptic, written in newtons: ||(a, b, mu m / gamma)|| <= mu f_n
            v = np.linalg.norm(np.column_stack([Y[:, 1:3], S.mu * m / S.gamma]), axis=1)
            v = v - S.mu * fn
    return float(max(v.max(), -fn.min()))


def _dual_cone_violation(S: _Setup, y6: np.ndarray) -> float:
    """How far ``G_frame^T y`` is from the dual of the contact cones (<= 0: a certificate)."""
    g = ((S.G @ S.T).T @ y6).reshape(S.n, S.d)  # (n, d) in frame coordinates
    gn, gt = g[:, 0], np.linalg.norm(g[:, 1:3], axis=1)
    if S.d == 3:
        low = gn - S.mu * gt  # min over f_n = 1 of g . y
    elif S.soft_model == "decoupled":
        low = gn - S.mu * gt - S.gamma * np.abs(g[:, 3])
    else:
        low = gn - np.linalg.norm(np.column_stack([S.mu * g[:, 1:3], S.gamma * g[:, 3]]), axis=1)
    return float(max(0.0, -low.min()))


def _valid_certificate(S: _Setup, y: np.ndarray | None, dual_violation) -> np.ndarray | None:
    if y is None or not np.all(np.isfinite(y)) or np.linalg.norm(y) == 0:
        return None
    y = y / np.linalg.norm(y)
    if y @ S.w_ext > 1e-9 * S.scale and dual_violation(y) <= 1e-7:
        return y
    return None


def _polish_soc(S: _Setup, y: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-norm equality correction in frame coordinates; returns (x, cone violation)."""
    A = S.G @ S.T  # (6, d n)
    Ap = np.linalg.pinv(A)
    for _ in range(3):
        y = y - Ap @ (A @ y + S.w_ext)
    return S.T @ y, _soc_violation(S, y)


def _soc_blocks(S: _Setup):
    """Cone rows of the SOC problem in clarabel form ``s = b - A y``, per contact."""
    d, n = S.d, S.n
    nonneg, socs = [], []
    for i in range(n):
        o = d * i
        # Coulomb cone: s = (mu f_n, a, b) in SOC(3)
        rows = np.zeros((3, d * n))
        rows[0, o] = -S.mu
        rows[1, o + 1] = -1.0
        rows[2, o + 2] = -1.0
        if d == 4 and S.soft_model == "elliptic":
            # s = (mu gamma f_n, gamma a, gamma b, mu m) in SOC(4)
            rows = np.zeros((4, d * n))
            rows[0, o] = -S.mu * S.gamma
            rows[1, o + 1] = -S.gamma
            rows[2, o + 2] = -S.gamma
            rows[3, o + 3] = -S.mu
        socs.append(rows)
        if d == 4 and S.soft_model == "decoupled":
            # s = (gamma f_n - m, gamma f_n + m) >= 0
            lin = np.zeros((2, d * n))
            lin[0, o], lin[0, o + 3] = -S.gamma, 1.0
            lin[1, o], lin[1, o + 3] = -S.gamma, -1.0
            nonneg.append(lin)
    return nonneg, socs


def _objective_diag(S: _Setup) -> np.ndarray:
    """Diagonal of J's Hessian/2 in frame coordinates (|f|^2 = f_n^2 + a^2 + b^2)."""
    per = np.ones((S.n, S.d)) * S.weights[:, None]
    if S.d == 4:
        per[:, 3] = S.weights / S.gamma**2
    return per.reshape(-1)


def _clarabel_settings(verbose: bool = False):
    st = clarabel.DefaultSettings()
    st.verbose = verbose
    st.tol_gap_abs = 1e-12
    st.tol_gap_rel = 1e-12
    st.tol_feas = 1e-10
    st.tol_ktratio = 1e-8
    return st


def _solve_soc_clarabel(S: _Setup):
    d, n = S.d, S.n
    nv = d * n + (1 if S.objective == "max_normal" else 0)
    pad = nv - d * n

    def widen(M):
        return np.hstack([M, np.zeros((M.shape[0], pad))]) if pad else M

    A_eq = widen(S.G @ S.T)  # (6, nv): G T y = -w_ext
    nonneg, socs = _soc_blocks(S)
    nonneg = [widen(M) for M in nonneg]
    if S.objective == "max_normal":
        lin = np.zeros((n, nv))  # s = t - f_n,i >= 0
        lin[np.arange(n), d * np.arange(n)] = 1.0
        lin[:, -1] = -1.0
        nonneg.append(lin)
        P = sparse.csc_matrix((nv, nv))
        q = np.zeros(nv)
        q[-1] = 1.0
    else:
        P = sparse.diags(2.0 * _objective_diag(S)).tocsc()
        q = np.zeros(nv)
    socs = [widen(M) for M in socs]
    blocks = [A_eq] + nonneg + socs
    A = sparse.csc_matrix(np.vstack(blocks))
    b = np.zeros(A.shape[0])
    b[:6] = -S.w_ext
    cones = [clarabel.ZeroConeT(6)]
    n_lin = sum(M.shape[0] for M in nonneg)
    if n_lin:
        cones.append(clarabel.NonnegativeConeT(n_lin))
    cones += [clarabel.SecondOrderConeT(M.shape[0]) for M in socs]
    t0 = time.perf_counter()
    sol = clarabel.DefaultSolver(P, q, A, b, cones, _clarabel_settings()).solve()
    dt = time.perf_counter() - t0
    return sol, dt


def _solve_soc_cvxpy(S: _Setup, solver: str = "CLARABEL"):
    import cvxpy as cp

    d, n = S.d, S.n
    y = cp.Variable(d * n)
    eq = (S.G @ S.T) @ y == -S.w_ext
    cons = [eq]
    for i in range(n):
        o = d * i
        if d == 4 and S.soft_model == "elliptic":
            cons.append(
                cp.SOC(
                    S.mu * S.gamma * y[o],
                    cp.hstack([S.gamma * y[o + 1], S.gamma * y[o + 2], S.mu * y[o + 3]]),
                )
            )
        else:
            cons.append(cp.SOC(S.mu * y[o], y[o + 1 : o + 3]))
        if d == 4 and S.soft_model == "decoupled":
            cons.append(cp.abs(y[o + 3]) <= S.gamma * y[o])
    if S.objective == "max_normal":
        obj = cp.Minimize(cp.max(y[0::d]))
    else:
        obj = cp.Minimize(cp.sum(cp.multiply(_objective_diag(S), cp.square(y))))
    prob = cp.Problem(obj, cons)
    opts = {}
    if solver.upper() == "CLARABEL":
        opts = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-10}
    t0 = time.perf_counter()
    prob.solve(solver=solver, **opts)
    dt = time.perf_counter() - t0
    return prob, y, eq, dt


def optimize_forces_soc(
    contacts: Contacts,
    mu: float,
    center,
    w_ext,
    *,
    method: str = "clarabel",
    objective: str = "norm",
    weights=None,
    margin: float = 0.0,
    gamma: float | None = None,
    soft_model: str = "decoupled",
    names=None,
    cvxpy_solver: str = "CLARABEL",
) -> ForceSolution:
    """Optimal contact forces in the exact (second-order) friction cone.

    ``min J(x)  s.t.  G x + w_ext = 0,  ||f_t,i|| <= (1 - margin) mu f_n,i`` (+ soft-finger
    torsion), see the module docstring for J, G and the soft models.

    Args:
        contacts: the sites (:class:`dexqp.grasp.contact.Contacts`), with orthonormal
            (n, t1, t2) frames.
        mu: friction coefficient (> 0).
        center: (3,) c [m], the point the torques of ``w_ext`` are taken about.
        w_ext: (6,) external wrench [N, N m] (not scaled by rho).
        method: "clarabel" (direct conic form) or "cvxpy".
        objective: "norm" or "max_normal".
        weights: (n,) per-site weights w_i of the "norm" objective (default ones).
        margin: safety margin in [0, 1): the cone uses ``(1 - margin) mu``.
        gamma: soft-finger torsional friction coefficient [m], None for hard contacts.
        soft_model: "decoupled" or "elliptic" (only with gamma).
        names: site names (default "site0", ...).
        cvxpy_solver: the solver cvxpy calls (method "cvxpy").

    Returns:
        :class:`ForceSolution` ("optimal", verified to 1e-8; or "infeasible" with a certificate).

    Raises:
        SolverFailure: the solver failed, or its answer does not pass the check.
    """
    S = _setup(contacts, mu, center, w_ext, objective, weights, margin, gamma, soft_model, names)
    dn = S.d * S.n
    if method == "clarabel":
        sol, dt = _solve_soc_clarabel(S)
        status = str(sol.status)
        if sol.status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
            x, viol = _polish_soc(S, np.array(sol.x)[:dn])
            return _finish(S, x, "soc", method, status, dt, None, viol)
        if sol.status in (
            clarabel.SolverStatus.PrimalInfeasible,
            clarabel.SolverStatus.AlmostPrimalInfeasible,
        ):
            z = np.array(sol.z)[:6]
            y = _valid_certificate(S, z, lambda v: _dual_cone_violation(S, v))
            if y is None and sol.status == clarabel.SolverStatus.AlmostPrimalInfeasible:
                raise SolverFailure(f"clarabel: {status} without a valid certificate")
            return _infeasible(S, "soc", method, status, dt, None, y)
        raise SolverFailure(f"clarabel: no solution ({status})")
    if method == "cvxpy":
        import cvxpy as cp

        prob, yv, eq, dt = _solve_soc_cvxpy(S, cvxpy_solver)
        status = str(prob.status)
        if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            x, viol = _polish_soc(S, np.asarray(yv.value, dtype=float))
            return _finish(S, x, "soc", f"cvxpy:{cvxpy_solver}", status, dt, None, viol)
        if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            y = None
            if eq.dual_value is not None:
                dv = np.asarray(eq.dual_value, dtype=float).reshape(-1)
                for sgn in (1.0, -1.0):  # cvxpy's sign convention for the ray varies
                    y = _valid_certificate(S, sgn * dv, lambda v: _dual_cone_violation(S, v))
                    if y is not None:
                        break
            return _infeasible(S, "soc", f"cvxpy:{cvxpy_solver}", status, dt, None, y)
        raise SolverFailure(f"cvxpy ({cvxpy_solver}): no solution ({status})")
    raise InputError("method", "'clarabel' or 'cvxpy'", method)


# --------------------------------------------------------------------------- pyramid model


def _generators(S: _Setup, k: int) -> np.ndarray:
    """(n, m, d) generators in x coordinates: edges f_ij (hard) or (f_ij, +-gamma) (soft)."""
    if S.gamma is None:
        return S.contacts.edges(S.mu, k)  # (n, k, 3)
    return soft_generators(S.normals, S.t1, S.t2, S.mu, k, S.gamma)  # (n, 2k, 4)


def _farkas_lp(A: np.ndarray, w: np.ndarray) -> np.ndarray | None:
    """y maximising ``y . w`` with ``A^T y >= 0``, ``|y|_inf <= 1`` (None if the max is ~0)."""
    res = linprog(
        -w,
        A_ub=-A.T,
        b_ub=np.zeros(A.shape[1]),
        bounds=[(-1.0, 1.0)] * 6,
        method="highs",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    )
    if res.status != 0 or -res.fun <= 1e-9 * max(1.0, float(np.abs(w).max())):
        return None
    return res.x


def optimize_forces_pyramid(
    contacts: Contacts,
    mu: float,
    center,
    w_ext,
    *,
    k: int = 8,
    objective: str = "norm",
    weights=None,
    margin: float = 0.0,
    gamma: float | None = None,
    names=None,
    solver: str = "clarabel",
    solver_options: dict | None = None,
) -> ForceSolution:
    """Optimal contact forces in the linearised friction pyramid (a QP through the gateway).

    ``f_i = sum_j lam_ij f_ij`` (soft: ``(f_i, m_i) = sum lam_ij^s (f_ij, s gamma)``),
    ``lam >= 0``, ``G x + w_ext = 0``, minimising J (module docstring) over ``lam``:
    ``J = lam^T E^T D E lam`` with E the generator matrix, D the weights.

    Args:
        contacts, mu, center, w_ext, objective, weights, margin, gamma, names: as
            :func:`optimize_forces_soc` (soft fingers use the decoupled model).
        k: pyramid edges (>= 3).
        solver: QP backend (the objective is only positive semi-definite in lam:
            clarabel, osqp, proxqp, piqp, scs accept that; quadprog does not).
        solver_options: keyword options for the backend in its own names, over those of
            ``dexqp.solvers.TOLERANCES["forces"]``.

    Returns:
        :class:`ForceSolution` (cone "pyramid").
    """
    S = _setup(contacts, mu, center, w_ext, objective, weights, margin, gamma, "decoupled", names)
    gens = _generators(S, k)  # (n, m, d)
    n, m, d = gens.shape
    E = np.zeros((n * d, n * m))  # x = E lam
    for i in range(n):
        E[d * i : d * (i + 1), m * i : m * (i + 1)] = gens[i].T
    A = S.G @ E  # (6, n m): wrench of each generator
    nl = n * m
    extra = 1 if objective == "max_normal" else 0
    nv = nl + extra
    A_eq = np.hstack([A, np.zeros((6, extra))])
    lb = np.zeros(nv)
    if extra:
        lb[-1] = -np.inf
        # f_n,i = sum_j lam_ij (every generator has unit normal component) <= t
        Gin = np.zeros((n, nv))
        for i in range(n):
            Gin[i, m * i : m * (i + 1)] = 1.0
        Gin[:, -1] = -1.0
        h = np.zeros(n)
        P = sparse.csc_matrix((nv, nv))
        q = np.zeros(nv)
        q[-1] = 1.0
    else:
        Gin = h = None
        Dw = np.repeat(S.weights, d).astype(float)  # |f|^2 weights, x coordinates
        if d == 4:
            Dw[3::4] = S.weights / S.gamma**2
        P = sparse.csc_matrix(2.0 * (E.T * Dw) @ E)
        q = np.zeros(nv)
    method = f"qpsolvers:{solver}"
    try:
        res = solve_qp(
            P,
            q,
            None if Gin is None else sparse.csc_matrix(Gin),
            h,
            lb,
            None,
            solver,
            tol=TOLERANCES["forces"],
            purpose="forces",
            A=sparse.csc_matrix(A_eq),
            b=-S.w_ext,
            options=solver_options,
        )
    except SolverFailure as exc:  # infeasible load (or a failed backend): look for a certificate
        status, dt = str(exc), 0.0
    else:
        lam = np.maximum(res.x[:nl], 0.0)
        Ap = np.linalg.pinv(A)
        for _ in range(100):  # alternate: least-norm equality correction, clip lam >= 0
            r = A @ lam + S.w_ext
            if np.abs(r).max() <= 1e-13 * S.scale:
                break
            lam = np.maximum(lam - Ap @ r, 0.0)
        x = E @ lam
        return _finish(
            S, x, "pyramid", method, res.status, res.solve_time_s, k, float(-lam.min())
        )  # <= 0
    y = _farkas_lp(A, S.w_ext)
    if y is None:
        raise SolverFailure(f"{method}: no solution ({status}) and no infeasibility certificate")
    return _infeasible(S, "pyramid", method, f"{status}; farkas LP certificate", dt, k, y)


def optimize_forces(
    contacts: Contacts, mu: float, center, w_ext, *, cone: str = "soc", **options
) -> ForceSolution:
    """Dispatch to :func:`optimize_forces_soc` (cone "soc") or the pyramid QP ("pyramid")."""
    if cone == "soc":
        return optimize_forces_soc(contacts, mu, center, w_ext, **options)
    if cone == "pyramid":
        return optimize_forces_pyramid(contacts, mu, center, w_ext, **options)
    raise InputError("cone", "'soc' or 'pyramid'", cone)


# --------------------------------------------------------------------------- hand torques


@dataclass(frozen=True)
class JointTorques:
    """Joint torques that press the fingertips with given forces.

    Attributes:
        torques: per finger, (m_f,) ``tau_f = J_f^T f_f`` [N m] (or [N] for prismatic joints).
        within_limits: True iff ``|tau_f| <= effort_f`` for every joint with a limit.
        max_ratio: ``max |tau| / effort`` over the joints with a limit (0 if none).
    """

    torques: tuple[np.ndarray, ...]
    within_limits: bool
    max_ratio: float


def joint_torques(jacobians, forces, effort=None) -> JointTorques:
    """``tau_f = J_f^T f_f`` for each finger, checked against ``|tau| <= effort``.

    Static: a fingertip that exerts the force ``f_f`` [N] on the object (object frame) needs
    the joint torques ``J_f^T f_f``, with ``J_f`` (3, m_f) the fingertip position Jacobian
    (rows linear, object frame; ``v_tip = J_f dq``). Gravity of the hand is not included.

    Args:
        jacobians: sequence of (3, m_f) arrays, one per finger in contact.
        forces: (n_f, 3) fingertip forces on the object [N] (e.g. ForceSolution.forces rows).
        effort: sequence of (m_f,) joint effort limits (URDF ``effort``), or None;
            ``inf`` or ``nan`` entries mean no limit.

    Returns:
        :class:`JointTorques`.
    """
    F = np.asarray(forces, dtype=float).reshape(-1, 3)
    jac = [np.asarray(J, dtype=float) for J in jacobians]
    if len(jac) != F.shape[0] or any(J.ndim != 2 or J.shape[0] != 3 for J in jac):
        raise InputError(
            "jacobians", f"{F.shape[0]} arrays of shape (3, m)", [J.shape for J in jac]
        )
    taus = tuple(J.T @ f for J, f in zip(jac, F, strict=True))
    ratio = 0.0
    ok = True
    if effort is not None:
        eff = [np.asarray(e, dtype=float).reshape(-1) for e in effort]
        if len(eff) != len(taus) or any(e.shape != t.shape for e, t in zip(eff, taus, strict=True)):
            raise InputError(
                "effort",
                "one effort vector per finger, one entry per joint",
                [e.shape for e in eff],
            )
        for t, e in zip(taus, eff, strict=True):
            lim = np.isfinite(e)
            if np.any(e[lim] < 0):
                raise InputError("effort", "limits >= 0", e)
            if np.any(lim):
                with np.errstate(divide="ignore", invalid="ignore"):
                    r = np.where(
                        e[lim] > 0,
                        np.abs(t[lim]) / e[lim],
                        np.where(np.abs(t[lim]) > 0, np.inf, 0.0),
                    )
                ratio = max(ratio, float(r.max()))
                ok = ok and bool(np.all(np.abs(t[lim]) <= e[lim] * (1 + 1e-12)))
    return JointTorques(torques=taus, within_limits=ok, max_ratio=ratio)
