"""The QP backends: which are installed, what each is, and the form its matrices take.

Names are qpsolvers' (``clarabel``, ``osqp``, ``daqp``, ...) plus the cvxpy routes
(``cvxpy-clarabel``, ``cvxpy-osqp``, ``cvxpy-scs``, and the ``cvxpy-rebuild-*`` benchmark
baselines). qpsolvers is imported only when a backend is asked for, cvxpy only when a
cvxpy route is.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from dexqp.errors import SolverNotFound
from dexqp.solvers.tolerances import TOLERANCE, backend_options

#: installable package per backend name (pip install "dexqp[backends]" installs the usual ones)
EXTRAS = {
    "clarabel": "clarabel",
    "osqp": "osqp",
    "proxqp": "proxsuite",
    "daqp": "daqp",
    "quadprog": "quadprog",
    "piqp": "piqp",
    "highs": "highspy",
    "scs": "scs",
    "ecos": "ecos",
    "cvxopt": "cvxopt",
    "gurobi": "gurobipy",
    "mosek": "mosek",
    "qpalm": "qpalm",
    "qpoases": "qpoases",
    "qpswift": "qpSWIFT",
    "hpipm": "hpipm",
    "jaxopt_osqp": "jaxopt",
    "kvxopt": "kvxopt",
    "nppro": "nppro",
    "sip": "sip",
    "pdhcg": "pdhcg",
    "copt": "coptpy",
    "pyqpmad": "pyqpmad",
    "qpax": "qpax",
}


@dataclass(frozen=True)
class BackendInfo:
    """What a backend is (``dexqp solvers`` and docs/backends.md show these).

    Attributes:
        name: qpsolvers' name.
        kind: family of the algorithm: "active set", "interior point", "ADMM",
            "augmented Lagrangian", ...
        method: one line on the algorithm (from the backend's documentation).
        warm_start: whether the backend uses a primal start given as ``initvals``.
        notes: caveats for the step QPs.
    """

    name: str
    kind: str
    method: str
    warm_start: bool
    notes: str = ""


#: the backends dexqp knows (kinds from each solver's documentation; see docs/backends.md)
BACKEND_INFO = {
    "clarabel": BackendInfo(
        "clarabel",
        "interior point",
        "primal-dual interior point for conic programs with a quadratic objective "
        "(homogeneous embedding)",
        False,
    ),
    "ecos": BackendInfo(
        "ecos",
        "interior point",
        "primal-dual interior point for second-order cone programs; qpsolvers rewrites "
        "the QP as an SOCP through a Cholesky factor of P",
        False,
        "needs P positive definite; infinite bounds are dropped by dexqp before the call",
    ),
    "piqp": BackendInfo(
        "piqp",
        "interior point",
        "proximal interior point (infeasible interior point + proximal method of multipliers)",
        False,
    ),
    "cvxopt": BackendInfo("cvxopt", "interior point", "primal-dual interior point (coneqp)", True),
    "qpswift": BackendInfo(
        "qpswift", "interior point", "primal-dual interior point (embedded)", False
    ),
    "hpipm": BackendInfo(
        "hpipm", "interior point", "interior point for structured (OCP) QPs", True
    ),
    "mosek": BackendInfo("mosek", "interior point", "conic interior point", False),
    "gurobi": BackendInfo("gurobi", "interior point", "barrier (default for QP)", False),
    "daqp": BackendInfo(
        "daqp",
        "active set",
        "dual active set with recursive LDL^T updates (embedded)",
        True,
        "needs P positive definite (the step QPs' small regularisation makes it so)",
    ),
    "quadprog": BackendInfo(
        "quadprog",
        "active set",
        "Goldfarb-Idnani dual active set for strictly convex QPs",
        False,
        "needs P positive definite",
    ),
    "qpoases": BackendInfo("qpoases", "active set", "online (parametric) active set", False),
    "pyqpmad": BackendInfo(
        "pyqpmad", "active set", "Goldfarb-Idnani dual active set (qpmad)", False
    ),
    "highs": BackendInfo(
        "highs",
        "active set",
        "HiGHS' QP solver: a primal active-set method (QUASS), run when the problem has a "
        "quadratic objective",
        False,
        "qpsolvers' wrapper ignores warm starts",
    ),
    "proxqp": BackendInfo(
        "proxqp",
        "augmented Lagrangian",
        "primal-dual proximal augmented Lagrangian (ProxSuite)",
        True,
        "gets sparse matrices at every size: its dense solver is not reproducible (SPARSE_ALWAYS)",
    ),
    "qpalm": BackendInfo("qpalm", "augmented Lagrangian", "proximal augmented Lagrangian", True),
    "osqp": BackendInfo(
        "osqp",
        "ADMM",
        "operator splitting (ADMM) with solution polishing",
        True,
        "first-order: accurate answers need polishing (on) and many iterations",
    ),
    "scs": BackendInfo(
        "scs",
        "ADMM",
        "operator splitting (ADMM) on the homogeneous self-dual embedding of a conic program",
        True,
        "first-order, no polishing: answers are accurate to about its eps only",
    ),
    "jaxopt_osqp": BackendInfo("jaxopt_osqp", "ADMM", "OSQP's ADMM in JAX", True),
    "pdhcg": BackendInfo("pdhcg", "first order", "primal-dual hybrid conjugate gradient", False),
}

#: backends qpsolvers takes both dense and sparse matrices for get dense ones up to this
#: many variables (the step QPs are 14 to ~200 variables: dense factorisations are faster
#: there), sparse ones above
DENSE_LIMIT = 300
#: backends that get sparse matrices at every size although qpsolvers takes both, and why.
#: ProxSuite's dense solver (0.8) is not reproducible: the same QP, bit for bit, gets
#: answers 1e-15 apart depending on where the process's heap puts its workspace (the
#: previous solve's size decides it; the inputs' own alignment does not), and a plan
#: amplifies that into another grasp (the sphere hand example: 0.07 or 9.3 mm from
#: clarabel's by what ran before). Its sparse solver answers the same bits every time.
SPARSE_ALWAYS = {
    "proxqp": "ProxSuite's dense solver depends on its workspace's address (not reproducible)",
}

#: cvxpy's solver name per cvxpy route
CVXPY_SOLVERS = {"clarabel": "CLARABEL", "osqp": "OSQP", "scs": "SCS"}
CVXPY_PREFIX = "cvxpy-"
CVXPY_REBUILD_PREFIX = "cvxpy-rebuild-"


# -- names -----------------------------------------------------------------------------


def available_solvers() -> list[str]:
    """Names of the QP backends installed (as qpsolvers reports them)."""
    import qpsolvers

    return list(qpsolvers.available_solvers)


@functools.lru_cache(maxsize=1)
def _cvxpy_installed() -> frozenset[str]:
    """cvxpy's installed solvers (asked once: cvxpy.installed_solvers() takes ms)."""
    try:
        import cvxpy
    except ImportError:
        return frozenset()
    return frozenset(cvxpy.installed_solvers())


def cvxpy_routes(rebuild: bool = False) -> list[str]:
    """The cvxpy routes installed: ``cvxpy-<backend>`` (``cvxpy-rebuild-<backend>`` with
    ``rebuild``) for each of clarabel, osqp, scs that cvxpy finds."""
    inst = _cvxpy_installed()
    prefix = CVXPY_REBUILD_PREFIX if rebuild else CVXPY_PREFIX
    return [prefix + b for b, name in CVXPY_SOLVERS.items() if name in inst]


def all_solvers() -> list[str]:
    """Every name :func:`dexqp.solvers.solve_qp` accepts here: qpsolvers backends, then
    cvxpy routes."""
    return available_solvers() + cvxpy_routes()


def split_cvxpy(name: str) -> tuple[str, bool] | None:
    """(underlying backend, rebuild) for a cvxpy route name, else None."""
    if name.startswith(CVXPY_REBUILD_PREFIX):
        return name[len(CVXPY_REBUILD_PREFIX) :], True
    if name.startswith(CVXPY_PREFIX):
        return name[len(CVXPY_PREFIX) :], False
    return None


def check_solver(name: str) -> str:
    """``name`` if it is an installed backend or cvxpy route, else :class:`SolverNotFound`
    listing the available ones and the package that installs the one asked for."""
    avail = available_solvers()
    if name in avail:
        return name
    split = split_cvxpy(name)
    if split is not None and split[0] in CVXPY_SOLVERS:
        if split[0].upper() in _cvxpy_installed():
            return name
    routes = cvxpy_routes()
    hint = ""
    if split is not None:
        backend = split[0]
        if backend in CVXPY_SOLVERS:
            hint = f" (install it with: pip install cvxpy {EXTRAS.get(backend, backend)})"
        else:
            hint = f" (cvxpy routes exist for {', '.join(CVXPY_SOLVERS)})"
    elif name in EXTRAS:
        hint = f" (install it with: pip install {EXTRAS[name]})"
    listing = f"one of the installed QP backends {avail}"
    if routes:
        listing += f" or cvxpy routes {routes}"
    raise SolverNotFound("solver", listing + hint, name)


# -- matrices --------------------------------------------------------------------------


def matrices(solver: str) -> str:
    """ "sparse", "dense" or "both": the matrices qpsolvers' wrapper of ``solver`` takes
    without converting them (from ``qpsolvers.sparse_solvers`` / ``dense_solvers``)."""
    import qpsolvers

    sparse, dense = solver in qpsolvers.sparse_solvers, solver in qpsolvers.dense_solvers
    if sparse and dense:
        return "both"
    return "sparse" if sparse else "dense"


@functools.lru_cache(maxsize=64)
def _matrices_cached(solver: str) -> str:
    return matrices(solver)


def matrix_format(solver: str, n: int) -> str:
    """ "sparse" or "dense": the form in which ``solver`` gets the matrices for n variables
    (a backend that takes both gets dense ones up to :data:`DENSE_LIMIT` variables, but
    those of :data:`SPARSE_ALWAYS` sparse ones at every size)."""
    fmt = _matrices_cached(solver)
    if fmt == "both" and solver in SPARSE_ALWAYS:
        return "sparse"
    if fmt == "both":
        return "dense" if n <= DENSE_LIMIT else "sparse"
    return fmt


def warm_starts(solver: str) -> bool:
    """Whether ``solver`` uses a primal start given as ``initvals``."""
    info = BACKEND_INFO.get(solver)
    return info is not None and info.warm_start


# -- listing ---------------------------------------------------------------------------


def describe_solvers() -> list[dict]:
    """One record per usable name: the installed qpsolvers backends, then the cvxpy
    routes (Parameters, compiled once) and their rebuild-every-step baselines.

    Keys: name, route, kind, method, matrices, warm_start, tolerance_options, notes.
    """
    out = []
    for name in available_solvers():
        info = BACKEND_INFO.get(
            name, BackendInfo(name, "unknown", "see qpsolvers' documentation", False)
        )
        out.append(
            {
                "name": name,
                "route": "qpsolvers",
                "kind": info.kind,
                "method": info.method,
                "matrices": matrices(name),
                "warm_start": info.warm_start,
                "tolerance_options": sorted(backend_options(name, TOLERANCE)),
                "notes": info.notes,
            }
        )
    for rebuild in (False, True):
        for name in cvxpy_routes(rebuild):
            backend = split_cvxpy(name)[0]
            info = BACKEND_INFO[backend]
            out.append(
                {
                    "name": name,
                    "route": "cvxpy rebuilt every call (benchmark baseline)"
                    if rebuild
                    else "cvxpy DPP Parameters, compiled once",
                    "kind": info.kind,
                    "method": info.method,
                    "matrices": "sparse",
                    "warm_start": backend in ("osqp", "scs"),
                    "tolerance_options": sorted(backend_options(backend, TOLERANCE, "cvxpy")),
                    "notes": "",
                }
            )
    return out


def format_solvers() -> str:
    """What ``dexqp solvers`` prints: one row per :func:`describe_solvers` record."""
    rows = describe_solvers()
    head = ("name", "kind", "matrices", "warm start", "route")
    table = [head] + [
        (r["name"], r["kind"], r["matrices"], "yes" if r["warm_start"] else "no", r["route"])
        for r in rows
    ]
    widths = [max(len(row[i]) for row in table) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append(f"tolerance asked of every backend: {TOLERANCE:g} (docs/backends.md)")
    return "\n".join(lines)
