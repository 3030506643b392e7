"""One migration step as a QP over the free sites' tangent displacements.

Variables (``support`` formulation): ``y = ds / rho`` (2 per free site,
dimensionless; ``ds = (du, dv)`` [m] along (t1, t2)) and slacks ``sigma`` (12)
for the twelve deficiencies. For direction ``d_j`` (+-e of each DOF) and site i
let ``a_ij`` be the edge that attains ``h_ij = max(0, max_k d_j . w_ik)``; the
linearised support is

    h_j(y) = sum_i h_ij + sum_{i free, h_ij > 0} rho (d_j . dW_{i a_ij}) y_i

and the QP is

    min   sum_j w_j sigma_j^2 + lambda_reg |y|^2
    s.t.  sigma_j >= t_j + margin - h_j(y),   sigma >= 0,   |y|_inf <= Delta / rho

Why this is the right convex model. ``t_j - h_j`` is concave minus convex:
``h_ij(s)`` is a maximum of smooth functions, convex in the linearisation. Keeping
only the active piece replaces ``h_ij`` by a lower bound that is exact at
``y = 0`` (the convex-concave procedure): the QP's objective majorises the
linearised deficiency, so its decrease is a decrease of the model, and every
QP is 14 to 20 variables and 12 rows. The piece ``max(0, .)`` is kept at 0 when
the zero vertex is active, again a lower bound.

The ``forces`` formulation makes the friction pyramid explicit: for every
direction and site, edge weights ``lambda_ijk >= 0`` with ``sum_k lambda_ijk <= 1``
(a contact force in the pyramid with normal force <= 1) realise

    h_j(y, lambda) = sum_i sum_k lambda_ijk d_j . w_ik + sum_{i free} rho (d_j . dW_{i a_ij}) y_i

linearised about the current optimal forces (the bilinear term ``lambda dW y`` is
dropped). Since the active edge already maximises ``d_j . w_ik``, this model is
never above the ``support`` one and equals it at ``lambda = e_{a_ij}``: it steps
the same at a far larger QP (12 n k extra variables). ``benchmarks/`` measures
both; ``support`` is the default for that reason.

Fixed sites contribute their current supports and have no variables.

With a hand (:mod:`dexqp.hand.setup`) the hand's tangent displacement joins the
variables after y, with its least-squares terms ``|A [y ; u] - b|^2`` (fingertips
follow sites, manipulability error, damping), bounds (joint limits) and rows
(torque limits). Two options serve the hand's superposition: ``linear_weight``
(kappa) adds ``kappa sum_j w_j sigma_j``, an exact penalty that keeps the task's
deficiencies at zero against the hand's terms, and ``keep_met`` bounds
``sigma_j <= t_j + margin - min(h_j, t_j + 10 margin)`` once the task is met, so that
no support falls below its value or ``t_j + 10 margin`` while the hand's terms improve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexqp.grasp.wrench_set import DIRECTIONS
from dexqp.solvers import QPResult, solve_with_policy


@dataclass(frozen=True)
class StepProblem:
    """``min 1/2 x^T P x + q^T x  s.t.  G x <= h, lb <= x <= ub`` with x = [y ; lambda ; sigma].

    Attributes:
        P, q, G, h, lb, ub: the QP data (dense).
        F: (m, nx) cost factor with ``P = F^T F``, so ``1/2 x^T P x = 1/2 |F x|^2`` (the
            form a parametrised cvxpy problem needs).
        n_free: number of free sites (y has 2 n_free entries).
        n_lambda: number of force variables (0 for the ``support`` formulation).
        rho: torque scale [m] (``ds = rho y``).
        base: (12,) current supports h_j [N].
        slope: (12, 2 n_free) d h_j / d y (active pieces).
        thresholds, weights: (12,) t_j [N] and w_j.
        margin: the QP aims at t_j + margin [N].
        formulation: "support" or "forces".
        nv: number of hand tangent variables dq (after y in x; 0 without a hand).
        hand_A, hand_b: the hand's least-squares terms ``|A [y ; u] - b|^2``, or None.
        hand_scale: (nv,) ``dq = hand_scale * u``, or None.
        linear_weight: kappa of the linear slack cost ``kappa sum_j w_j sigma_j``.
    """

    P: np.ndarray
    F: np.ndarray
    q: np.ndarray
    G: np.ndarray
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    n_free: int
    n_lambda: int
    rho: float
    base: np.ndarray
    slope: np.ndarray
    thresholds: np.ndarray
    weights: np.ndarray
    margin: float
    formulation: str
    nv: int = 0
    hand_A: np.ndarray | None = None
    hand_b: np.ndarray | None = None
    hand_scale: np.ndarray | None = None
    linear_weight: float = 0.0

    def displacements(self, x: np.ndarray) -> np.ndarray:
        """(n_free, 2) tangent displacements ds [m] from a QP solution x."""
        return self.rho * x[: 2 * self.n_free].reshape(self.n_free, 2)

    def joint_step(self, x: np.ndarray) -> np.ndarray:
        """(nv,) the hand's tangent displacement ``dq = scale * u`` from a QP solution x."""
        return self.hand_scale * x[2 * self.n_free : 2 * self.n_free + self.nv]

    def predicted_objective(self, ds: np.ndarray, dq: np.ndarray | None = None) -> float:
        """The model of the merit at ds (n_free, 2) [m] (and dq):
        ``sum_j w_j max(0, t_j - h_j(ds / rho))^2 + |A [y ; dq] - b|^2`` (no margin,
        no regularisation)."""
        y = np.asarray(ds, dtype=float).reshape(-1) / self.rho
        delta = np.maximum(0.0, self.thresholds - self.base - self.slope @ y)
        value = float(self.weights @ delta**2) + self.linear_weight * float(self.weights @ delta)
        if self.hand_A is not None:
            u = np.zeros(self.nv) if dq is None else np.asarray(dq) / self.hand_scale
            z = np.concatenate([y, u])
            e = self.hand_A @ z - self.hand_b
            value += float(e @ e)
        return value


