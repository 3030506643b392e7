"""Figures of a manipulation (paper section 4): the path through M-space (Figure 4-1)
and an animation of the object and the hand, state by state.

- :func:`plot_m_space`: left, the states' path through (xi, pi, zeta), each event's
  state marked by its rule and kind (rule 2 "move"; rule 1 "migrate", "lift",
  "relocate", "place"), the start and the end, and the envelope's plane
  ``pi = min_manipulability``; right, ``T = A xi + B pi + C zeta`` and its three terms
  per state.
- :func:`animate_manipulation`: a GIF (matplotlib's Pillow writer), one frame per state
  (subsampled to ``max_frames``), in the base frame (the object frame at state 0, the
  palm fixed in it): the object's surface posed by ``x_base = R x + p``, its x and y
  axes from the centre of mass (so that a turn shows on a sphere), the commanded axis
  through the centre of mass, the contacts (object frame, posed) with their
  normals, every fingertip (filled when its site touches the object, hollow when the
  finger is lifted) and the hand's links (:func:`dexqp.hand.setup.hand_segments`;
  a lifted finger's dashed).

Needs matplotlib (``pip install "dexqp[plot]"``).
"""

from __future__ import annotations

import numpy as np

from dexqp.io.output import write_atomic
from dexqp.io.plotting import require_matplotlib, save_figure, set_equal, surface_grid
from dexqp.limits import shorten

#: how each kind of event is drawn: (marker, colour, label)
EVENT_STYLE = {
    "move": ("o", "tab:blue", "rule 2: move"),
    "migrate": ("s", "tab:orange", "rule 1: migrate"),
    "lift": ("^", "tab:red", "rule 1: lift"),
    "relocate": ("D", "tab:purple", "rule 1: relocate"),
    "place": ("v", "tab:green", "rule 1: place"),
}
#: faces of a mesh drawn per frame at most
MESH_FACES_DRAWN = 600


def m_space_path(result) -> np.ndarray:
    """The states' M-space coordinates (N, 4): xi, pi, zeta, T."""
    return np.array(
        [[s.m_space.xi, s.m_space.pi, s.m_space.zeta, s.m_space.T] for s in result.states]
    )


def plot_m_space(result, path, title: str | None = None) -> None:
    """Write a figure (PNG or any format matplotlib writes) of the path through M-space
    (module docstring)."""
    plt = require_matplotlib()
    pts = m_space_path(result)
    fig = plt.figure(figsize=(12, 5.2))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-", color="0.5", lw=1.2, zorder=1)
    for kind, (marker, colour, label) in EVENT_STYLE.items():
        idx = [e.state for e in result.events if e.kind == kind]
        if idx:
            p = pts[idx]
            ax.scatter(
                p[:, 0],
                p[:, 1],
                p[:, 2],
                marker=marker,
                color=colour,
                s=28,
                label=f"{label} ({len(idx)})",
                depthshade=False,
            )
    ax.scatter(*pts[0, :3], marker="o", color="k", s=70, label="state 0 (grasp)", depthshade=False)
    ax.scatter(
        *pts[-1, :3],
        marker="*",
        color="gold",
        edgecolor="k",
        s=200,
        label=f"end ({result.status})",
        depthshade=False,
    )
    env = result.motion.min_manipulability
    g = np.array([0.0, 1.0])
    X, Z = np.meshgrid(g, g)
    ax.plot_surface(X, np.full_like(X, env), Z, color="tab:red", alpha=0.08)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_zlim(0, 1)
    ax.set_xlabel(r"stability $\xi$")
    ax.set_ylabel(r"manipulability $\pi$")
    ax.set_zlabel(r"proximity to the goal $\zeta$")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title(f"path through M-space (envelope pi = {env:g} shaded)", fontsize=10)
    ax2 = fig.add_subplot(1, 2, 2)
    n = np.arange(len(pts))
    w = result.weights
    ax2.plot(
        n, pts[:, 3], "-", color="k", lw=2, label=f"T = {w.A:g} xi + {w.B:g} pi + {w.C:g} zeta"
    )
    ax2.plot(n, pts[:, 0], "-", lw=1, label="xi")
    ax2.plot(n, pts[:, 1], "-", lw=1, label="pi")
    ax2.plot(n, pts[:, 2], "-", lw=1, label="zeta")
    for kind, (marker, colour, _) in EVENT_STYLE.items():
        idx = [e.state for e in result.events if e.kind == kind]
        if idx:
            ax2.scatter(idx, pts[idx, 3], marker=marker, color=colour, s=22, zorder=3)
    ax2.axhline(env, color="tab:red", ls=":", lw=1, label="envelope on pi")
    ax2.set_xlabel("state (one per event)")
    ax2.set_ylabel("M-space coordinates and T")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=7)
    ax2.set_title(f"{len(result.events)} events, {result.gaits()} gaits", fontsize=10)
    fig.suptitle(f"{title or 'manipulation'}: {result.status}")
    save_figure(fig, path, 100)


def frame_states(n: int, max_frames: int) -> list[int]:
    """The states an animation shows: all of ``n`` when ``n <= max_frames``, else
    ``max_frames`` spread evenly, the first and the last always among them."""
    if n <= max_frames:
        return list(range(n))
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, max_frames)})


