"""The terms of the step QP: each task or limit contributes its part, the step adds them.

The step's variable is ``x = [y ; u ; lambda ; sigma]`` (:class:`StepLayout`):

    y      (2 n_free)   y = ds / rho, the free sites' tangent displacements (dimensionless)
    u      (nv)         u = dq / scale, the hand's tangent displacement (palm twist and
                        joint steps; scale = rho [m] for the palm translation, 1 elsewhere)
    lambda (D n k)      pyramid edge weights (``forces`` formulation only)
    sigma  (D)          slacks of the deficiencies of the task's D directions [N]
                        (D = 12, the axes, unless the task asks for more directions;
                        with ``planner.objective = "paper_residual"`` D = 4 r, the
                        deficiencies along +-b of E(T+) and E(T-), :class:`PaperResidual`)
    sigma_e (0 or 1)    the slack of the epsilon deficiency (``task.min_epsilon > 0``) [N]
    sigma_h (0 or 1)    the slack of the passive-hold deficiency (:class:`HoldMargin`,
                        only while the thresholds are met and the hold is not) [N per N]

and ``z = [y ; u]`` the motion variables. A term's :class:`Contribution` may hold

    diagonal  (nx,)      adds 1/2 sum_i diagonal_i x_i^2 to the objective
    linear    (nx,)      adds linear . x
    A, b      (r, nz)    adds |A z - b|^2 (least-squares rows over z)
    G, h      (m, nx)    rows G x <= h
    lb, ub    (nx,)      bounds (intersected with the other terms')

and :func:`dexqp.planning.step.build_step` stacks them in the order of the terms: the
least-squares rows as the cost factor ``F = [diag(sqrt(diagonal)) ; sqrt(2) A]`` with
``P = F^T F`` and ``q = -2 A^T b + linear``, the rows in turn, the bounds intersected.

Every term reads the linearisation point (:class:`StepPoint`: the plan state, its
supports' active pieces, the hand's kinematics) and its own parameters. A new term is a
class here with a ``contribute(point)`` method, added to :func:`default_terms`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from dexqp.grasp.epsilon import epsilon_model
from dexqp.grasp.residual import residual_model
from dexqp.grasp.wrench_set import (
    best_edges,
    nearest_edge_weights,
    smoothed_site_supports,
)
from dexqp.hand.clearance import PAD_LENGTH
from dexqp.planning.state import PlanState

#: how the step QP models a deficient direction that no site supports (a plateau):
#: "nearest" (the nearest-direction surrogate), "smoothed" (log-sum-exp support) or "off".
#: "nearest" measured best (docs/planner.md, "Plateaus"): clustered 4-site starts on a
#: sphere / ellipsoid converge 6 / 9 of 10 (0 / 0 with "smoothed" or "off").
PLATEAU_SURROGATE = "nearest"
#: eps, the weight of a plateau row relative to w_j. Its pull 2 eps w (t - p) exceeds a
#: supported row's 2 w delta only once delta < eps (t - p): at 1e-4 near the margin, so
#: the surrogate yields to every true gradient (at 1e-2 Figure 3-1's axial climb slowed
#: from 9 to 147 steps), and its curvature eps w |slope|^2 still exceeds the
#: regularisation (1e-6) a hundredfold, so that a plateau step reaches the crossing.
PLATEAU_WEIGHT = 1e-4
#: T, the surrogates' temperature as a fraction of the direction's target, tau_j = T t'_j
#: [N]: a site within tau of pushing leads. 0.05-0.5 measured the same within one plan.
PLATEAU_TEMPERATURE = 0.1
#: the epsilon rows: every facet of conv{w_ij} with offset b_f <= max(t_e, e) + B t_e
#: (B this band) is a row, so that a step cannot push a facet just above the target
#: through it unseen; the true merit decides acceptance.
EPSILON_BAND = 0.5
TRACK_WEIGHT = 1e2  # w_track of the fingertip coupling
DAMPING = 1e-4  # weight of |u|^2 (u = dq / scale): keeps the redundant hand's QP well posed
JOINT_STEP = 0.3  # [rad] trust box on joint steps and palm rotation in one QP
#: h, the central-difference step of the hold margin's gradient in y = ds / rho
#: (:class:`HoldMargin`)
HOLD_FD_STEP = 1e-3
#: the hold row aims at m = HOLD_AIM * L (L = task.hold) [N per N], above 0 so that the
#: climb's last steps are not vanishingly short
HOLD_AIM = 0.05
#: w_h, the weight of the hold slack's square (:class:`HoldMargin`)
HOLD_WEIGHT = 1e3


@dataclass(frozen=True)
class StepLayout:
    """Sizes and column ranges of ``x = [y ; u ; lambda ; sigma]``.

    Attributes:
        n_free, nv, n_lambda: numbers of free sites, hand variables, pyramid weights.
        directions: D, the number of task directions (of slacks sigma).
        epsilon: 1 with the epsilon slack sigma_e (after sigma), else 0.
        hold: 1 with the hold slack sigma_h (last), else 0.
        nz, nx: sizes of z = [y ; u] and of x.
        y, u, lam, sigma, eps, sigma_h: the slices of each block in x.
    """

    n_free: int
    nv: int = 0
    n_lambda: int = 0
    directions: int = 12
    epsilon: int = 0
    hold: int = 0
    nz: int = field(init=False)
    nx: int = field(init=False)
    y: slice = field(init=False)
    u: slice = field(init=False)
    lam: slice = field(init=False)
    sigma: slice = field(init=False)
    eps: slice = field(init=False)
    sigma_h: slice = field(init=False)

    def __post_init__(self):
        nz = 2 * self.n_free + self.nv
        m = self.directions
        ne, nh = self.epsilon, self.hold
        nx = nz + self.n_lambda + m + ne + nh
        for name, value in (
            ("nz", nz),
            ("nx", nx),
            ("y", slice(0, 2 * self.n_free)),
            ("u", slice(2 * self.n_free, nz)),
            ("lam", slice(nz, nz + self.n_lambda)),
            ("sigma", slice(nx - nh - ne - m, nx - nh - ne)),
            ("eps", slice(nx - nh - ne, nx - nh)),
            ("sigma_h", slice(nx - nh, nx)),
        ):
            object.__setattr__(self, name, value)


@dataclass(frozen=True, eq=False)
class StepPoint:
    """Where the step QP is built: a plan state (with W and dW) and what the terms share,
    computed once by :meth:`at`.

    Attributes:
        state: the :class:`PlanState` (``state.W``, ``state.dW`` computed).
        layout: the variables' :class:`StepLayout`.
        rho: torque scale [m].
        free_index: indices of the free sites; y_column: site index -> its first y column.
        projections: (D, n, k) d_j . w_ik [N] (D task directions d_j).
        support_model: ``(base (D,), slope (D, 2 n_free))``, the linearised support
            ``h_j(y) = base_j + slope_j . y``: ``base_j = sum_i h_ij`` [N] with
            ``h_ij = max(0, max_k d_j . w_ik)``, and ``slope = rho d_j . dW_{i a_ij}`` on the
            active edges a_ij (0 where h_ij = 0).
        plateau_model: ``(mask (D,), base (D,), slope (D, 2 n_free), eps (D,))``: the directions
            on a plateau (deficient, no site supports them: ``h_j = 0 < t'_j``) and their
            surrogate linearisation (:func:`plateau_model`); mask all False when off.
        hand_scale: (nv,) ``dq = scale * u`` (rho [m] for the palm translation, 1 elsewhere).
        z_scale: (nz,) column scale of z = [y ; u] (1 for y, ``hand_scale`` for u).
        kinematics: the hand's fingertip positions and Jacobians at q (None without a hand).
        finger_terms: per site ``(J_f, dJ_f, residual or None)`` at q
            (:meth:`dexqp.hand.setup.HandSetup.finger_terms`, residuals when lambda_m > 0),
            or None without a hand.
        epsilon_model: ``(offsets (F,), slope (F, 2 n_free))``, the facets of
            conv{w_ij} below :data:`EPSILON_BAND` above the target and their linearised
            offsets ``b_f(y) = b_f + slope_f . y`` [N] (:mod:`dexqp.grasp.epsilon`), or
            None when the task asks no epsilon.
        residual_models: with ``planner.objective = "paper_residual"`` the
            :class:`dexqp.grasp.residual.ResidualModel` of E(T+) and of E(T-) (T+ = t'+,
            T- = -t'-), else None. Then ``support_model`` and ``projections`` are those of
            the 4 r directions ``+b, -b`` of T+ then of T-: ``base`` the supports
            h(sigma b), ``slope = rho (dh - dtau)`` with tau = sigma T . b their targets
            (:func:`paper_residual_rows`), and ``plateau_model`` is all off.
    """

    state: PlanState
    layout: StepLayout
    rho: float
    free_index: np.ndarray
    y_column: dict
    projections: np.ndarray
    support_model: tuple
    plateau_model: tuple
    hand_scale: np.ndarray
    z_scale: np.ndarray
    kinematics: object = None
    finger_terms: list | None = None
    epsilon_model: tuple | None = None
    residual_models: tuple | None = None

    @classmethod
    def at(cls, state: PlanState, hold: bool = False) -> StepPoint:
        """The point of a state, with the layout its context asks for (pyramid
        variables in the ``forces`` formulation, the hand's nv with a hand; the hold
        slack with ``hold``).

        Raises :class:`dexqp.errors.SingularJacobian` when the hand's manipulability
        residual cannot be built."""
        state = state.with_derivatives()
        ctx = state.context
        rho = ctx.rho
        n, k = state.W.shape[:2]
        forces = ctx.settings.formulation == "forces"
        setup = ctx.hand
        nv = 0 if setup is None else setup.hand.nv
        idx = np.flatnonzero(np.asarray(ctx.free, dtype=bool))
        models = None
        if ctx.paper_objective:
            t = np.asarray(state.targets, dtype=float)
            models = (
                residual_model(state.W, state.dW, t[:6]),
                residual_model(state.W, state.dW, -t[6:12]),
            )
            D = np.concatenate([mod.directions for mod in models])
        else:
            D = ctx.directions
        m = D.shape[0]
        t_e = ctx.min_epsilon
        layout = StepLayout(
            int(idx.size), nv, m * n * k if forces else 0, m, int(t_e > 0), int(hold)
        )
        proj = np.einsum("jd,nkd->jnk", D, state.W)  # (m, n, k)
        if models is None:
            active = proj.argmax(axis=2)  # (m, n)
            hij = np.maximum(np.take_along_axis(proj, active[..., None], axis=2)[..., 0], 0.0)
            base = hij.sum(axis=1)
            dWa = state.dW[idx[None, :], active[:, idx]]  # (m, nf, 6, 2)
            grad = rho * np.einsum("jd,jida->jia", D, dWa)
            grad[hij[:, idx] <= 0.0] = 0.0
            plateau = plateau_model(state, idx, base)
        else:
            base, grad, _ = paper_residual_rows(models, idx, rho)
            plateau = (np.zeros(m, bool), np.zeros(m), np.zeros((m, 2 * idx.size)), np.ones(m))
        scale = np.ones(nv)
        scale[:3] = rho
        kin = terms = None
        if setup is not None:
            kin = setup.hand.kinematics(state.q)
            terms = setup.finger_terms(
                state.q, state.sites, ctx.mu, setup.manipulability_weight > 0
            )
        eps = None
        if t_e > 0:
            level = max(t_e, state.epsilon) + EPSILON_BAND * t_e
            em = epsilon_model(state.W, state.dW, level)
            eps = (em.offsets, rho * em.slopes[:, idx].reshape(em.offsets.size, 2 * idx.size))
        return cls(
            state=state,
            layout=layout,
            rho=rho,
            free_index=idx,
            y_column={int(i): 2 * c for c, i in enumerate(idx)},
            projections=proj,
            support_model=(base, grad.reshape(m, 2 * idx.size)),
            plateau_model=plateau,
            hand_scale=scale,
            z_scale=np.concatenate([np.ones(2 * idx.size), scale]),
            kinematics=kin,
            finger_terms=terms,
            epsilon_model=eps,
            residual_models=models,
        )

    @property
    def context(self):
        return self.state.context


def paper_residual_rows(models, free_index: np.ndarray, rho: float):
    """The deficiency rows of the paper's residual over the free sites: ``(supports (D,),
    slope (D, nf, 2), targets (D,))`` of the D = 4 r directions ``+b, -b`` of each
    :class:`dexqp.grasp.residual.ResidualModel` in ``models`` (T+ then T-), with
    ``slope = rho (dh(sigma b) - d(sigma T . b))`` [N] per y = ds / rho: the row
    ``tau_j - (h_j + slope_j . y)`` is the linearised ``sigma T . b - h(sigma b)``."""
    h = np.concatenate([mod.supports for mod in models])
    tau = np.concatenate([mod.targets for mod in models])
    dh = np.concatenate([mod.d_supports for mod in models])[:, free_index]
    dtau = np.concatenate([mod.d_targets for mod in models])[:, free_index]
    return h, rho * (dh - dtau), tau


def plateau_model(state: PlanState, free_index: np.ndarray, base: np.ndarray, mode=None):
    """The surrogate linearisation of the directions on a plateau (module constants
    :data:`PLATEAU_SURROGATE`, :data:`PLATEAU_TEMPERATURE`).

    Direction j is on a plateau when it is deficient and no site supports it,
    ``h_j = sum_i max(0, p_ij) = 0 < t'_j`` (p_ij the best-edge projection of site i,
    :func:`dexqp.grasp.wrench_set.best_edges`): the active-piece model has slope 0 there
    and the step QP would not move for it. With tau_j = T t'_j [N]:

    * ``"nearest"``: the nearest-direction surrogate ``s_j(y) = sum_i lambda_ij (p_ij +
      rho d_j . dW_{i a_ij} y_i)`` over the free sites, lambda_ij the softmax of p_ij /
      tau_j (:func:`dexqp.grasp.wrench_set.nearest_edge_weights`), held fixed. A lower
      bound of the support (every lambda_ij <= 1), exact in slope for the nearest site,
      negative at y = 0: the QP's row ``sigma_j >= t'_j + margin - s_j(y)`` asks each site
      to turn its best edge until the projection reaches the target, a step the size of
      the way there.
    * ``"smoothed"``: the log-sum-exp support ``g_j = sum_i tau_j log(1 + sum_k
      exp(d_j . w_ik / tau_j))`` and its gradient
      (:func:`dexqp.grasp.wrench_set.smoothed_site_supports`), an upper bound within
      ``tau_j log(k + 1)`` per site, whose gradient on a plateau shrinks like
      ``exp(p_ij / tau_j)``.

    The row of a plateau direction weighs ``eps_j = exp((n_j - max_j' n_j') / tau_j)``
    with ``n_j = max_i p_ij`` over the plateau directions (times :data:`PLATEAU_WEIGHT`
    in :class:`TaskDeficiency`): the direction some site is nearest to pushing along,
    which a step can reach, weighs 1 and leads; one that is several tau farther hardly
    pulls (on Figure 3-1's plateaus the two nearest directions point to the top, the two
    farthest away from it: equal weights cancel them).

    Returns ``(mask (D,), base (D,), slope (D, 2 n_free), eps (D,))`` over the task's D
    directions: base [N] and slope [N] are the surrogate's on the masked rows and 0
    elsewhere, eps 1 elsewhere.
    """
    mode = PLATEAU_SURROGATE if mode is None else mode
    if mode not in ("nearest", "smoothed", "off"):
        raise ValueError(f"plateau surrogate must be nearest, smoothed or off, not {mode!r}")
    nf = free_index.size
    t = np.asarray(state.targets, dtype=float)
    tol = state.context.settings.tolerance
    mask = (base <= 0.0) & (t > tol) & (nf > 0) & (mode != "off")
    m = base.shape[0]
    pbase, pslope, eps = np.zeros(m), np.zeros((m, nf, 2)), np.ones(m)
    if not mask.any():
        return mask, pbase, pslope.reshape(m, 2 * nf), eps
    rho = state.context.rho
    D = state.context.directions[mask]
    tau = PLATEAU_TEMPERATURE * t[mask]
    W, dW = state.W[free_index], state.dW[free_index]
    p, a = best_edges(W, D)  # (m, nf)
    near = p.max(axis=1)  # (m,) the nearest site's projection
    eps[mask] = np.exp((near - near.max()) / tau)
    if mode == "nearest":
        lam = nearest_edge_weights(p, tau)
        dWa = dW[np.arange(nf)[None, :], a]  # (m, nf, 6, 2)
        pbase[mask] = (lam * p).sum(axis=1)
        pslope[mask] = rho * lam[..., None] * np.einsum("md,mida->mia", D, dWa)
    else:
        g, dg = smoothed_site_supports(W, D, tau, dW)
        pbase[mask] = g.sum(axis=1)
        pslope[mask] = rho * dg
    return mask, pbase, pslope.reshape(m, 2 * nf), eps


@dataclass(frozen=True, eq=False)
class Contribution:
    """One term's part of the step QP (module docstring); None: nothing of that kind."""

    diagonal: np.ndarray | None = None
    linear: np.ndarray | None = None
    A: np.ndarray | None = None
    b: np.ndarray | None = None
    G: np.ndarray | None = None
    h: np.ndarray | None = None
    lb: np.ndarray | None = None
    ub: np.ndarray | None = None
    model: dict = field(default_factory=dict)


