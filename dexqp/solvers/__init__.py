"""The one QP gateway: every QP of the package is solved here, by a named backend.

Modules: :mod:`~dexqp.solvers.gateway` (``solve_qp``, ``solve_with_policy``,
``QPResult``, ``recording``), :mod:`~dexqp.solvers.registry` (the installed backends,
their matrices and descriptions), :mod:`~dexqp.solvers.tolerances` (the one tolerance
table and the answer checks), :mod:`~dexqp.solvers.cvxpy_route` (the cvxpy Parameters
routes). Imports only :mod:`dexqp.errors` and numpy at import time: qpsolvers and scipy
are imported on the first solve, cvxpy only when a cvxpy route is used.
"""

from dexqp.solvers.gateway import QPResult, recording, solve_qp, solve_with_policy
from dexqp.solvers.registry import (
    all_solvers,
    available_solvers,
    check_solver,
    cvxpy_routes,
    describe_solvers,
    format_solvers,
)
from dexqp.solvers.tolerances import TOLERANCE, TOLERANCES, Tolerance

__all__ = [
    "TOLERANCE",
    "TOLERANCES",
    "QPResult",
    "Tolerance",
    "all_solvers",
    "available_solvers",
    "check_solver",
    "cvxpy_routes",
    "describe_solvers",
    "format_solvers",
    "recording",
    "solve_qp",
    "solve_with_policy",
]
