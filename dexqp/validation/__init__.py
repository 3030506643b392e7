"""Does the grasp hold? A result's grasp squeezed and pushed in MuJoCo (docs/validation.md).

``validate(result)`` builds the object (:mod:`dexqp.validation.sim_object`), the internal
forces of the final sites (:mod:`dexqp.grasp.internal_forces`, scaled to the grip force),
an effector that realises them (:mod:`dexqp.validation.effectors`: fingertips; the hand
mode in ``dexqp.validation.hand``), and runs the protocol
(:mod:`dexqp.validation.protocol`). MuJoCo is an optional dependency
(``pip install "dexqp[sim]"``): without it ``validate`` raises an InputError saying so.
"""

from __future__ import annotations

import time

import numpy as np

from dexqp.errors import InputError

#: the largest normal force of the internal forces [N] (the issue's measured squeeze)
DEFAULT_GRIP = 3.0
MODES = ("fingertips", "hand")
SQUEEZES = ("loads", "reserve")
RESULT_SCHEMA = "dexqp.result/1"


def require_mujoco():
    """The mujoco module, or an InputError naming the extra to install."""
    try:
        import mujoco
    except ImportError:
        raise InputError(
            "mujoco", 'the simulator installed: pip install "dexqp[sim]"', None
        ) from None
    return mujoco


def read_result(source) -> tuple[dict, str | None]:
    """A result JSON (``dexqp.result/1``) from a dict or a path: (data, path or None)."""
    if isinstance(source, dict):
        data, file = source, None
    else:
        from dexqp.documents import read_document

        file = str(source)
        data = read_document(file, "result JSON")  # size, binary, nesting, duplicate keys
    if not isinstance(data, dict) or data.get("schema") != RESULT_SCHEMA:
        got = data.get("schema") if isinstance(data, dict) else type(data).__name__
        raise InputError("schema", f'"{RESULT_SCHEMA}" (dexqp solve --json)', got, file)
    for key in ("sites", "model", "object"):
        if key not in data:
            raise InputError(key, "a result key (dexqp.result/1)", None, file)
    return data, file


def _sites(data: dict, file):
    sites = data["sites"]
    if not isinstance(sites, list) or not sites:
        raise InputError("sites", "a nonempty list of sites", sites, file)
    try:
        p = np.array([s["position"] for s in sites], dtype=float).reshape(-1, 3)
        n = np.array([s["normal"] for s in sites], dtype=float).reshape(-1, 3)
    except (KeyError, TypeError, ValueError):
        raise InputError("sites", "sites with position [3] and normal [3]", None, file) from None
    names = [str(s.get("name", i)) for i, s in enumerate(sites)]
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))) or p.shape != n.shape:
        raise InputError("sites", "finite positions and normals, one each per site", None, file)
    if np.any(np.linalg.norm(n, axis=1) < 1e-9):
        raise InputError("sites", "nonzero normals", None, file)
    return p, n, names


def _model_number(data: dict, key: str, file, low: float) -> float:
    v = data["model"].get(key)
    if not isinstance(v, (int, float)) or not np.isfinite(v) or v < low:
        raise InputError(f"model.{key}", f"a finite number >= {low:g}", v, file)
    return float(v)


def fingertip_radius(data: dict, file=None) -> float:
    """The result's ``object.fingertip_radius`` [m] (a plan on a mesh's offset surface,
    :mod:`dexqp.geometry.offset`), 0 when absent."""
    r = data["object"].get("fingertip_radius", 0.0) if isinstance(data["object"], dict) else 0
    if isinstance(r, bool) or not isinstance(r, (int, float)) or not np.isfinite(r) or r < 0:
        raise InputError("object.fingertip_radius", "a finite number >= 0 [m]", r, file)
    return float(r)