def _filled(n: int, value: float) -> np.ndarray:
    """(n,) array of value (np.full without its Python overhead)."""
    out = np.empty(n)
    out.fill(value)
    return out


def _full(layout: StepLayout, part: slice, values, fill: float = 0.0) -> np.ndarray:
    """(nx,) array: values on the block part, fill elsewhere."""
    out = np.zeros(layout.nx) if fill == 0.0 else _filled(layout.nx, fill)
    out[part] = values
    return out


# -- the task ------------------------------------------------------------------------------
@dataclass(frozen=True)
class TaskDeficiency:
    """The deficiency slacks sigma [N] of the task's D directions with their costs and rows.

    ``support`` formulation::

        sigma_j >= t'_j + margin - (base_j + slope_j . y)            (D rows)

    (D = 12, the axes, or the task's larger set: every direction's row is the same
    active-piece model of its support, :attr:`StepPoint.support_model`.)

    ``forces`` formulation (the pyramid weights lambda of :class:`FrictionPyramid`)::

        sigma_j >= t'_j + margin - (sum_ik lambda_ijk d_j . w_ik + slope_j . y)

    Cost ``sum_j w_j sigma_j^2 + kappa sum_j w_j sigma_j`` [N^2] (the linear part is the
    exact penalty that keeps met deficiencies at zero against the hand's terms), bounds
    ``0 <= sigma_j``, and with ``keep_met`` (the thresholds are met now)
    ``sigma_j <= max(0, t'_j + margin - min(h_j, t'_j + 10 margin))``; with the row this
    asks ``h_j(y) >= min(h_j, t'_j + margin)``: in the model no support falls below its
    current value or the target plus margin. t' are the state's targets.

    **Plateaus.** A direction that is deficient and that no site supports (``h_j = 0 <
    t'_j``) has slope 0 in the active-piece model. Its row uses the surrogate of
    :attr:`StepPoint.plateau_model` instead (in both formulations; its lambda columns are
    dropped)::

        sigma_j >= t'_j + margin - s_j(y)   with cost  eps eps_j (w_j sigma_j^2 + kappa w_j sigma_j)

    eps = :data:`PLATEAU_WEIGHT`, eps_j of :func:`plateau_model`: the surrogate steers the
    sites where the true model has no gradient, and yields to the rows of supported
    directions where they pull another way. The surrogate only shapes the step: the planner
    accepts a move only if the true merit decreases (``StepProblem.slope`` and ``base``,
    which predict that merit, stay the active-piece model), so it never accepts a worse
    grasp. keep_met puts no upper bound on a plateau slack (a zero support cannot fall).
    """

    weights: np.ndarray
    margin: float
    kappa: float = 0.0
    keep_met: bool = False
    forces: bool = False

    def contribute(self, point: StepPoint) -> Contribution:
        lay = point.layout
        base, slope = point.support_model
        w = np.asarray(self.weights, dtype=float)
        t = np.asarray(point.state.targets, dtype=float)
        G, h, sigma_ub = _deficiency_rows(lay, t, base, slope, self.margin, self.keep_met)
        plateau, p_base, p_slope, p_eps = point.plateau_model
        G[plateau, lay.y] = -p_slope[plateau]
        sigma_ub[plateau] = np.inf
        if self.forces:
            proj = point.projections
            n, k = proj.shape[1:]
            for j in range(lay.directions):  # lambda index (j, i, kk) -> nz + (j n + i) k + kk
                cols = lay.nz + (j * n + np.arange(n)[:, None]) * k + np.arange(k)[None, :]
                if not plateau[j]:
                    G[j, cols.ravel()] = -proj[j].ravel()
        h = -(t + self.margin - np.where(plateau, p_base, 0.0 if self.forces else base))
        w_row = np.where(plateau, PLATEAU_WEIGHT * p_eps * w, w)
        return _slack_contribution(lay, t, w_row, w, self.margin, self.kappa, G, h, sigma_ub)


