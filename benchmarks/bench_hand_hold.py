"""Do the Utah/MIT examples hold in both validation modes, and is the squeeze the planned one?

    python benchmarks/bench_hand_hold.py [--hand DESCRIPTION.toml] [--grip 3,4,5]

For the sphere and the egg examples (examples/tasks/utah_mit_sphere.toml,
utah_mit_mesh.toml), each planned as shipped ("default": ``task.hold`` "auto", 0 with a
hand) and with an explicit hold (``m g / 3 N`` for the sphere's 0.2 kg load, 0.654; 0.5
for the egg): ``dexqp validate`` in fingertips and hand mode at each grip. A cell is
``held/6``, the directions (``H`` held, ``x`` slipped; +x -x +y -y +z -z) and, from
the validation's ``rest`` block (dexqp/validation/realised.py), the largest distance
between a site and the contacts that realise it at rest, with "off" when that exceeds
the 1 mm tolerance (the simulated contacts are not the planned ones).
``--sphere-radii`` plans the sphere example at other radii (the same 0.2 kg load and
hold), ``--no-egg`` leaves the egg out. ``--hand`` replaces the examples'
``description = "utah_mit"`` by another hand description file (e.g. a copy of a
branch's), to compare geometries. ``--predict``
adds, per grasp and grip, the directions whose load capacity
(:func:`dexqp.grasp.load_share.load_capacity`, the validation's squeeze and normals)
reaches ``m g`` with every contact sticking, for equal contact stiffness (the planner's
``task.hold``) and for the hand's fingertip stiffness ``K_i = (J_i K_p^-1 J_i^T)^-1``
(``J_i`` the validation's Jacobian at site i, equal joint gains: only the ratios
matter). Prints markdown.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from common import TASKS, machine

from dexqp import load_task, plan
from dexqp.errors import DexqpError
from dexqp.validation import validate


def task_text(
    name: str, hold: float | None, hand: str | None, radius: float | None = None, tasks=TASKS
) -> str:
    """The example's task file, its relative mesh path made absolute, with the hold, the
    hand description and the sphere's radius [m] replaced when given."""
    text = (tasks / name).read_text()
    if radius is not None:
        text = text.replace("radius = 0.035 ", f"radius = {radius} ", 1)
    text = text.replace('file = "../', f'file = "{(TASKS.parent).as_posix()}/')
    if hold is not None:
        text = text.replace("[task]\n", f"[task]\nhold = {hold}\n", 1)
    if hand is not None:
        text = text.replace('description = "utah_mit"', f'description = "{hand}"', 1)
    return text


def cell(v) -> str:
    rest = v.to_json().get("rest") or {}
    off = rest.get("max_offset_m")
    where = "" if off is None else f" ({off * 1e3:.2f} mm{'' if rest['as_planned'] else ', off'})"
    marks = "".join("H" if d.held else "x" for d in v.directions)
    return f"{v.held_count}/6 {marks}{where}"


def pad_sphere_hand(base, description: str | None):
    """A hand effector whose fingertip links touch only through the planner's pads: the
    link's URDF collision shapes switched off and a sphere of ``pad_radius`` added at the
    pad centre ``x_tip - rho a`` (dexqp.hand.model.Hand.pad_centres; ``a`` the pad
    normal in the tip frame). A diagnostic: what the validation would do if the URDF's
    fingertips were the pads the planner plans with."""
    import mujoco

    from dexqp.hand.model import HandDescription
    from dexqp.validation.scene import hand_geom

    data = Path(__file__).resolve().parents[1] / "dexqp" / "data" / "hands" / "utah_mit.toml"
    desc = HandDescription.from_file(description or data)
    pads = {f.tip_frame: (np.asarray(f.pad_normal), f.pad_radius) for f in desc.fingers}

    class PadSphereHand(base):
        def attach(self, spec) -> None:
            super().attach(spec)
            prefix = "hand/"
            for _site, frame, _finger, _p in self.plan.fingertips:
                a, rho = pads[frame]
                tip = spec.body(prefix + frame)
                link = tip
                while not list(link.geoms):
                    link = link.parent
                for g in link.geoms:
                    g.contype = g.conaffinity = 0
                geom = tip.add_geom(
                    name=f"{prefix}{frame}_pad",
                    type=mujoco.mjtGeom.mjGEOM_SPHERE,
                    size=[rho, 0.0, 0.0],
                    pos=(-rho * a).tolist(),
                )
                geom.priority = -1
                hand_geom(geom, self.contact)
                self._geoms.append(geom.name)

        def site_geoms(self, model):
            out = []
            for _site, frame, _finger, _p in self.plan.fingertips:
                g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"hand/{frame}_pad")
                out.append({g})
            return out

    return PadSphereHand


