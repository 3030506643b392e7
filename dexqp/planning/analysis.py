"""Grasp analysis of a set of sites: quality metrics and the forces that hold a load.

:func:`site_metrics` evaluates :func:`dexqp.grasp.metrics.grasp_metrics` (force closure,
Ferrari-Canny epsilons for the L1 and L-infinity wrench spaces, hull volume,
grasp-matrix singular values, isotropy, task deficiency) for the sites of a
problem, with its contact model (hard or soft). :func:`site_forces` solves the
grasp force optimisation of :mod:`dexqp.grasp.forces` for the problem's ``[load]`` and,
with a hand, the joint torques ``tau_f = J_f^T f_f`` checked against the URDF efforts.
"""

from __future__ import annotations

from dexqp.errors import NumericalError, SolverFailure
from dexqp.grasp.contact import Contacts

LINF_AUTO_POINTS = 6561  # (m + 1)^n below which "auto" computes the L-infinity epsilon


def contact_metrics(
    contacts: Contacts,
    mu: float,
    k: int,
    center,
    rho: float,
    gamma,
    task,
    linf_mode: str = "auto",
):
    """:func:`dexqp.grasp.metrics.grasp_metrics` of ``contacts``; the L-infinity epsilon is
    computed for ``linf_mode`` "always", or "auto" when its hull has at most
    :data:`LINF_AUTO_POINTS` candidate points ``(m + 1)^n`` (m wrenches per site), and is
    skipped (None) if its hull is too large to enumerate."""
    from dexqp.grasp.metrics import grasp_metrics  # scipy's hull and LP: loaded when used

    m = 2 * k if gamma else k
    linf = linf_mode == "always" or (
        linf_mode == "auto" and (m + 1) ** contacts.n <= LINF_AUTO_POINTS
    )
    args = (contacts, mu, k, center, rho)
    try:
        return grasp_metrics(*args, gamma=gamma, task=task, linf=linf)
    except NumericalError:
        if not linf:
            raise
        return grasp_metrics(*args, gamma=gamma, task=task, linf=False)


def site_metrics(problem, points):
    """:class:`dexqp.grasp.metrics.GraspMetrics` of ``points`` (SurfacePoints) under ``problem``'s
    contact model; the L-infinity epsilon follows ``planner.metrics_linf``."""
    return contact_metrics(
        Contacts.from_points(points, derivatives=False),
        problem.contact.friction,
        problem.contact.cone_edges,
        problem.center,
        problem.rho,
        problem.contact.torsional_friction or None,
        (problem.task.t_plus, problem.task.t_minus),
        problem.settings.metrics_linf,
    )


def failed_forces(load, message: str) -> dict:
    """The ``forces`` block when the force optimisation itself failed (a backend that
    returned no answer, or one that misses its equilibrium or cone check): ``status``
    "failed", ``feasible`` false, the backend's ``message``, no forces."""
    return {
        "external_wrench": [float(v) for v in load.wrench()],
        "contacts": [],
        "cone": load.cone,
        "status": "failed",
        "feasible": False,
        "method": None,
        "message": message,
    }


def site_forces(problem, points, q=None) -> dict | None:
    """The ``forces`` block for ``problem.load`` at ``points`` (None without a load).

    With a hand and its configuration q, adds ``joint_torques`` {finger: tau (m_f,)}
    [N m], ``torques_within_limits`` and ``max_torque_ratio`` (|tau| / effort).
    """
    load = problem.load
    if load is None:
        return None
    from dexqp.grasp.forces import joint_torques, optimize_forces  # clarabel: loaded when used

    gamma = problem.contact.torsional_friction or None
    options = {
        "objective": load.objective,
        "margin": load.margin,
        "gamma": gamma,
        "names": [s.name for s in problem.sites],
    }
    if load.cone == "pyramid":
        options["k"] = load.cone_edges
    try:
        sol = optimize_forces(
            Contacts.from_points(points, derivatives=False),
            problem.contact.friction,
            problem.center,
            load.wrench(),
            cone=load.cone,
            **options,
        )
    except SolverFailure as exc:  # reported in the block, the plan's answer kept
        return failed_forces(load, str(exc))
    out = sol.to_json()
    setup = problem.hand
    if setup is not None and q is not None and sol.feasible:
        jac = [setup.hand.finger_jacobian(q, f) for f in setup.fingers]
        effort = [
            setup.hand.effort[list(setup.hand.finger(f).joint_indices)] for f in setup.fingers
        ]
        tau = joint_torques(jac, sol.forces, effort)
        out["joint_torques"] = {
            f: [float(v) for v in t] for f, t in zip(setup.fingers, tau.torques)
        }
        out["torques_within_limits"] = bool(tau.within_limits)
        out["max_torque_ratio"] = float(tau.max_ratio)
    return out