def make_effector(
    mode: str, data: dict, positions, normals, forces, settings, distances, radius: float = 0.0
):
    """The effector of ``mode`` for a result's sites and internal forces; the fingertips'
    radius is the result's fingertip radius when it has one (``radius`` > 0), else
    :attr:`Fingertips.RADIUS`."""
    from dexqp.validation.effectors import Fingertips

    if mode == "fingertips":
        r = radius if radius > 0 else Fingertips.RADIUS
        return Fingertips(positions, normals, forces, settings, distances, radius=r)
    from dexqp.validation.hand import Hand

    return Hand.from_result(data, forces, friction=settings.friction, contact=settings)


def validate(
    result,
    mode: str | None = None,
    grip: float = DEFAULT_GRIP,
    protocol=None,
    contact=None,
    normals: str = "surface",
    collision: str = "auto",
    squeeze: str = "loads",
):
    """Squeeze and push a result's grasp in MuJoCo.

    Args:
        result: a result JSON (dict) or its path (``dexqp solve --json``).
        mode: "fingertips" or "hand"; default "hand" when the result has a hand block,
            else "fingertips".
        grip: the largest normal force of the internal forces [N].
        protocol: :class:`dexqp.validation.protocol.ProtocolSettings` (durations and the
            hold criterion); default the protocol of docs/validation.md.
        contact: :class:`dexqp.validation.scene.ContactSettings` overrides as a dict
            (e.g. ``{"solref": (0.004, 1.0)}``); friction always from the result.
        normals: "surface" (default): squeeze along the simulated surface's normals at
            the sites (a mesh's face normals, :meth:`SimObject.contact_normals`) and place
            the fingertips along them; "planned": along the result's normals (the
            planner's interpolated normals; on a mesh the contact the simulator makes
            then has the face's normal all the same). For a result planned with a
            fingertip radius r (``object.fingertip_radius``), "surface" is the normal of
            the ball of radius r at the planned centre touching the mesh, and the
            fingertips have radius r.

        squeeze: the internal forces (:mod:`dexqp.grasp.internal_forces`): "loads"
            (default) the squeeze whose weakest contact keeps the largest friction
            reserve under each of the protocol's six pushes (m g along +-x, +-y, +-z),
            the contacts sharing a push as equal sticking springs, every normal force at
            most ``grip``; "reserve" the squeeze of largest smallest reserve at rest,
            scaled so that its largest normal force is ``grip``.
        collision: a mesh's collision shape: "auto" (its convex hull when convex; else
            its facets up to :data:`dexqp.validation.sim_object.FACETS_MAX_FACES` faces
            and CoACD's convex parts above), "facets" (one thin prism per face: the
            faceted mesh itself, :func:`dexqp.validation.sim_object.facet_prisms`) or
            "decomposition" (CoACD's parts).

    Returns:
        :class:`dexqp.validation.protocol.Validation`.

    Raises:
        InputError: not a result, a shape that cannot be simulated, a site too far from
            the collision shape, an unknown mode, or MuJoCo missing.

    Without internal forces in the friction cones (a single contact, all contacts on one
    side; :mod:`dexqp.grasp.internal_forces`) the protocol still runs, with every
    fingertip pushing ``grip`` along its inward normal, and the grasp is reported as not
    held whatever the simulation shows, with that reason.
    """
    from dexqp.grasp.internal_forces import internal_forces
    from dexqp.validation.protocol import GRAVITY, ProtocolSettings, Validation, run_protocol
    from dexqp.validation.scene import ContactSettings, build_spec
    from dexqp.validation.sim_object import check_sites, sim_object

    t0 = time.perf_counter()
    data, file = read_result(result)
    mujoco = require_mujoco()
    has_hand = isinstance(data.get("hand"), dict)
    mode = mode or ("hand" if has_hand else "fingertips")
    if mode not in MODES:
        raise InputError("--mode", "hand or fingertips", mode, file)
    if mode == "hand" and not has_hand:
        raise InputError(
            "hand",
            "a result planned with a hand (its hand block) for --mode hand; this one has none",
            None,
            file,
        )
    if not np.isfinite(grip) or grip <= 0:
        raise InputError("--grip", "a finite force > 0 [N]", grip, file)
    p, n, names = _sites(data, file)
    mu = _model_number(data, "friction", file, 1e-9)
    gamma = _model_number(data, "torsional_friction", file, 0.0)
    k = int(_model_number(data, "cone_edges", file, 3))
    obj = sim_object(data, file, collision)
    c = obj.center_of_mass
    distances = check_sites(obj, p, names, file)
    n_planned = n / np.linalg.norm(n, axis=1, keepdims=True)
    if normals not in ("surface", "planned"):
        raise InputError("normals", '"surface" or "planned"', normals, file)
    radius = fingertip_radius(data, file)
    n_surface = obj.contact_normals(p, n_planned, radius)
    cos = np.clip((n_surface * n_planned).sum(axis=1), -1.0, 1.0)
    deviation = np.degrees(np.arccos(cos))  # simulated surface vs planned normal
    n = n_surface if normals == "surface" else n_planned
    if squeeze not in SQUEEZES:
        raise InputError("--squeeze", " or ".join(SQUEEZES), squeeze, file)
    from dexqp.validation.protocol import DIRECTIONS

    loads = None
    if squeeze == "loads":
        loads = obj.mass * GRAVITY * np.array([d for _, d in DIRECTIONS])
    squeeze = internal_forces(p, n, mu, grip, c, "soc", k, loads=loads)
    forces = squeeze.forces if squeeze.exists else -grip * n
    settings = ContactSettings(mu, gamma, **(contact or {}))
    protocol = protocol or ProtocolSettings()
    spec = build_spec(obj, settings)
    try:
        effector = make_effector(mode, data, p, n, forces, settings, distances, radius)
    except InputError as exc:
        raise exc.with_file(file) if file else exc from None
    effector.attach(spec)
    t_prep = time.perf_counter() - t0
    from dexqp.validation.realised import realised_squeeze

    def at_rest(model, sim, body):
        geoms = effector.site_geoms(model)
        return realised_squeeze(model, sim, body, geoms, names, p, n, forces, mu)

    outcomes, depth, peak, drift, turn, reason, timing, rest = run_protocol(
        spec, effector, obj.mass, protocol, at_rest
    )
    if not squeeze.exists:
        reason = f"{squeeze.message}; every fingertip pushed {grip:g} N along its normal"
    held = not reason and all(o.held for o in outcomes)
    if not reason and not held:
        failed = [o.direction for o in outcomes if not o.held]
        reason = f"slipped under {', '.join(failed)}"
    timing = {"prepare_s": t_prep, **timing}
    timing["total_s"] = time.perf_counter() - t0
    return Validation(
        result=file,
        mode=mode,
        grip_force=float(grip),
        disturbance=obj.mass * GRAVITY,
        held=bool(held),
        directions=outcomes,
        penetration_m=depth,
        max_contact_force=peak,
        settle_drift_m=drift,
        settle_rotation_deg=turn,
        reason=reason,
        internal_forces=squeeze.to_json(),
        object={
            "kind": obj.kind,
            "shape": obj.shape,
            "parts": len(obj.parts),
            "mass": obj.mass,
            "mass_source": obj.mass_source,
            "center_of_mass": obj.center_of_mass.tolist(),
            "inertia": obj.inertia.tolist(),
            "cache_source": obj.cache_source,
            "fingertip_radius": radius,
        },
        site_distances_m=[float(d) for d in distances],
        normal_deviation_deg=[float(a) for a in deviation],
        normals=normals,
        contact=settings.to_json(),
        protocol=protocol.to_json(),
        timing=timing,
        engine={"name": "mujoco", "version": mujoco.__version__},
        rest=rest,
    )


__all__ = [
    "DEFAULT_GRIP",
    "fingertip_radius",
    "validate",
    "read_result",
    "require_mujoco",
    "make_effector",
]
