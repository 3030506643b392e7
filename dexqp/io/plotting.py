"""Figures: the object, the sites' paths over it, and the objective per iteration.

Needs matplotlib (``pip install "dexqp[plot]"``); nothing else in dexqp does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dexqp.errors import InputError
from dexqp.io.output import check_output, write_atomic
from dexqp.limits import shorten


def save_figure(fig, path: str, dpi: int) -> None:
    """Lay out ``fig``, write it to ``path`` atomically (a PNG, ``--plot``'s file) at
    ``dpi``, and close it whatever happens."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    try:
        write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=dpi), "--plot")
    finally:
        plt.close(fig)


def require_matplotlib():
    """Import matplotlib with the non-interactive Agg backend, or a clear InputError."""
    try:
        import matplotlib
    except ImportError:
        raise InputError("--plot", 'matplotlib (pip install "dexqp[plot]")', None) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def check_plot_output(path, inputs=()) -> None:
    """``--plot OUT``: a writable path (:func:`dexqp.io.output.check_output`) whose suffix
    is a format matplotlib writes (``.png``, ``.pdf``, ``.svg``, ...), checked before
    planning."""
    plt = require_matplotlib()
    check_output(path, inputs, "--plot")
    fig = plt.figure()
    try:
        formats = fig.canvas.get_supported_filetypes()
    finally:
        plt.close(fig)
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in formats:
        raise InputError("--plot", f"a file ending in one of {sorted(formats)}", str(path))


def surface_grid(surface, focus: np.ndarray) -> np.ndarray | None:
    """The wireframe grid (a, b, 3) [m] of an analytic surface, object frame: a sphere's
    or an ellipsoid's meridians and parallels, a cylinder's rings (an infinite cylinder
    cut around the points ``focus`` (m, 3)); None for a mesh or another surface."""
    kind = surface.kind
    u = np.linspace(0, 2 * np.pi, 49)
    if kind in ("sphere", "ellipsoid"):
        v = np.linspace(0, np.pi, 25)
        radii = np.full(3, surface.radius) if kind == "sphere" else surface.radii
        x = np.outer(np.cos(u), np.sin(v))
        y = np.outer(np.sin(u), np.sin(v))
        z = np.outer(np.ones_like(u), np.cos(v))
        pts = np.stack([x, y, z], -1) * radii
        if kind == "ellipsoid":
            pts = pts @ surface.R.T
        return pts + surface.center
    if kind in ("infinite_cylinder", "cylinder"):
        R = surface.radius
        along = (focus - surface.center) @ surface.axis
        if kind == "cylinder":
            lo, hi = -surface.height / 2, surface.height / 2
        else:
            lo, hi = min(along.min(), -R) - 0.5 * R, max(along.max(), R) + 0.5 * R
        h = np.linspace(lo, hi, 13)
        e1, e2, ax3 = surface.R[:, 0], surface.R[:, 1], surface.R[:, 2]
        ring = R * (np.cos(u)[:, None] * e1 + np.sin(u)[:, None] * e2)
        return surface.center + ring[:, None, :] + h[None, :, None] * ax3
    return None


def _surface_wire(ax, surface, focus: np.ndarray) -> np.ndarray:
    """Draw the surface as a light wireframe around the points ``focus`` (m, 3);
    returns the points drawn, (p, 3)."""
    pts = surface_grid(surface, focus)
    if pts is not None:
        ax.plot_wireframe(pts[..., 0], pts[..., 1], pts[..., 2], color="0.75", lw=0.4)
        return pts.reshape(-1, 3)
    if surface.kind == "mesh":
        tri = surface.mesh
        faces = tri.faces
        if len(faces) > 4000:
            faces = faces[np.linspace(0, len(faces) - 1, 4000).astype(int)]
        ax.plot_trisurf(
            tri.vertices[:, 0],
            tri.vertices[:, 1],
            tri.vertices[:, 2],
            triangles=faces,
            color="0.8",
            alpha=0.25,
            lw=0.1,
            edgecolor="0.6",
        )
        return np.asarray(tri.vertices)
    return focus


def set_equal(ax, pts: np.ndarray):
    c = 0.5 * (pts.max(0) + pts.min(0))
    r = 0.55 * float(np.max(pts.max(0) - pts.min(0)))
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))