def predicted(result: dict, grip: float) -> tuple[str, str]:
    """The directions (``H`` carried, ``x`` a contact reaches its cone first, order +x -x
    +y -y +z -z) whose sticking load capacity reaches m g, with equal stiffness and with
    the hand's fingertip stiffness (module docstring); the squeeze as the validation's."""
    import mujoco

    from dexqp.grasp.internal_forces import internal_forces
    from dexqp.grasp.load_share import load_capacity
    from dexqp.validation.hand import Hand
    from dexqp.validation.protocol import DIRECTIONS, GRAVITY
    from dexqp.validation.scene import ContactSettings, build_spec
    from dexqp.validation.sim_object import sim_object

    mu = float(result["model"]["friction"])
    p = np.array([s["position"] for s in result["sites"]], dtype=float)
    n = np.array([s["normal"] for s in result["sites"]], dtype=float)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    obj = sim_object(result, None)
    radius = float(result["object"].get("fingertip_radius", 0.0) or 0.0)
    n = obj.contact_normals(p, n, radius)
    c, mg = obj.center_of_mass, obj.mass * GRAVITY
    axes = np.array([d for _, d in DIRECTIONS], dtype=float)
    squeeze = internal_forces(p, n, mu, grip, c, "soc", 4, loads=mg * axes)
    settings = ContactSettings(mu)
    spec = build_spec(obj, settings)
    hand = Hand.from_result(result, squeeze.forces, friction=mu, contact=settings)
    hand.attach(spec)
    model = spec.compile()
    hand.bind(model, mujoco.MjData(model))
    K = np.array([np.linalg.inv(J @ J.T) for J in hand.jacobians])
    out = []
    for stiffness in (None, K):
        cap = load_capacity(p, n, squeeze.forces, mu, axes, c, stiffness)
        out.append("".join("H" if x >= mg else "x" for x in cap))
    return out[0], out[1]


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hand", help="a hand description file in place of utah_mit")
    ap.add_argument("--grip", default="3,4,5", help="grip forces [N], comma-separated")
    ap.add_argument(
        "--pad-spheres",
        action="store_true",
        help="diagnostic: simulate each fingertip link as the planner's pad (a sphere of "
        "pad_radius at the pad centre) instead of its URDF collision shapes",
    )
    ap.add_argument(
        "--predict",
        action="store_true",
        help="add the sticking load share's prediction, equal and hand stiffness",
    )
    ap.add_argument(
        "--sphere-radii",
        help="sphere radii [m], comma-separated, in place of the example's 0.035",
    )
    ap.add_argument("--no-egg", action="store_true", help="the sphere example only")
    ap.add_argument(
        "--tasks",
        type=Path,
        default=TASKS,
        help="the folder of the two example task files (default examples/tasks; the mesh "
        "path stays examples/meshes)",
    )
    args = ap.parse_args()
    if args.pad_spheres:
        import dexqp.validation.hand as hand_mode

        hand_mode.Hand = pad_sphere_hand(hand_mode.Hand, args.hand)
    grips = [float(g) for g in args.grip.split(",")]
    tasks = args.tasks.resolve()
    hand = str(Path(args.hand).resolve()) if args.hand else None
    print(f"{machine()}; hand: {hand or 'utah_mit (shipped)'}")
    if args.pad_spheres:
        print("diagnostic: each fingertip link's collision shapes replaced by the planner's pad")
    print()
    head = "| example | hold | mode | " + " | ".join(f"{g:g} N" for g in grips) + " |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    with tempfile.TemporaryDirectory() as tmp:
        cases = [("egg", "utah_mit_mesh.toml", 0.5, None)]
        radii = [float(r) for r in args.sphere_radii.split(",")] if args.sphere_radii else [None]
        cases[:0] = [
            (
                "sphere" if r is None else f"sphere r {r * 1e3:g} mm",
                "utah_mit_sphere.toml",
                0.654,
                r,
            )
            for r in radii
        ]
        if args.no_egg:
            cases = cases[:-1]
        for label, name, load, radius in cases:
            for hold in (None, load):
                task = Path(tmp) / f"{label.replace(' ', '_')}_{hold}.toml"
                task.write_text(task_text(name, hold, hand, radius, tasks))
                what = "default" if hold is None else f"{hold:g}"
                try:
                    result = plan(load_task(task)).to_json()
                except DexqpError as exc:
                    print(f"| {label} | {what} | - | not planned: {str(exc)[:120]} |")
                    continue
                if result.get("status") != "converged":
                    print(f"| {label} | {what} | - | {result.get('status')} |")
                    continue
                for mode in ("fingertips", "hand"):
                    cells = [cell(validate(result, mode=mode, grip=g)) for g in grips]
                    print(f"| {label} | {what} | {mode} | " + " | ".join(cells) + " |")
                if args.predict:
                    pairs = [predicted(result, g) for g in grips]
                    for k, row in enumerate(("predicted, equal K", "predicted, hand K")):
                        marks = " | ".join(pair[k] for pair in pairs)
                        print(f"| {label} | {what} | {row} | {marks} |")


if __name__ == "__main__":
    main()
