"""Time the grasp metrics and the grasp force optimisation routes.

Prints a markdown table of median wall times (time.perf_counter) over repeats:

- epsilon L1 and L-infinity of 4 sites on a sphere (k = 4 and 8 pyramid edges);
- force optimisation of a 3-finger grasp holding a load: SOC through clarabel directly,
  SOC through cvxpy (including cvxpy's problem compilation), pyramid QP through qpsolvers.

Usage: python benchmarks/bench_metrics.py [--repeat N]
"""

from __future__ import annotations

import common
import numpy as np

from dexqp.grasp import forces as F
from dexqp.grasp import metrics as M
from dexqp.grasp.contact import Contacts


def sphere_sites(directions, radius):
    N = np.asarray(directions, dtype=float)
    N = N / np.linalg.norm(N, axis=1, keepdims=True)
    a = np.array([0.0, 0.0, 1.0])
    T1 = np.cross(a, N)
    T1 /= np.linalg.norm(T1, axis=1, keepdims=True)
    T2 = np.cross(N, T1)
    return radius * N, N, T1, T2


def median_time(fn, repeat: int) -> float:
    """Median time [s] of fn() after one warm-up call (imports, caches)."""
    return common.median_time(fn, repeat, warmup=True)


def main() -> None:
    args = common.parser(__doc__, repeat=5).parse_args()

    rows = []
    radius, mu = 0.05, 0.5
    tetra = [[1.0, 0.9, 1.1], [1.0, -1.0, -0.9], [-1.1, 1.0, -1.0], [-1.0, -1.0, 1.0]]
    P, N, T1, T2 = sphere_sites(tetra, radius)
    for k in (4, 8):
        W = M.wrench_points(Contacts(P, N, T1, T2), mu, k, np.zeros(3), radius)
        eps1 = M.epsilon_l1(W)[0]
        rows.append(
            (
                f"epsilon L1, 4 sites, k={k}",
                median_time(lambda W=W: M.epsilon_l1(W), args.repeat),
                f"{eps1:.6g}",
            )
        )
        rep = args.repeat if k == 4 else max(1, min(args.repeat, 3))
        epsi = M.epsilon_linf(W)[0]
        rows.append(
            (
                f"epsilon Linf, 4 sites, k={k}",
                median_time(lambda W=W: M.epsilon_linf(W), rep),
                f"{epsi:.6g}",
            )
        )
    rows.append(
        (
            "grasp_metrics (all, linf), 4 sites, k=4",
            median_time(
                lambda: M.grasp_metrics(Contacts(P, N, T1, T2), mu, 4, np.zeros(3), radius),
                args.repeat,
            ),
            "",
        )
    )

    d = [[1.0, 0.1, -0.2], [-0.5, 0.85, 0.1], [-0.45, -0.8, -0.3]]
    P3, N3, T13, T23 = sphere_sites(d, radius)
    w = F.external_wrench(0.2, (0.1, -0.2, -1.0), task_wrench=[0.3, 0, 0.1, 0.004, -0.002, 0.003])
    c = np.zeros(3)
    cases = [
        (
            "forces SOC, clarabel direct",
            lambda: F.optimize_forces_soc(Contacts(P3, N3, T13, T23), mu, c, w, method="clarabel"),
        ),
        (
            "forces SOC, cvxpy (CLARABEL)",
            lambda: F.optimize_forces_soc(Contacts(P3, N3, T13, T23), mu, c, w, method="cvxpy"),
        ),
        (
            "forces pyramid k=8, qpsolvers clarabel",
            lambda: F.optimize_forces_pyramid(Contacts(P3, N3, T13, T23), mu, c, w, k=8),
        ),
        (
            "forces pyramid k=8, qpsolvers osqp",
            lambda: F.optimize_forces_pyramid(
                Contacts(P3, N3, T13, T23), mu, c, w, k=8, solver="osqp"
            ),
        ),
        (
            "forces SOC soft (gamma 3 mm), clarabel",
            lambda: F.optimize_forces_soc(Contacts(P3, N3, T13, T23), mu, c, w, gamma=0.003),
        ),
    ]
    for name, fn in cases:
        sol = fn()
        rows.append((f"{name} (3 sites)", median_time(fn, args.repeat), f"J={sol.objective:.6g}"))

    print(f"{common.machine()}; median of {args.repeat} repeats (Linf k=8: at most 3)\n")
    print("| case | median time [ms] | value |")
    print("|---|---:|---|")
    for name, t, value in rows:
        print(f"| {name} | {1e3 * t:.2f} | {value} |")


if __name__ == "__main__":
    main()
