"""Shared drawing for the paper's Figures 3-1 and 3-2: the migrating site's path on the
unrolled infinite cylinder (angle about the axis, height), over the objective as a
function of that site's position (the other sites held where they end), and the
objective per step."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dexqp.planning.planner import Planner  # noqa: E402


def draw(result, site: int, path, title: str, center_deg: float = 0.0):
    """Angles are drawn in [center_deg - 180, center_deg + 180)."""
    problem = result.problem
    cyl = problem.surface
    R = cyl.radius
    planner = Planner(problem)
    final = list(result.sites)
    th = np.linspace(center_deg - 180, center_deg + 180, 181)
    wrap = lambda a: (a - center_deg + 180) % 360 + center_deg - 180  # noqa: E731
    z = np.linspace(-2.0 * R, 2.0 * R, 81)
    phi = np.empty((z.size, th.size))
    for a, zz in enumerate(z):
        for b, tt in enumerate(np.radians(th)):
            pts = list(final)
            pts[site] = cyl.locate([R * np.cos(tt), R * np.sin(tt), zz])
            phi[a, b] = planner.objective(pts)
    hist = np.stack([h.sites[site] for h in result.history])
    ang = wrap(np.degrees(np.arctan2(hist[:, 1], hist[:, 0])))
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.6), gridspec_kw={"width_ratios": [2, 1]})
    cs = ax.contourf(th, z * 1e3, phi, levels=24, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="objective with this site here  [N$^2$]")
    ax.plot(ang, hist[:, 2] * 1e3, "w.-", lw=1.5, ms=5)
    ax.plot(ang[0], hist[0, 2] * 1e3, "wo", ms=9, label="start")
    ax.plot(ang[-1], hist[-1, 2] * 1e3, "r*", ms=16, label="end")
    for i, spec in enumerate(problem.sites):
        if spec.fixed:
            p = result.sites[i].position
            ax.plot(
                wrap(np.degrees(np.arctan2(p[1], p[0]))),
                p[2] * 1e3,
                "ks",
                ms=9,
                label=f"fixed site {spec.name!r}",
            )
    ax.set_xlabel("angle about the axis [deg] (+90 = top, +y)")
    ax.set_ylabel("height z [mm]")
    ax.set_title(title)
    ax.legend(loc="lower left", fontsize=8)
    it = [h.iteration for h in result.history]
    obj = np.array([h.objective for h in result.history])
    ax2.semilogy(it, np.maximum(obj, 1e-16), "o-")
    ax2.set_xlabel("step QPs solved")
    ax2.set_ylabel("objective [N$^2$] (0 drawn at 1e-16)")
    ax2.set_title(f"{result.status}: objective {result.objective:.4g}")
    ax2.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