@dataclass(frozen=True)
class PaperResidual:
    """The paper's residual ``w+ |E(T+)|^2 + w- |E(T-)|^2`` (``planner.objective =
    "paper_residual"``), by its decomposition (:mod:`dexqp.grasp.residual`)::

        |E(T)|^2 = |(I - P) T|^2 + sum_b sum_sigma [sigma T . b - h(sigma b)]_+^2

    The second part as :class:`TaskDeficiency`'s rows over the D = 4 r directions +-b of
    T+ and T- (:func:`paper_residual_rows`, in ``StepPoint.support_model``)::

        sigma_j >= tau_j + margin - (h_j + slope_j . y),   tau_j = sigma T . b_j

    cost ``w_s sigma_j^2 + kappa w_s sigma_j`` (w_s = w+ or w- of the row's task vector),
    ``sigma >= 0`` and with ``keep_met`` ``sigma_j <= max(0, tau_j + margin - min(h_j,
    tau_j + 10 margin))``. The first part as least squares over z::

        w_s |(I - P) T + rho d((I - P) T)/ds . y|^2

    (the derivatives through the projector's, the basis's and the supports' derivatives,
    :func:`dexqp.grasp.residual.residual_model`). No plateau surrogate: the acceptance is
    the true merit, ``w+ |E(T+)|^2 + w- |E(T-)|^2``."""

    weights: tuple[float, float]
    margin: float
    kappa: float = 0.0
    keep_met: bool = False

    def contribute(self, point: StepPoint) -> Contribution:
        lay = point.layout
        base, slope = point.support_model
        models = point.residual_models
        tau = np.concatenate([mod.targets for mod in models])
        w = np.concatenate(
            [np.full(mod.targets.size, float(ws)) for mod, ws in zip(models, self.weights)]
        )
        G, h, sigma_ub = _deficiency_rows(lay, tau, base, slope, self.margin, self.keep_met)
        A_rows, b_rows = [], []
        idx = point.free_index
        for mod, ws in zip(models, self.weights):
            A = np.zeros((6, lay.nz))
            A[:, lay.y] = np.sqrt(ws) * point.rho * mod.d_outside[:, idx].reshape(6, -1)
            A_rows.append(A)
            b_rows.append(-np.sqrt(ws) * mod.outside)
        out = _slack_contribution(lay, tau, w, w, self.margin, self.kappa, G, h, sigma_ub)
        return replace(out, A=np.concatenate(A_rows), b=np.concatenate(b_rows))


