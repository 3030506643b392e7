"""The one QP gateway: every QP of the package is solved here, by a named backend.

Imports only :mod:`dexqp.errors`, numpy, scipy and the backends themselves. Code
elsewhere imports these names from ``dexqp.solvers``, never from its modules.
"""

from dexqp.solvers.backends import (
    QPResult,
    available_solvers,
    check_solver,
    describe_solvers,
    solve_qp,
    solve_with_policy,
)

__all__ = [
    "QPResult",
    "available_solvers",
    "check_solver",
    "describe_solvers",
    "solve_qp",
    "solve_with_policy",
]