def plot_result(result, path, title: str | None = None):
    """Write a PNG: left, the sites' paths on the object (start o, end *, inward normal at
    the end); right, the objective per accepted step."""
    plt = require_matplotlib()
    problem = result.problem
    paths = np.stack([h.sites for h in result.history])  # (m, n, 3)
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    drawn = _surface_wire(ax, problem.surface, paths.reshape(-1, 3))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    scale = 0.4 * problem.rho
    for i, spec in enumerate(problem.sites):
        c = colours[i % len(colours)]
        p = paths[:, i]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", color=c, lw=2, label=spec.name)
        ax.scatter(*p[0], color=c, marker="o", s=30)
        ax.scatter(*p[-1], color=c, marker="*", s=90)
        n = result.sites[i].normal
        q = p[-1] + scale * n
        ax.quiver(*q, *(-scale * n), color=c, lw=1.5, arrow_length_ratio=0.3)
    setup = problem.hand
    if setup is not None and result.q is not None:
        from dexqp.hand.manipulability import ellipsoids
        from dexqp.hand.setup import hand_segments

        segs = hand_segments(setup.hand, result.q)
        for seg in segs:
            ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], "-o", color="k", lw=1.5, ms=2)
        drawn = np.concatenate([drawn] + segs)
        # velocity ellipsoid of each fingertip (axes s_i u_i), scaled for display
        tips = setup.hand.fingertip_positions(result.q)
        t = np.linspace(0, 2 * np.pi, 40)
        for f in setup.fingers:
            e = ellipsoids(setup.hand.finger_jacobian(result.q, f))
            axes = e.velocity_axes.T * (
                0.3 * problem.rho / max(float(np.max(e.singular_values)), 1e-12)
            )
            c = tips[setup.hand.finger_names.index(f)]
            for a, b in ((0, 1), (1, 2), (0, 2)):
                ring = c + np.outer(np.cos(t), axes[a]) + np.outer(np.sin(t), axes[b])
                ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], "-", color="tab:purple", lw=0.7)
    set_equal(ax, np.concatenate([drawn, paths.reshape(-1, 3)]))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"{shorten(problem.name)}: {result.status}")
    ax2 = fig.add_subplot(1, 2, 2)
    it = [h.iteration for h in result.history]
    obj = np.array([h.objective for h in result.history])
    floor = 1e-16
    ax2.semilogy(it, np.maximum(obj, floor), "o-", label="wrench objective")
    if result.history and result.history[0].manipulability_error is not None:
        man = np.array([h.manipulability_error for h in result.history])
        ax2.semilogy(it, np.maximum(man, floor), "s-", label="lambda_m |r|^2 (manipulability)")
        ax2.legend(fontsize=8)
    ax2.set_xlabel("step QPs solved")
    ax2.set_ylabel("objective  sum w delta^2  [N^2]  (0 drawn at 1e-16)")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.set_title(f"final objective {result.objective:.3g}")
    save_figure(fig, path, 110)


def plot_validation(validation, path: str) -> None:
    """The object's displacement [mm] and rotation [deg] against time, one line per
    disturbance direction (a :class:`dexqp.validation.protocol.Validation`), with the
    hold criterion dashed."""
    plt = require_matplotlib()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for d in validation.directions:
        style = "-" if d.held else "--"
        a.plot(d.times, np.maximum(d.displacement * 1e3, 1e-3), style, label=d.direction)
        b.plot(d.times, np.maximum(d.rotation, 1e-3), style, label=d.direction)
    proto = validation.protocol
    a.axhline(proto["max_displacement_m"] * 1e3, color="k", ls=":", lw=1)
    b.axhline(proto["max_rotation_deg"], color="k", ls=":", lw=1)
    a.set(xlabel="time under the disturbance [s]", ylabel="displacement [mm]", yscale="log")
    b.set(xlabel="time under the disturbance [s]", ylabel="rotation [deg]", yscale="log")
    a.set_ylim(bottom=1e-2)  # [mm]; smaller values are drawn at the floor
    b.set_ylim(bottom=1e-2)  # [deg]
    a.legend(title="direction", fontsize=8)
    fig.suptitle(
        f"{validation.result or 'result'}: {validation.held_count}/6 held "
        f"({validation.mode}, grip {validation.grip_force:g} N)"
    )
    save_figure(fig, path, 110)