def _deficiency_rows(lay, targets, base, slope, margin: float, keep_met: bool):
    """The support rows of :class:`TaskDeficiency` and :class:`PaperResidual` over the
    layout's D slacks: ``sigma_j >= t_j + margin - (h_j + slope_j . y)`` as ``G x <= h``,
    and the slacks' upper bounds (infinite; with ``keep_met`` ``max(0, t_j + margin -
    min(h_j, t_j + 10 margin))``, so a met row stays met). Returns (G, h, sigma_ub)."""
    m = lay.directions
    G = np.zeros((m, lay.nx))
    G[:, lay.y] = -slope
    G[:, lay.sigma] = -np.eye(m)
    h = -(targets + margin - base)
    sigma_ub = _filled(m, np.inf)
    if keep_met:
        sigma_ub = np.maximum(targets + margin - np.minimum(base, targets + 10.0 * margin), 0.0)
    return G, h, sigma_ub


def _slack_contribution(lay, targets, w_row, w, margin, kappa, G, h, sigma_ub) -> Contribution:
    """The slacks' cost ``w_row sigma^2 + kappa w_row sigma`` (``sigma >= 0``, at most
    ``sigma_ub``) with the rows (G, h), and the model record (targets [N], weights w)."""
    return Contribution(
        diagonal=_full(lay, lay.sigma, 2.0 * w_row),
        linear=_full(lay, lay.sigma, kappa * w_row),
        G=G,
        h=h,
        lb=_full(lay, lay.sigma, 0.0, -np.inf),
        ub=_full(lay, lay.sigma, sigma_ub, np.inf),
        model={"thresholds": targets, "weights": w, "margin": margin, "linear_weight": kappa},
    )


