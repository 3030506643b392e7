"""One migration step as a QP over the free sites' tangent displacements.

Variables (``support`` formulation): ``y = ds / rho`` (2 per free site,
dimensionless; ``ds = (du, dv)`` [m] along (t1, t2)) and slacks ``sigma`` (12)
for the twelve deficiencies (D for a task of D directions, ``task.directions``). For
direction ``d_j`` (+-e of each DOF, or another unit direction of the task) and site i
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
the zero vertex is active, again a lower bound, except on a plateau (a deficient
direction that no site supports): there the task term steers by the free sites' nearest
edges (:func:`dexqp.planning.terms.plateau_model`), while acceptance stays on the true
merit.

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

With a hand the hand's tangent displacement u joins the variables after y, with its
least-squares terms (fingertips follow sites, manipulability error, damping), bounds
(joint limits) and rows (torque limits). Two options serve the hand's superposition:
the linear weight kappa adds ``kappa sum_j w_j sigma_j``, an exact penalty that keeps
the task's deficiencies at zero against the hand's terms, and ``keep_met`` bounds
``sigma_j <= max(0, t_j + margin - min(h_j, t_j + 10 margin))`` once the task is met,
so that in the model no support falls below ``min(h_j, t_j + margin)`` (its value, or
the target plus margin) while the hand's terms improve.

The QP is a sum of terms (:mod:`dexqp.planning.terms`, one class per task or limit,
with its formula): :func:`build_step` only stacks their contributions at a
:class:`dexqp.planning.state.PlanState`, :func:`solve_step` solves the result through
:func:`dexqp.solvers.solve_with_policy`. A :class:`StepProblem` saved with
:meth:`StepProblem.save` is re-solved as it was (:meth:`StepProblem.load`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from dexqp.planning.state import PlanState
from dexqp.planning.terms import HoldMargin, StepPoint, default_terms
from dexqp.solvers import QPResult, solve_with_policy


@dataclass(frozen=True, eq=False)
class StepProblem:
    """``min 1/2 x^T P x + q^T x  s.t.  G x <= h, lb <= x <= ub`` with
    x = [y ; u ; lambda ; sigma] (:class:`dexqp.planning.terms.StepLayout`).

    Attributes:
        P, q, G, h, lb, ub: the QP data (dense).
        F: (m, nx) cost factor with ``P = F^T F``, so ``1/2 x^T P x = 1/2 |F x|^2`` (the
            form a parametrised cvxpy problem needs).
        n_free: number of free sites (y has 2 n_free entries).
        n_lambda: number of force variables (0 for the ``support`` formulation).
        rho: torque scale [m] (``ds = rho y``).
        base: (D,) current supports h_j [N] (D task directions, 12 for the axes).
        slope: (D, 2 n_free) d h_j / d y (active pieces).
        thresholds, weights: (D,) the targets t_j [N] and w_j.
        margin: the QP aims at t_j + margin [N].
        formulation: "support" or "forces".
        nv: number of hand tangent variables u (after y in x; 0 without a hand).
        hand_A, hand_b: the least-squares terms ``|A [y ; u] - b|^2`` of all terms (the
            hand's, the paper residual's part outside the span), or None.
        hand_scale: (nv,) ``dq = hand_scale * u``, or None.
        linear_weight: kappa of the linear slack cost ``kappa sum_j w_j sigma_j``.
        terms: the names of the terms, in the order they were stacked.
        epsilon_offsets, epsilon_slope: (F,) and (F, 2 n_free): the epsilon facets'
            linearised offsets ``b_f + slope_f . y`` [N] (``task.min_epsilon > 0``), or None.
        epsilon_target, epsilon_weight: t_e [N] and w_e (0 without an epsilon term).
        hold_value, hold_slope: the passive-hold margin m [N per N] at the state and its
            gradient (2 n_free,) in y (:class:`dexqp.planning.terms.HoldMargin`), or None
            without the hold row.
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
    terms: tuple[str, ...] = ()
    epsilon_offsets: np.ndarray | None = None
    epsilon_slope: np.ndarray | None = None
    epsilon_target: float = 0.0
    epsilon_weight: float = 0.0
    hold_value: float | None = None
    hold_slope: np.ndarray | None = None

    def predicted_hold(self, ds: np.ndarray) -> float:
        """The linearised hold margin ``m + g . (ds / rho)`` [N per N] (needs the row)."""
        y = np.asarray(ds, dtype=float).reshape(-1) / self.rho
        return float(self.hold_value + self.hold_slope @ y)

    def displacements(self, x: np.ndarray) -> np.ndarray:
        """(n_free, 2) tangent displacements ds [m] from a QP solution x."""
        return self.rho * x[: 2 * self.n_free].reshape(self.n_free, 2)

    def joint_step(self, x: np.ndarray) -> np.ndarray:
        """(nv,) the hand's tangent displacement ``dq = scale * u`` from a QP solution x."""
        return self.hand_scale * x[2 * self.n_free : 2 * self.n_free + self.nv]

    def predicted_objective(self, ds: np.ndarray, dq: np.ndarray | None = None) -> float:
        """The model of the merit at ds (n_free, 2) [m] (and dq):
        ``sum_j w_j max(0, t_j - h_j(ds / rho))^2 + kappa sum_j w_j max(0, .)
        + |A [y ; u] - b|^2`` (no margin, no regularisation), with an epsilon term also
        ``w_e max(0, t_e - min_f (b_f + slope_f . y))^2`` (and its linear part)."""
        y = np.asarray(ds, dtype=float).reshape(-1) / self.rho
        delta = np.maximum(0.0, self.thresholds - self.base - self.slope @ y)
        value = float(self.weights @ delta**2) + self.linear_weight * float(self.weights @ delta)
        if self.epsilon_weight > 0 and self.epsilon_offsets is not None:
            pieces = self.epsilon_offsets + self.epsilon_slope @ y
            e = float(pieces.min()) if pieces.size else 0.0
            de = max(0.0, self.epsilon_target - e)
            value += self.epsilon_weight * (de**2 + self.linear_weight * de)
        if self.hand_A is not None:
            u = np.zeros(self.nv) if dq is None else np.asarray(dq) / self.hand_scale
            z = np.concatenate([y, u])
            e = self.hand_A @ z - self.hand_b
            value += float(e @ e)
        return value

    def save(self, path) -> Path:
        """Write the problem to ``path`` (.npz): :meth:`load` gives it back bit for bit."""
        path = Path(path)
        data = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None:
                continue
            data[f.name] = np.asarray(v)
        np.savez(path, **data)
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load(cls, path) -> StepProblem:
        """The problem written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as data:
            kw = {}
            for f in fields(cls):
                if f.name not in data:
                    continue
                v = data[f.name]
                if f.name in ("n_free", "n_lambda", "nv"):
                    v = int(v)
                elif f.name in (
                    "rho",
                    "margin",
                    "linear_weight",
                    "epsilon_target",
                    "epsilon_weight",
                    "hold_value",
                ):
                    v = float(v)
                elif f.name == "formulation":
                    v = str(v)
                elif f.name == "terms":
                    v = tuple(str(t) for t in v)
                kw[f.name] = v
        return cls(**kw)


def build_step(state: PlanState, terms=None) -> StepProblem:
    """Stack the terms' contributions at ``state`` into the step QP
    (:mod:`dexqp.planning.terms`).

    Args:
        state: the linearisation point (its W and dW are computed if missing).
        terms: the terms, in order; default :func:`dexqp.planning.terms.default_terms`.

    Raises :class:`dexqp.errors.SingularJacobian` when the hand's terms cannot be built.
    """
    if terms is None:
        terms = default_terms(state)
    point = StepPoint.at(state, hold=any(isinstance(t, HoldMargin) for t in terms))
    lay = point.layout
    nx, nz = lay.nx, lay.nz
    parts = [t.contribute(point) for t in terms]
    p_diag = np.zeros(nx)
    linear = np.zeros(nx)
    lb, ub = np.full(nx, -np.inf), np.full(nx, np.inf)  # intersected with the terms'
    A_rows, b_rows, G_rows, h_rows, model = [], [], [], [], {}
    for c in parts:
        if c.diagonal is not None:
            p_diag += c.diagonal
        if c.linear is not None:
            linear += c.linear
        if c.A is not None:
            A_rows.append(c.A)
            b_rows.append(c.b)
        if c.G is not None:
            G_rows.append(c.G)
            h_rows.append(c.h)
        if c.lb is not None:
            np.maximum(lb, c.lb, out=lb)
        if c.ub is not None:
            np.minimum(ub, c.ub, out=ub)
        model.update(c.model)
    F = np.diag(np.sqrt(p_diag))
    q = np.zeros(nx)
    A = b = None
    if A_rows:
        A, b = np.concatenate(A_rows, axis=0), np.concatenate(b_rows)
        Fa = np.zeros((A.shape[0], nx))
        Fa[:, :nz] = np.sqrt(2.0) * A
        F = np.concatenate([F, Fa], axis=0)
        q[:nz] = -2.0 * A.T @ b
    q += linear
    base, slope = point.support_model
    ctx = state.context
    return StepProblem(
        P=F.T @ F,
        F=F,
        q=q,
        G=np.concatenate(G_rows, axis=0) if G_rows else np.zeros((0, nx)),
        h=np.concatenate(h_rows) if h_rows else np.zeros(0),
        lb=lb,
        ub=ub,
        n_free=lay.n_free,
        n_lambda=lay.n_lambda,
        rho=point.rho,
        base=base,
        slope=slope,
        thresholds=model.get("thresholds", np.asarray(state.targets, dtype=float)),
        weights=model.get("weights", np.asarray(ctx.weights, dtype=float)),
        margin=model.get("margin", ctx.settings.margin),
        formulation="forces" if lay.n_lambda else "support",
        nv=lay.nv,
        hand_A=A,
        hand_b=b,
        hand_scale=None if lay.nv == 0 else point.hand_scale,
        linear_weight=model.get("linear_weight", 0.0),
        terms=tuple(type(t).__name__ for t in terms),
        epsilon_offsets=model.get("epsilon_offsets"),
        epsilon_slope=model.get("epsilon_slope"),
        epsilon_target=model.get("epsilon_target", 0.0),
        epsilon_weight=model.get("epsilon_weight", 0.0),
        hold_value=model.get("hold_value"),
        hold_slope=model.get("hold_slope"),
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
