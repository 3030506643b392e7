"""The one tolerance table: what every QP of the package asks of its backend, and what
the gateway accepts back.

A QP is asked for a :class:`Tolerance` (primal/dual feasibility, duality gap, an
iteration budget for the first-order backends), translated into each backend's own option
names by :func:`backend_options`; the gateway then checks the answer with qpsolvers'
``Solution`` residuals against :class:`Acceptance`:

    primal residual  r_p = max(|A x - b|_inf, [G x - h]^+, [lb - x]^+, [x - ub]^+)
                                                   <= feasibility_tol          (problem units)
    dual residual    r_d = |P x + q + A^T y + G^T z + z_box|_inf
                                                   <= dual * max(1, |P|_inf, |q|_inf, |x|_inf)
    duality gap      r_g = |x^T P x + q^T x + b^T y + h^T z + lb^T z_box^- + ub^T z_box^+|
                                                   <= gap * max(1, |x^T P x|, |q^T x|)

The callers (the migration step, the hand's inverse kinematics, the pyramid force QP, the
minimum-norm point) each use one named entry of :data:`TOLERANCES`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerance:
    """What a QP asks of its backend.

    Attributes:
        feasibility: primal and dual feasibility tolerance (problem units).
        gap: duality-gap tolerance (absolute and relative, for the backends that take it).
        max_iter: iteration budget of OSQP (SCS, slower per unit of accuracy, gets 5x).
    """

    feasibility: float
    gap: float
    max_iter: int = 20000


@dataclass(frozen=True)
class Acceptance:
    """Largest residuals the gateway accepts (module docstring for the formulas).

    Attributes:
        dual: relative dual residual r_d / max(1, |P|_inf, |q|_inf, |x|_inf).
        gap: relative duality gap r_g / max(1, |x^T P x|, |q^T x|).
    """

    dual: float
    gap: float


#: the tolerance of the migration step QPs (any backend, the cvxpy routes included)
TOLERANCE = 1e-9

#: what each QP of the package asks of its backend; None: the backend's own defaults
TOLERANCES: dict[str, Tolerance | None] = {
    # the step QP: every backend asked for 1e-9 so that backends agree on the answers
    "step": Tolerance(TOLERANCE, TOLERANCE, 20000),
    # inverse kinematics: Gauss-Newton iterations with a trust region correct each step's
    # error at the next one, and the answer's tolerance is a fingertip distance (1e-5 m):
    # the backend's defaults suffice (and are what the IK was written and tested with)
    "ik": None,
    # the pyramid force QP: forces are polished and verified to 1e-8 afterwards; the
    # gap is asked tight (1e-12) so that the minimum-norm forces are not visibly
    # suboptimal, with OSQP given 10x the step's iterations to get there
    "forces": Tolerance(1e-10, 1e-12, 200_000),
    # the minimum-norm point of a wrench set: its support is read off lam > 1e-7 max(lam)
    # and refined exactly, so lam must be accurate well below 1e-7
    "min_norm": Tolerance(1e-12, 1e-12),
}

#: the answer checks (module docstring), relative to the problem's scale. Measured on
#: every step, IK and min-norm QP of the example tasks (tests/reference, both formulations,
#: sphere and cylinder cases) per backend, the largest relative values are:
#:   dual residual: ecos 2.5e-6, daqp 9.1e-7, the others <= 4e-9;
#:   duality gap:   proxqp 8.6e-5 (it stopped on its primal/dual residuals only, not the
#:                  gap; now it checks the gap too), ecos 2.5e-6, daqp 9.1e-7, the
#:                  others <= 1e-9.
#: dual = 1e-4 keeps a 40x margin over the worst; gap = 1e-3 a 10x margin over proxqp.
#: An answer beyond them is not a solution of the QP (the relative gap of a feasible
#: non-optimal point is O(1)), so no answer the package accepted before is now rejected
#: (benchmarks/bench_backends.py: the same steps, status and objective for every backend)
ACCEPTANCE = Acceptance(dual=1e-4, gap=1e-3)

#: backend option names for (feasibility, gap, iterations) from one Tolerance, checked
#: against each backend's settings. OSQP >= 1.0 spells polishing ``polishing``; its
#: ``raise_error=False`` is the option's value (report failures by status, which the
#: gateway reads), not a filter on its messages
_QPSOLVERS_OPTIONS: dict[str, Callable[[Tolerance], dict]] = {
    "clarabel": lambda t: {"tol_feas": t.feasibility, "tol_gap_abs": t.gap, "tol_gap_rel": t.gap},
    "osqp": lambda t: {
        "eps_abs": t.feasibility,
        "eps_rel": t.feasibility,
        "polishing": True,
        "max_iter": t.max_iter,
        "raise_error": False,
    },
    # the gap checked as well: ProxSuite's sparse solver (the one dexqp calls, registry.
    # SPARSE_ALWAYS) stops on its residuals 2.4e-5 from the optimum of a 3-variable QP
    # (tests/test_backends.py halfplane) without it, 1e-10 with it
    "proxqp": lambda t: {
        "eps_abs": t.feasibility,
        "eps_rel": 0.0,
        "check_duality_gap": True,
        "eps_duality_gap_abs": t.gap,
        "eps_duality_gap_rel": 0.0,
    },
    "piqp": lambda t: {
        "eps_abs": t.feasibility,
        "eps_rel": t.feasibility,
        "eps_duality_gap_abs": t.gap,
        "eps_duality_gap_rel": t.gap,
    },
    "scs": lambda t: {
        "eps_abs": t.feasibility,
        "eps_rel": t.feasibility,
        "max_iters": 5 * t.max_iter,
    },
    "ecos": lambda t: {"feastol": t.feasibility, "abstol": t.gap, "reltol": t.gap},
    "daqp": lambda t: {"primal_tol": t.feasibility},
    "highs": lambda t: {
        "primal_feasibility_tolerance": t.feasibility,
        "dual_feasibility_tolerance": t.feasibility,
    },
}

#: the same for the cvxpy routes (cvxpy hands the backend's own names on); cvxpy calls
#: OSQP's solve itself, so ``raise_error`` is not passed there
_CVXPY_OPTIONS: dict[str, Callable[[Tolerance], dict]] = {
    "clarabel": _QPSOLVERS_OPTIONS["clarabel"],
    "osqp": lambda t: {
        "eps_abs": t.feasibility,
        "eps_rel": t.feasibility,
        "polishing": True,
        "max_iter": t.max_iter,
    },
    "scs": _QPSOLVERS_OPTIONS["scs"],
}


def as_tolerance(tol: float | Tolerance | None) -> Tolerance | None:
    """A Tolerance from a number (feasibility = gap = tol, the step's budget) or itself."""
    if tol is None or isinstance(tol, Tolerance):
        return tol
    return Tolerance(float(tol), float(tol), TOLERANCES["step"].max_iter)


def backend_options(
    backend: str, tol: float | Tolerance | None = TOLERANCE, route: str = "qpsolvers"
) -> dict:
    """The options that ask ``backend`` for ``tol`` in its own names, for the qpsolvers
    route or the cvxpy route (``route="cvxpy"``); {} for the backend's defaults
    (``tol`` None, or a backend without tolerance settings such as quadprog)."""
    t = as_tolerance(tol)
    table = _CVXPY_OPTIONS if route == "cvxpy" else _QPSOLVERS_OPTIONS
    make = table.get(backend)
    return make(t) if make is not None and t is not None else {}