@dataclass(frozen=True)
class EpsilonDeficiency:
    """The slack sigma_e [N] of the epsilon deficiency (``task.min_epsilon = t_e > 0``),
    one row per facet of :attr:`StepPoint.epsilon_model`::

        sigma_e >= t_e + margin - (b_f + slope_f . y)                  (F rows)

    so that in the model ``e(y) = min_f b_f(y)``, the smallest offset of the kept facets,
    is raised to the target (:mod:`dexqp.grasp.epsilon`: each facet's offset is linear in
    its vertices, the active primitive wrenches). Cost ``w_e sigma_e^2 + kappa w_e
    sigma_e``, ``sigma_e >= 0`` and with ``keep_met`` ``sigma_e <= max(0, t_e + margin -
    min(e, t_e + 10 margin))`` (as :class:`TaskDeficiency`). Without facets (the wrenches
    do not span R^6) the slack is the deficiency and nothing steers it."""

    weight: float
    target: float
    margin: float
    kappa: float = 0.0
    keep_met: bool = False

    def contribute(self, point: StepPoint) -> Contribution:
        lay = point.layout
        offsets, slope = point.epsilon_model
        G = np.zeros((offsets.size, lay.nx))
        G[:, lay.y] = -slope
        G[:, lay.eps] = -1.0
        h = -(self.target + self.margin - offsets)
        ub = np.inf
        if self.keep_met:
            e = point.state.epsilon
            ub = max(self.target + self.margin - min(e, self.target + 10.0 * self.margin), 0.0)
        lb = _filled(lay.nx, -np.inf)
        lb[lay.eps] = 0.0
        if offsets.size == 0:  # no facet: the slack is the whole deficiency
            lb[lay.eps] = point.state.epsilon_deficiency + self.margin
            ub = np.inf
        return Contribution(
            diagonal=_full(lay, lay.eps, 2.0 * self.weight),
            linear=_full(lay, lay.eps, self.kappa * self.weight),
            G=G,
            h=h,
            lb=lb,
            ub=_full(lay, lay.eps, ub, np.inf),
            model={
                "epsilon_offsets": offsets,
                "epsilon_slope": slope,
                "epsilon_target": self.target,
                "epsilon_weight": self.weight,
            },
        )