def build_step(
    W: np.ndarray,
    dW: np.ndarray,
    free: np.ndarray,
    thresholds: np.ndarray,
    weights: np.ndarray,
    rho: float,
    radius: float,
    margin: float,
    regularization: float,
    formulation: str = "support",
    hand=None,
    linear_weight: float = 0.0,
    keep_met: bool = False,
) -> StepProblem:
    """Assemble the step QP (see the module docstring).

    Args:
        W: (n, k, 6) primitive wrenches; dW: (n, k, 6, 2) their derivatives [N/m].
        free: (n,) bool, the sites that may move.
        thresholds, weights: (12,) t_j [N] and w_j.
        rho: torque scale [m]; radius: trust-region radius Delta [m].
        margin: [N]; regularization: lambda_reg.
        hand: :class:`dexqp.hand.setup.HandBlocks` (joint displacements join the
            variables after y) or None.
        linear_weight: kappa, adds ``kappa sum_j w_j sigma_j`` (an exact penalty: it keeps
            the deficiencies at exactly zero against the hand's terms).
        keep_met: the task is met now: bound ``sigma_j <= t_j + margin - min(h_j, t_j +
            10 margin)``, so that in the model no support falls below its current value or
            ``t_j + 10 margin`` (the task stays met) while the hand's terms are improved.
    """
    n, k = W.shape[:2]
    free = np.asarray(free, dtype=bool)
    idx = np.flatnonzero(free)
    nf = idx.size
    proj = np.einsum("jd,nkd->jnk", DIRECTIONS, W)  # (12, n, k)
    active = proj.argmax(axis=2)  # (12, n)
    hij = np.maximum(np.take_along_axis(proj, active[..., None], axis=2)[..., 0], 0.0)  # (12, n)
    base = hij.sum(axis=1)  # (12,)
    # gradients of the active pieces of the free sites: rho d_j . dW[i, a_ij]  -> (12, nf, 2)
    dWa = dW[idx[None, :], active[:, idx]]  # (12, nf, 6, 2)
    grad = rho * np.einsum("jd,jida->jia", DIRECTIONS, dWa)
    grad[hij[:, idx] <= 0.0] = 0.0
    slope = grad.reshape(12, 2 * nf)

    n_lam = 12 * n * k if formulation == "forces" else 0
    nv = 0 if hand is None else hand.nv
    nz = 2 * nf + nv  # [y ; dq]
    nx = nz + n_lam + 12
    # cost factor rows: regularisation of y, the slacks, then the hand's |A z - b|^2
    p_diag = np.zeros(nx)
    p_diag[: 2 * nf] = 2.0 * regularization
    p_diag[nx - 12 :] = 2.0 * np.asarray(weights, dtype=float)
    F = np.diag(np.sqrt(p_diag))
    q = np.zeros(nx)
    if hand is not None:
        Fh = np.zeros((hand.A.shape[0], nx))
        Fh[:, :nz] = np.sqrt(2.0) * hand.A
        F = np.vstack([F, Fh])
        q[:nz] = -2.0 * hand.A.T @ hand.b
    q[nx - 12 :] += linear_weight * np.asarray(weights, dtype=float)
    P = F.T @ F
    y_box = np.full(2 * nf, radius / rho)
    lb = np.concatenate(
        [-y_box, np.zeros(0) if hand is None else hand.lb, np.zeros(n_lam), np.zeros(12)]
    )
    t = np.asarray(thresholds, dtype=float)
    sigma_ub = np.full(12, np.inf)
    if keep_met:
        sigma_ub = np.maximum(t + margin - np.minimum(base, t + 10.0 * margin), 0.0)
    ub = np.concatenate(
        [y_box, np.zeros(0) if hand is None else hand.ub, np.full(n_lam, np.inf), sigma_ub]
    )
    # rows: -slope y - [lambda terms] - sigma <= -(t + margin - constant part)
    G1 = np.zeros((12, nx))
    G1[:, : 2 * nf] = -slope
    G1[:, nx - 12 :] = -np.eye(12)
    if formulation == "forces":
        # lambda index (j, i, kk) -> nz + (j n + i) k + kk
        for j in range(12):
            cols = nz + (j * n + np.arange(n)[:, None]) * k + np.arange(k)[None, :]
            G1[j, cols.ravel()] = -proj[j].ravel()
        h1 = -(np.asarray(thresholds) + margin)
        # sum_k lambda_ijk <= 1
        G2 = np.zeros((12 * n, nx))
        rows = np.repeat(np.arange(12 * n), k)
        G2[rows, nz + np.arange(n_lam)] = 1.0
        blocks, rhs = [G1, G2], [h1, np.ones(12 * n)]
    else:
        blocks, rhs = [G1], [-(np.asarray(thresholds) + margin - base)]
    if hand is not None and hand.C.shape[0]:
        Gc = np.zeros((hand.C.shape[0], nx))
        Gc[:, :nz] = hand.C
        blocks.append(Gc)
        rhs.append(hand.d)
    G = np.vstack(blocks)
    h = np.concatenate(rhs)
    return StepProblem(
        P=P,
        F=F,
        q=q,
        G=G,
        h=h,
        lb=lb,
        ub=ub,
        n_free=nf,
        n_lambda=n_lam,
        rho=rho,
        base=base,
        slope=slope,
        thresholds=np.asarray(thresholds, dtype=float),
        weights=np.asarray(weights, dtype=float),
        margin=margin,
        formulation=formulation,
        nv=nv,
        hand_A=None if hand is None else hand.A,
        hand_b=None if hand is None else hand.b,
        hand_scale=None if hand is None else hand.scale,
        linear_weight=linear_weight,
    )


def solve_step(
    problem: StepProblem,
    solver: str,
    fallback: str | None = None,
    initvals: np.ndarray | None = None,
) -> tuple[np.ndarray, QPResult]:
    """Solve the step QP; returns ds (n_free, 2) [m] and the backend's result
    (``problem.joint_step(result.x)`` is the hand's dq).

    Args:
        solver: the backend; fallback: a second backend tried when the first fails.
        initvals: a warm start (the previous step's x), used by backends that can.

    Raises :class:`dexqp.errors.SolverFailure` when the backend (and the fallback) fail.
    """
    if initvals is not None and np.shape(initvals) != problem.q.shape:
        initvals = None
    res = solve_with_policy(
        problem.P,
        problem.q,
        problem.G,
        problem.h,
        problem.lb,
        problem.ub,
        solver,
        fallback,
        initvals=initvals,
        F=problem.F,
    )
    ds = problem.displacements(res.x)
    # the box is a hard bound: clip the backend's tolerance-level overshoot
    bound = problem.ub[: 2 * problem.n_free].reshape(-1, 2) * problem.rho
    return np.clip(ds, -bound, bound), res