class _Scene:
    """What a frame draws, computed once per state (base frame)."""

    def __init__(self, result, problem):
        self.result = result
        self.surface = problem.surface
        self.setup = problem.hand
        c = np.asarray(result.model["center_of_mass"], dtype=float)
        self.center = c
        focus = np.array([ct.position for s in result.states for ct in s.contacts] or [c])
        self.grid = surface_grid(self.surface, focus)
        self.mesh = None
        if self.grid is None and getattr(self.surface, "kind", "") == "mesh":
            tri = self.surface.mesh
            faces = np.asarray(tri.faces)
            if len(faces) > MESH_FACES_DRAWN:
                faces = faces[np.linspace(0, len(faces) - 1, MESH_FACES_DRAWN).astype(int)]
            self.mesh = (np.asarray(tri.vertices, dtype=float), faces)
        self.by_state = {e.state: e for e in result.events}

    def pose(self, state):
        return state.object.matrix(), np.asarray(state.object.position, dtype=float)

    def segments(self, state) -> dict:
        """finger name -> (k, 3) polyline of the hand at the state (empty without a hand
        or joint angles)."""
        if self.setup is None or not state.q:
            return {}
        from dexqp.hand.setup import hand_segments

        hand = self.setup.hand
        q = hand.configuration(state.palm_position, state.palm_quaternion_xyzw, dict(state.q))
        return {f.name: seg for f, seg in zip(hand.fingers, hand_segments(hand, q))}

    def points(self, state) -> np.ndarray:
        """Every point a frame draws (for fixed axis limits)."""
        R, p = self.pose(state)
        parts = [self.center[None, :] + p]
        if self.grid is not None:
            parts.append(self.grid.reshape(-1, 3) @ R.T + p)
        elif self.mesh is not None:
            parts.append(self.mesh[0] @ R.T + p)
        parts += list(self.segments(state).values())
        parts += [np.asarray(v, dtype=float)[None, :] for v in state.fingertips.values()]
        return np.concatenate(parts)

    def draw(self, ax, state) -> None:
        R, p = self.pose(state)
        if self.grid is not None:
            g = self.grid @ R.T + p
            ax.plot_wireframe(g[..., 0], g[..., 1], g[..., 2], color="0.7", lw=0.4)
        elif self.mesh is not None:
            from mpl_toolkits.mplot3d.art3d import Poly3DCollection

            v, f = self.mesh
            tris = (v @ R.T + p)[f]
            ax.add_collection3d(
                Poly3DCollection(tris, facecolor="0.8", edgecolor="0.6", lw=0.1, alpha=0.3)
            )
        com = R @ self.center + p
        axis = np.asarray(self.result.motion.rotation_axis)
        half = 1.4 * float(self.surface.length_scale)
        line = np.array([com - half * axis, com + half * axis])
        ax.plot(line[:, 0], line[:, 1], line[:, 2], "--", color="tab:blue", lw=1)
        for k, colour in ((0, "tab:red"), (1, "tab:olive")):  # the object's x and y axes
            tip = com + 0.9 * float(self.surface.length_scale) * R[:, k]
            ax.plot(*np.array([com, tip]).T, "-", color=colour, lw=2.5)
        touching = {c.site for c in state.contacts}
        for name, seg in self.segments(state).items():
            lifted = name in state.fingertips and name not in touching
            ax.plot(
                seg[:, 0],
                seg[:, 1],
                seg[:, 2],
                "--" if lifted else "-",
                color="0.55" if lifted else "k",
                lw=1.5,
                marker="o",
                ms=2,
            )
        scale = 0.15 * half
        for c in state.contacts:
            x = R @ c.position + p
            n = R @ c.normal
            ax.scatter(*x, color="tab:red", s=25, depthshade=False)
            ax.plot(*np.array([x, x + scale * n]).T, "-", color="tab:red", lw=1)
        for name, tip in state.fingertips.items():
            tip = np.asarray(tip, dtype=float)
            if name in touching:
                ax.scatter(*tip, color="tab:green", s=40, depthshade=False)
            else:
                ax.scatter(*tip, facecolor="none", edgecolor="0.4", s=60, lw=1.5, depthshade=False)
            ax.text(*tip, f" {name}", fontsize=7, color="0.3")

    def title(self, state) -> str:
        e = self.by_state.get(state.index)
        what = (
            "state 0: the grasp"
            if e is None
            else (
                f"state {state.index}: rule {e.rule} {e.kind}"
                + (f" {e.finger}" if e.finger else "")
            )
        )
        m = state.m_space
        return (
            f"{what}\ns = {state.progress:.2f}, xi {m.xi:.2f}, pi {m.pi:.2f}, "
            f"zeta {m.zeta:.2f}, T {m.T:.2f}"
        )


def animate_manipulation(
    result, problem, path, max_frames: int = 120, fps: float = 4.0, title: str | None = None
) -> int:
    """Write a GIF of the manipulation (module docstring), one frame per state (at most
    ``max_frames``, :func:`frame_states`); ``problem`` gives the surface and the hand.
    Returns the number of frames."""
    plt = require_matplotlib()
    from matplotlib.animation import FuncAnimation, PillowWriter

    scene = _Scene(result, problem)
    shown = frame_states(len(result.states), max_frames)
    pts = np.concatenate([scene.points(result.states[i]) for i in shown])
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    name = shorten(title or problem.name)

    def frame(k):
        ax.cla()
        state = result.states[shown[k]]
        scene.draw(ax, state)
        set_equal(ax, pts)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(f"{name}: {scene.title(state)}", fontsize=9)
        fig.subplots_adjust(left=0.0, right=0.95, bottom=0.03, top=0.92)
        return []

    anim = FuncAnimation(fig, frame, frames=len(shown), blit=False)
    try:
        write_atomic(
            path, lambda tmp: anim.save(tmp, writer=PillowWriter(fps=fps), dpi=80), "--animate"
        )
    finally:
        plt.close(fig)
    return len(shown)