@dataclass(frozen=True)
class HoldMargin:
    """The slack sigma_h [N per N] of the passive-hold deficiency, while the state meets
    the thresholds and its hold margin m < 0 (``task.hold``,
    :meth:`dexqp.planning.state.PlanContext.hold_margin`), one row::

        sigma_h >= margin - (m + g . y),    sigma_h >= 0,    cost w_h sigma_h^2

    with g = dm/dy the margin's gradient by central differences of step
    :data:`HOLD_FD_STEP` (:meth:`dexqp.planning.state.PlanContext.hold_gradient`, 4
    n_free SOCPs). The margin is a max-min (piecewise smooth), so the row is a local
    model only; the planner accepts a step of the climb only if the thresholds stay met
    and m increases (:mod:`dexqp.planning.planner`)."""

    weight: float = HOLD_WEIGHT
    margin: float = 0.0
    step: float = 0.0

    def contribute(self, point: StepPoint) -> Contribution:
        lay = point.layout
        state = point.state
        m = float(state.hold_margin)
        g = point.context.hold_gradient(state.sites, self.step or HOLD_FD_STEP)
        G = np.zeros((1, lay.nx))
        G[0, lay.y] = -g
        G[0, lay.sigma_h] = -1.0
        return Contribution(
            diagonal=_full(lay, lay.sigma_h, 2.0 * self.weight),
            G=G,
            h=np.array([m - self.margin]),
            lb=_full(lay, lay.sigma_h, 0.0, -np.inf),
            model={"hold_value": m, "hold_slope": g},
        )


@dataclass(frozen=True)
class FrictionPyramid:
    """The ``forces`` formulation's pyramid weights: for every direction j and site i a
    contact force in the friction pyramid with normal force <= 1::

        lambda_ijk >= 0,   sum_k lambda_ijk <= 1                      (D n rows)
    """

    def contribute(self, point: StepPoint) -> Contribution:
        lay = point.layout
        if lay.n_lambda == 0:
            return Contribution()
        k = point.state.W.shape[1]
        rows = lay.n_lambda // k
        G = np.zeros((rows, lay.nx))
        G[np.repeat(np.arange(rows), k), lay.nz + np.arange(lay.n_lambda)] = 1.0
        return Contribution(
            G=G,
            h=np.ones(rows),
            lb=_full(lay, lay.lam, 0.0, -np.inf),
        )


@dataclass(frozen=True)
class Regularisation:
    """``lambda_reg |y|^2`` (dimensionless y = ds / rho): keeps the step unique."""

    weight: float

    def contribute(self, point: StepPoint) -> Contribution:
        lay = point.layout
        return Contribution(diagonal=_full(lay, lay.y, 2.0 * self.weight))


@dataclass(frozen=True)
class TrustRegion:
    """The box ``|ds|_inf <= Delta`` [m] (``|y| <= Delta / rho``) on the sites and, with a
    hand, ``|dq_palm translation| <= Delta`` [m] and ``|dq| <= JOINT_STEP`` [rad] on
    palm rotation and joints (in u = dq / scale). Delta is the state's radius."""

    joint_step: float = JOINT_STEP

    def contribute(self, point: StepPoint) -> Contribution:
        lay = point.layout
        radius = point.state.radius
        box = _filled(lay.nx, np.inf)
        box[lay.y] = radius / point.rho
        if lay.nv:
            hand_box = np.full(lay.nv, self.joint_step)
            hand_box[:3] = radius
            box[lay.u] = hand_box / point.hand_scale
        return Contribution(lb=-box, ub=box)


# -- the hand --------------------------------------------------------------------------------
def _scaled_rows(point: StepPoint, rows: list[np.ndarray]) -> np.ndarray:
    """Stack (., nz) rows over z and scale their columns to z = [y ; u]."""
    return np.concatenate(rows, axis=0) * point.z_scale


