"""Grasp analysis of a set of sites: quality metrics and the forces that hold a load.

:func:`site_metrics` evaluates :func:`dexqp.grasp.metrics.grasp_metrics` (force closure,
Ferrari-Canny epsilons for the L1 and L-infinity wrench spaces, hull volume,
grasp-matrix singular values, isotropy, task deficiency) for the sites of a
problem, with its contact model (hard or soft). :func:`site_forces` solves the
grasp force optimisation of :mod:`dexqp.grasp.forces` for the problem's ``[load]`` and,
with a hand, the joint torques ``tau_f = J_f^T f_f`` checked against the URDF efforts.
"""

from __future__ import annotations

import numpy as np

from dexqp.errors import NumericalError

LINF_AUTO_POINTS = 6561  # (m + 1)^n below which "auto" computes the L-infinity epsilon


def _arrays(points):
    return (
        np.stack([p.position for p in points]),
        np.stack([p.normal for p in points]),
        np.stack([p.t1 for p in points]),
        np.stack([p.t2 for p in points]),
    )


def frame_metrics(
    P, N, T1, T2, mu: float, k: int, center, rho: float, gamma, task, linf_mode: str = "auto"
):
    """:func:`dexqp.grasp.metrics.grasp_metrics` of sites given as arrays (n, 3); the L-infinity
    epsilon is computed for ``linf_mode`` "always", or "auto" when its hull has at most
    :data:`LINF_AUTO_POINTS` candidate points ``(m + 1)^n`` (m wrenches per site), and is
    skipped (None) if its hull is too large to enumerate."""
    from dexqp.grasp.metrics import grasp_metrics

    m = 2 * k if gamma else k
    linf = linf_mode == "always" or (linf_mode == "auto" and (m + 1) ** len(P) <= LINF_AUTO_POINTS)
    args = (P, N, T1, T2, mu, k, center, rho)
    try:
        return grasp_metrics(*args, gamma=gamma, task=task, linf=linf)
    except NumericalError:
        if not linf:
            raise
        return grasp_metrics(*args, gamma=gamma, task=task, linf=False)


def site_metrics(problem, points):
    """:class:`dexqp.grasp.metrics.GraspMetrics` of ``points`` (SurfacePoints) under ``problem``'s
    contact model; the L-infinity epsilon follows ``planner.metrics_linf``."""
    P, N, T1, T2 = _arrays(points)
    return frame_metrics(
        P,
        N,
        T1,
        T2,
        problem.contact.friction,
        problem.contact.cone_edges,
        problem.center,
        problem.rho,
        problem.contact.torsional_friction or None,
        (problem.task.t_plus, problem.task.t_minus),
        problem.settings.metrics_linf,
    )


def site_forces(problem, points, q=None) -> dict | None:
    """The ``forces`` block for ``problem.load`` at ``points`` (None without a load).

    With a hand and its configuration q, adds ``joint_torques`` {finger: tau (m_f,)}
    [N m], ``torques_within_limits`` and ``max_torque_ratio`` (|tau| / effort).
    """
    load = problem.load
    if load is None:
        return None
    from dexqp.grasp.forces import joint_torques, optimize_forces

    P, N, T1, T2 = _arrays(points)
    gamma = problem.contact.torsional_friction or None
    options = {
        "objective": load.objective,
        "margin": load.margin,
        "gamma": gamma,
        "names": [s.name for s in problem.sites],
    }
    if load.cone == "pyramid":
        options["k"] = load.cone_edges
    sol = optimize_forces(
        P,
        N,
        T1,
        T2,
        problem.contact.friction,
        problem.center,
        load.wrench(),
        cone=load.cone,
        **options,
    )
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


def metrics_of_result_json(data: dict, file: str | None = None):
    """:class:`dexqp.grasp.metrics.GraspMetrics` of the final sites of a ``dexqp.result/1`` object
    (its ``model`` block gives mu, k, rho, c and, if present, the torsional friction)."""
    from dexqp.errors import InputError

    def bad(key, expected, got=None):
        return InputError(key, expected, got, file)

    if not isinstance(data, dict) or data.get("schema") != "dexqp.result/1":
        raise bad(
            "schema",
            '"dexqp.result/1" (a file written by dexqp solve --json)',
            None if not isinstance(data, dict) else data.get("schema"),
        )
    try:
        model = data["model"]
        sites = data["sites"]
        P = np.array([s["position"] for s in sites], dtype=float).reshape(-1, 3)
        N = np.array([s["normal"] for s in sites], dtype=float).reshape(-1, 3)
        T1 = np.array([s["tangents"][0] for s in sites], dtype=float).reshape(-1, 3)
        T2 = np.array([s["tangents"][1] for s in sites], dtype=float).reshape(-1, 3)
        mu, k = float(model["friction"]), int(model["cone_edges"])
        rho, c = float(model["torque_scale"]), np.asarray(model["center_of_mass"], float)
        gamma = model.get("torsional_friction") or None
        task = (data["task"]["positive"], data["task"]["negative"])
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise bad("sites", f"the result's model, task and sites blocks ({exc})") from None
    return frame_metrics(P, N, T1, T2, mu, k, c, rho, gamma, task)


def metrics_of_file(path):
    """Metrics of a result JSON (its final sites) or of a task file (its start sites,
    projected onto the surface)."""
    import json
    from pathlib import Path

    from dexqp.errors import InputError

    path = Path(path)
    if path.suffix.lower() == ".json" and path.is_file():
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(
                "", f"valid JSON ({exc.msg} at line {exc.lineno})", file=str(path)
            ) from None
        if isinstance(data, dict) and "schema" in data:
            return metrics_of_result_json(data, str(path)), "final sites of the result"
    from dexqp.io.taskfile import load_task
    from dexqp.planning.planner import project_starts

    problem = load_task(path)
    return site_metrics(problem, project_starts(problem)), "start sites of the task"