@dataclass(frozen=True)
class FingertipCoupling:
    """Each fingertip follows its site (the paper's superposition, section 2.4)::

        w_track / rho^2 sum_f |J_f dq - rho Dp_i y_i - (p_i - x_f)|^2      [dimensionless]

    with x_f the fingertip of finger f, p_i its site and Dp_i = dp/ds its tangent frame.
    For a pad of radius r_f > 0 (dexqp.hand.model.FingerDescription.pad_radius) x_f and
    J_f are the pad centre's and the site's point is ``p_i + r_f n_i``, moving with
    ``Dp_i + r_f Dn_i``: the pad rolls to touch the site at its point of normal -n_i.
    A heavily weighted penalty rather than an equality (feasible at a joint limit)."""

    weight: float = TRACK_WEIGHT

    def contribute(self, point: StepPoint) -> Contribution:
        setup, rho, lay = point.context.hand, point.rho, point.layout
        kin, col = point.kinematics, point.y_column
        s_t = np.sqrt(self.weight) / rho
        A_rows, b_rows = [], []
        radii = setup.hand.pad_radii
        for k, (i_f, p) in enumerate(zip(setup.rows, point.state.sites)):
            r_f = radii[i_f]
            A = np.zeros((3, lay.nz))
            A[:, lay.u] = s_t * kin.centre_jacobians[i_f]
            if k in col:
                A[:, col[k] : col[k] + 2] = -s_t * rho * (p.dp + r_f * p.dn)
            A_rows.append(A)
            b_rows.append(s_t * (p.position + r_f * p.normal - kin.centres[i_f]))
        return Contribution(A=_scaled_rows(point, A_rows), b=np.concatenate(b_rows))


@dataclass(frozen=True)
class ManipulabilityResidual:
    """The hand's manipulability error, linearised::

        lambda_m |r + R_q dq + R_y y|^2

    r the stacked residual of :mod:`dexqp.hand.manipulability` (``|r|^2`` is the error),
    ``R_q = dr/dq`` and ``R_y = rho (dr/dn Dn + dr/dt1 Dt1 + dr/dt2 Dt2)`` its derivative
    through each free site's normal and tangents."""

    weight: float

    def contribute(self, point: StepPoint) -> Contribution:
        if self.weight <= 0:
            return Contribution()
        lay, rho, col = point.layout, point.rho, point.y_column
        sl = np.sqrt(self.weight)
        A_rows, b_rows = [], []
        for k, p in enumerate(point.state.sites):
            res = point.finger_terms[k][2]
            A = np.zeros((res.r.size, lay.nz))
            A[:, lay.u] = sl * res.dr_dq
            if k in col:
                Ry = res.dr_dn @ p.dn + res.dr_dt1 @ p.dt1 + res.dr_dt2 @ p.dt2  # (r, 2)
                A[:, col[k] : col[k] + 2] = sl * rho * Ry
            A_rows.append(A)
            b_rows.append(-sl * res.r)
        return Contribution(A=_scaled_rows(point, A_rows), b=np.concatenate(b_rows))


@dataclass(frozen=True)
class HandDamping:
    """``lambda_d |u|^2`` (u = dq / scale): keeps the redundant hand's QP well posed."""

    weight: float = DAMPING

    def contribute(self, point: StepPoint) -> Contribution:
        lay, rho = point.layout, point.rho
        nv = lay.nv
        A = np.zeros((nv, lay.nz))
        A[:, lay.u] = np.sqrt(self.weight) * np.diag(1.0 / np.r_[np.full(3, rho), np.ones(nv - 3)])
        return Contribution(A=_scaled_rows(point, [A]), b=np.zeros(nv))


@dataclass(frozen=True)
class JointLimits:
    """``q_min - q <= dq_joints <= q_max - q`` [rad] (the bounds widened to contain 0 for a
    joint at or beyond a limit, so that the QP is feasible at x = 0) and, with a fixed
    palm, ``dq_palm = 0``."""

    def contribute(self, point: StepPoint) -> Contribution:
        setup, lay = point.context.hand, point.layout
        lo, hi = setup.hand.tangent_bounds(point.state.q)
        if setup.palm == "fixed":
            lo[:6] = hi[:6] = 0.0
        lb, ub = _filled(lay.nx, -np.inf), _filled(lay.nx, np.inf)
        lb[lay.u] = np.minimum(lo, 0.0) / point.hand_scale
        ub[lay.u] = np.maximum(hi, 0.0) / point.hand_scale
        return Contribution(lb=lb, ub=ub)


@dataclass(frozen=True)
class TorqueLimits:
    """The joint torques that press the nominal normal force F [N] into each site,
    linearised, stay within the joints' efforts [N m]::

        |tau_f + dtau_f/dq dq + dtau_f/dy y| <= max(tau_max, |tau_f|),   tau_f = -F J_f^T n_i

    (the bound contains ``|tau_f|`` so that the QP is feasible at x = 0; two rows per
    joint with a finite effort)."""

    force: float

    def contribute(self, point: StepPoint) -> Contribution:
        setup, lay, rho, col = point.context.hand, point.layout, point.rho, point.y_column
        hand, F = setup.hand, self.force
        C_rows, d_rows = [], []
        for k, (i_f, p) in enumerate(zip(setup.rows, point.state.sites)):
            fin = hand.fingers[i_f]
            jidx = list(fin.joint_indices)
            J, dJ, _ = point.finger_terms[k]  # (3, m_f), (3, m_f, nv)
            tau = -F * J.T @ p.normal  # (m_f,) [N m]
            C = np.zeros((fin.m, lay.nz))
            C[:, lay.u] = -F * np.einsum("a,abl->bl", p.normal, dJ)
            if k in col:
                C[:, col[k] : col[k] + 2] = -F * rho * (J.T @ p.dn)
            limit = np.maximum(hand.effort[jidx], np.abs(tau))
            finite = np.isfinite(limit)
            C_rows += [C[finite], -C[finite]]
            d_rows += [(limit - tau)[finite], (limit + tau)[finite]]
        C = _scaled_rows(point, C_rows)
        if not C.shape[0]:
            return Contribution()
        G = np.zeros((C.shape[0], lay.nx))
        G[:, : lay.nz] = C
        return Contribution(G=G, h=np.concatenate(d_rows))


def _clearance_rows(point: StepPoint):
    """The hand's clearance constraints at the point (:mod:`dexqp.hand.clearance`, at the
    sites' normals) and their rows at q, computed once per point (None when off)."""
    memo = point.__dict__.get("_clearance_memo")
    if memo is None:
        setup = point.context.hand
        normals = np.stack([p.normal for p in point.state.sites])
        cons = setup.constraints(point.context.problem.surface, normals)
        memo = (cons, None if cons is None else cons.rows(point.state.q))
        object.__setattr__(point, "_clearance_memo", memo)
    return memo


def _clearance_contribution(point: StepPoint, pad: bool) -> Contribution:
    """Rows ``-(G_q dq + G_y y) <= max(g, 0)`` of the pad rows (``pad``) or of the link
    rows: the linearised ``g + G dq >= 0`` where it holds now, "no worse" where it does
    not (so that the QP is feasible at x = 0; the relaxation restores the rest)."""
    cons, rows = _clearance_rows(point)
    if rows is None or not rows.values.size:
        return Contribution()
    kinds = np.array(rows.kinds)
    sel = np.flatnonzero((kinds == "pad") if pad else (kinds != "pad"))
    if not sel.size:
        return Contribution()
    lay, col, rho = point.layout, point.y_column, point.rho
    C = np.zeros((sel.size, lay.nz))
    C[:, lay.u] = rows.jacobian[sel]
    if pad:
        axes = cons.pad_axes(point.state.q)
        for r, i in enumerate(rows.index[sel]):
            if int(i) in col:
                p = point.state.sites[int(i)]
                c0 = col[int(i)]
                C[r, c0 : c0 + 2] = -PAD_LENGTH * rho * (axes[int(i)] @ p.dn)
    G = np.zeros((sel.size, lay.nx))
    G[:, : lay.nz] = -_scaled_rows(point, [C])
    return Contribution(G=G, h=np.maximum(rows.values[sel], 0.0))


@dataclass(frozen=True)
class PadOrientation:
    """Each pad faces the object within the cone theta_max (dexqp.hand.clearance),
    linearised in the hand's step and in the site's move through its normal::

        L (-n_i . a_f - cos theta_max) + L ((n_i x a_f)^T J_w dq - a_f . Dn_i rho y_i) >= 0

    (a_f the pad normal, J_w its fingertip's angular Jacobian, L = PAD_LENGTH [m]), as
    ``G x <= max(g, 0)`` so that a violated row only forbids getting worse."""

    def contribute(self, point: StepPoint) -> Contribution:
        return _clearance_contribution(point, pad=True)


@dataclass(frozen=True)
class LinkClearance:
    """The hand's links stay outside the object, and its digits apart (dexqp.hand.clearance:
    the sphere cover of the collision shapes within the activation distance)::

        g_k + grad d(c_k)^T J_c,k dq >= 0,     g_kl + u^T (J_c,k - J_c,l) dq >= 0

    as ``G x <= max(g, 0)`` (feasible at x = 0, like :class:`TorqueLimits`)."""

    def contribute(self, point: StepPoint) -> Contribution:
        return _clearance_contribution(point, pad=False)


def default_terms(state: PlanState, hold: bool = False) -> list:
    """The planner's terms at a state, in the order the step stacks them: the task
    (:class:`TaskDeficiency`, or :class:`PaperResidual` with that objective), the
    pyramid (``forces``), regularisation, trust region, and with a hand the fingertip
    coupling, the manipulability residual (lambda_m > 0), damping, joint and torque
    limits; with ``hold`` (the planner's hold climb: thresholds met, hold margin < 0)
    the hold row (:class:`HoldMargin`). keep_met is on when the state meets the
    thresholds."""
    ctx = state.context
    st = ctx.settings
    forces = st.formulation == "forces"
    if ctx.paper_objective:
        terms = [PaperResidual(ctx.residual_weights, st.margin, ctx.kappa, state.thresholds_met)]
    else:
        terms = [TaskDeficiency(ctx.weights, st.margin, ctx.kappa, state.thresholds_met, forces)]
    if ctx.min_epsilon > 0:
        terms.append(
            EpsilonDeficiency(
                ctx.epsilon_weight, ctx.min_epsilon, st.margin, ctx.kappa, state.thresholds_met
            )
        )
    if hold:
        terms.append(HoldMargin(margin=max(st.margin, HOLD_AIM * ctx.hold)))
    if forces:
        terms.append(FrictionPyramid())
    terms += [Regularisation(st.regularization), TrustRegion()]
    hand = ctx.hand
    if hand is not None:
        terms.append(FingertipCoupling())
        if hand.manipulability_weight > 0:
            terms.append(ManipulabilityResidual(hand.manipulability_weight))
        terms += [HandDamping(), JointLimits(), TorqueLimits(hand.contact_force)]
        if hand.clearance is not None:
            terms += [PadOrientation(), LinkClearance()]
    return terms
