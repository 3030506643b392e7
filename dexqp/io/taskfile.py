"""Task files (TOML or JSON): read, validate, and build a :class:`GraspProblem`.

Layout (every section but ``object`` and ``sites`` is optional)::

    name = "fig3_1"                 # optional
    solver = "clarabel"             # a QP backend (dexqp solvers lists them)

    [object]
    type = "infinite_cylinder"      # sphere | ellipsoid | infinite_cylinder | cylinder | mesh
    radius = 0.05                   # [m]   (sphere, cylinders)
    height = 0.1                    # [m]   (cylinder)
    radii = [0.05, 0.04, 0.03]      # [m]   (ellipsoid)
    center = [0, 0, 0]              # [m]   the surface's centre
    axis = [0, 0, 1]                #       (cylinders)
    file = "mug.stl"                #       (mesh; relative to the task file)
    scale = 1.0                     #       (mesh: vertices are multiplied by it)
    max_faces = 100000              #       (mesh: decimated above it; docs/mesh.md)
    fingertip_radius = "auto"       # [m]   (mesh: plan the contact of a ball of this
                                    #        radius on the faceted mesh; 0: smooth normals;
                                    #        "auto": 0.006 without a hand, 0 with one)
    center_of_mass = [0, 0, 0]      # [m]   optional (required for an open mesh)
    torque_scale = 0.05             # [m]   optional (rho)

    [contact]
    friction = 0.5                  # mu > 0
    cone_edges = 4                  # k >= 3

    [task]
    robustness = 0.5                # Omega_R [N]
    positive = [0, 0, 0, 0, 0, 0]   # Omega_T+ per DOF Fx Fy Fz Mx My Mz [N]
    negative = [0, 0.5, 0, 0, 0, 0] # Omega_T-
    weights_positive = [1, 1, 1, 1, 1, 1]
    weights_negative = [1, 1, 1, 1, 1, 1]

    [[sites]]
    name = "thumb"
    start = [0.0, 0.05, 0.0]        # [m], projected onto the surface when planning starts
    fixed = false

    [planner]                       # see dexqp.planning.problem.PlannerSettings (lengths in rho)
    max_iterations = 200

    [motion]                        # a manipulation (needs [hand]): dexqp.io.motion_file
    rotation_angle_deg = 90.0       # read by dexqp manipulate; ignored by the grasp problem

Every problem gives a one-line :class:`InputError` naming the file and the key.
Reading builds the model only: whether the backends are installed and the start
points lie near the surface is checked when planning starts
(:func:`dexqp.planning.starts.prepare`, also run by ``dexqp check``).
"""

from __future__ import annotations

import os
from dataclasses import fields
from pathlib import Path

import numpy as np

from dexqp import limits as L
from dexqp.errors import InputError
from dexqp.geometry.analytic import CappedCylinder, Ellipsoid, InfiniteCylinder, Sphere
from dexqp.planning.problem import ContactModel, GraspProblem, Load, PlannerSettings, SiteSpec, Task

OBJECT_TYPES = {
    "sphere": {"radius", "center"},
    "ellipsoid": {"radii", "center"},
    "infinite_cylinder": {"radius", "center", "axis"},
    "cylinder": {"radius", "height", "center", "axis"},
    "mesh": {"file", "scale", "max_faces", "fingertip_radius"},
}
OBJECT_COMMON = {"type", "center_of_mass", "torque_scale"}
TOP_KEYS = {
    "name",
    "solver",
    "object",
    "contact",
    "task",
    "sites",
    "planner",
    "hand",
    "load",
    "motion",  # a manipulation's commanded motion: dexqp.io.motion_file reads it
}
LOAD_KEYS = {
    "mass",
    "gravity_direction",
    "task_wrench",
    "cone",
    "objective",
    "margin",
    "cone_edges",
}
HAND_KEYS = {
    "description",
    "palm_position",
    "palm_quaternion_xyzw",
    "preshape",
    "fingers",
    "manipulability_weight",
    "task_priority",
    "contact_force",
    "task_velocities",
    "task_forces",
    "palm",
    "reach_tolerance",
    "ik_solver",
    "approach",
    "approach_axis",
    "approach_candidates",
    "clearance",
    "pad_cone",
    "clearance_margin",
    "joint_margin",
}
CONTACT_KEYS = {"friction", "cone_edges", "torsional_friction"}
TASK_KEYS = {
    "robustness",
    "positive",
    "negative",
    "weights_positive",
    "weights_negative",
    "directions",
    "direction_robustness",
    "direction_weight",
    "ellipsoid",
    "min_epsilon",
    "epsilon_weight",
    "hold",
}
SITE_KEYS = {"name", "start", "fixed"}
#: ``object.fingertip_radius`` of a mesh when not given (or ``"auto"``) in a problem
#: without a hand [m]: the fingertip spheres of ``dexqp validate``'s fingertips mode
#: (docs/mesh.md, "Fingertip contact on a faceted mesh"). A point contact on a faceted mesh
#: has the normal of whichever face it is on, which the planner's smooth interpolated
#: normals do not see; a ball of this radius rolls over the edges with a continuous
#: normal, the one the simulator gives. Measured (docs/validation.md, "Which criterion
#: makes grasps hold"): with the passive-hold criterion (3 seeds, 3 N), 24 of 28
#: converged grasps on meshes and analytic objects held 6/6 against 15 of 30 on the
#: smooth normals. From Python, ``MeshSurface`` is the smooth model and
#: ``OffsetMeshSurface(mesh, r)`` the fingertip's: the default applies to task files.
#: With a hand the fingers' own pads are the fingertips: "auto" is their common
#: ``pad_radius`` (:func:`pad_fingertip_radius`).
DEFAULT_FINGERTIP_RADIUS = 0.006
PLANNER_KEYS = {f.name for f in fields(PlannerSettings)}


def _check_keys(table, allowed: set[str], where: str) -> None:
    if not isinstance(table, dict):
        raise InputError(where, "a table", type(table).__name__)
    for key in table:
        if key not in allowed:
            name = f"{where}.{key}" if where else key
            raise InputError(name, f"one of the keys {sorted(allowed)}", key)


def _number(value, key: str, minimum=None, strict=False) -> float:
    """A number within :data:`dexqp.limits.NUMBER` (a finite float), ``>= minimum`` (or
    ``> minimum`` when ``strict``)."""
    v = L.NUMBER.check(key, value)
    if minimum is not None and (v <= minimum if strict else v < minimum):
        raise InputError(key, f"a number {'>' if strict else '>='} {L.fmt(minimum)}", v)
    return v


def _integer(value, key: str, minimum: int) -> int:
    return L.IntLimit("a count", minimum, L.COUNT_MAX).check(key, value)


def _vector(value, key: str, n: int, minimum=None) -> list[float]:
    if not isinstance(value, list) or len(value) != n:
        raise InputError(key, f"a list of {n} numbers", value)
    return [_number(v, f"{key}[{i}]", minimum) for i, v in enumerate(value)]


def _string(value, key: str) -> str:
    if not isinstance(value, str) or not value:
        raise InputError(key, "a non-empty string", value)
    return value


def _bool(value, key: str) -> bool:
    if not isinstance(value, bool):
        raise InputError(key, "true or false", value)
    return value


def read_table(path: str | os.PathLike) -> dict:
    """The raw table of a TOML (``.toml``) or JSON (``.json``) task file
    (:func:`dexqp.documents.read_document`: size, encoding, nesting, duplicate keys)."""
    from dexqp.documents import read_document

    return read_document(path, "task file")


def build_surface(obj: dict, base_dir: Path, hand: bool = False):
    """The surface of an ``[object]`` table; mesh paths are relative to ``base_dir``."""
    _check_keys(obj, OBJECT_COMMON | set().union(*OBJECT_TYPES.values()), "object")
    if "type" not in obj:
        raise InputError("object.type", f"one of {sorted(OBJECT_TYPES)}", None)
    kind = L.choice("object.type", obj["type"], OBJECT_TYPES)
    _check_keys(obj, OBJECT_COMMON | OBJECT_TYPES[kind], "object")

    def need(key):
        if key not in obj:
            raise InputError(f"object.{key}", f"a value (required for type {kind!r})", None)
        return obj[key]

    def length(key):
        return L.LENGTH.check(f"object.{key}", need(key))

    def center():
        return L.COORDINATE.vector("object.center", obj.get("center", [0.0] * 3), 3)

    def axis():
        return L.DIRECTION.vector("object.axis", obj.get("axis", [0.0, 0.0, 1.0]), 3)

    if kind == "sphere":
        return Sphere(length("radius"), center())
    if kind == "ellipsoid":
        return Ellipsoid(L.LENGTH.vector("object.radii", need("radii"), 3), center())
    if kind == "infinite_cylinder":
        return InfiniteCylinder(length("radius"), center(), axis())
    if kind == "cylinder":
        return CappedCylinder(length("radius"), length("height"), center(), axis())
    from dexqp.geometry.mesh import MeshSurface  # only when a mesh is asked for

    file = Path(_string(need("file"), "object.file"))
    if not file.is_absolute():
        file = base_dir / file
    if not file.is_file():
        raise InputError("object.file", "an existing mesh file", str(file))
    scale = _number(obj.get("scale", 1.0), "object.scale", 0, True)
    budget = _integer(obj["max_faces"], "object.max_faces", 4) if "max_faces" in obj else None
    mesh = MeshSurface.from_file(file, scale=scale, face_budget=budget)
    radius = obj.get("fingertip_radius", "auto")
    if isinstance(radius, str) and radius == "auto":
        radius = 0.0 if hand else DEFAULT_FINGERTIP_RADIUS  # a hand's: pad_fingertip_radius
    radius = _number(radius, "object.fingertip_radius", 0)
    if radius == 0:
        return mesh
    from dexqp.geometry.offset import OffsetMeshSurface

    return OffsetMeshSurface(mesh, radius)


def pad_fingertip_radius(obj: dict, surface, setup):
    """The surface a hand's sites are planned on: with ``object.fingertip_radius``
    "auto" (or absent) and a mesh, the mesh's offset by the site-making fingers' common
    pad radius rho (:class:`dexqp.geometry.offset.OffsetMeshSurface`): a pad is a ball of
    radius rho whose centre the planner puts at ``p + rho n``, which on a faceted mesh
    touches it without cutting in only when n is the offset surface's normal (the face's
    on a face), not the smooth interpolated one. The surface unchanged for an analytic
    object, a radius given, fingers without pads or with pads of different radii.

    Measured with the Utah/MIT hand (pads of 1 cm, benchmarks/RESULTS.md, "Hand pads on
    the faceted mesh"): the automatic approach seats a hand on 3 of 8 benchmark objects
    with no unreachable start, against 2 of 8 with 3 unreachable; the egg example
    converges from 4 of 4 seeds, and more directions hold in simulation."""
    from dexqp.geometry.mesh import MeshSurface

    radius = obj.get("fingertip_radius", "auto")
    if not (isinstance(radius, str) and radius == "auto") or not isinstance(surface, MeshSurface):
        return surface
    hand = setup.hand
    rho = {float(hand.pad_radii[hand.finger_names.index(f)]) for f in setup.fingers}
    if len(rho) != 1 or not next(iter(rho)) > 0:
        return surface
    from dexqp.geometry.offset import OffsetMeshSurface

    return OffsetMeshSurface(surface, rho.pop())


def plain_sites(raw_sites) -> list[SiteSpec]:
    """The sites of a ``[[sites]]`` list (task files without a hand)."""
    if raw_sites is None:
        raise InputError("sites", "a list of [[sites]] tables", None)
    if not isinstance(raw_sites, list) or not raw_sites:
        raise InputError("sites", "a non-empty list of [[sites]] tables", raw_sites)
    sites = []
    for i, s in enumerate(raw_sites):
        where = f"sites[{i}]"
        _check_keys(s, SITE_KEYS, where)
        if "start" not in s:
            raise InputError(f"{where}.start", "a start point [x, y, z]", None)
        sites.append(
            SiteSpec(
                name=_string(s.get("name", f"site{i}"), f"{where}.name"),
                start=L.COORDINATE.vector(f"{where}.start", s["start"], 3),
                fixed=_bool(s.get("fixed", False), f"{where}.fixed"),
            )
        )
    return sites


def _finger_vectors(table: dict, name: str, form: str, what: str, unit: str) -> dict:
    """``[hand.NAME]``: a table of finger = [[x, y, z], ...] -> {finger: (K, 3) array}."""
    raw = table.get(name, {})
    if not isinstance(raw, dict):
        raise InputError(f"hand.{name}", f"a table of finger = [{form}, ...] [{unit}]", raw)
    out = {}
    for f, rows in raw.items():
        key = f"hand.{name}.{f}"
        if not isinstance(rows, list) or not rows:
            raise InputError(key, f"a list of {form} {what} [{unit}]", rows)
        out[f] = np.array([_vector(v, f"{key}[{i}]", 3) for i, v in enumerate(rows)])
    return out


def build_hand(table: dict, base: Path, solver: str):
    """The :class:`dexqp.hand.setup.HandSetup` of a ``[hand]`` table.

    ``description`` is ``"utah_mit"`` (the hand shipped with dexqp) or the path of a
    hand description file (relative to the task file). ``approach`` is ``"given"`` (the
    default with a ``palm_position``) or ``"auto"`` (the default without one: the palm
    pose is searched for when planning, :mod:`dexqp.planning.approach`); nothing is
    solved here. ``hand.ik_solver`` defaults to :data:`dexqp.hand.ik.DEFAULT_IK_SOLVER`
    whatever ``solver`` (the step backend) and the installed backends are.
    """
    from dexqp.hand.ik import DEFAULT_IK_SOLVER
    from dexqp.hand.model import UTAH_MIT_DESCRIPTION, load_hand
    from dexqp.hand.setup import HandSetup

    _check_keys(table, HAND_KEYS, "hand")
    desc = _string(table.get("description", "utah_mit"), "hand.description")
    if desc == "utah_mit":
        path = UTAH_MIT_DESCRIPTION
    else:
        path = Path(desc) if Path(desc).is_absolute() else base / desc
        if not path.is_file():
            raise InputError(
                "hand.description",
                f'"utah_mit" or an existing hand description file ({path})',
                desc,
            )
    hand = load_hand(path)
    approach = _string(
        table.get("approach", "given" if "palm_position" in table else "auto"), "hand.approach"
    )
    if approach not in ("auto", "given"):
        raise InputError("hand.approach", '"auto" or "given"', approach)
    if "palm_position" not in table and approach == "given":
        raise InputError(
            "hand.palm_position",
            'the palm\'s approach position [x, y, z] [m] (or approach = "auto")',
            None,
        )
    pos = None
    if "palm_position" in table:
        pos = tuple(_vector(table["palm_position"], "hand.palm_position", 3))
    axis = None
    if "approach_axis" in table:
        axis = tuple(_vector(table["approach_axis"], "hand.approach_axis", 3))
        if not float(np.linalg.norm(axis)) > 0:
            raise InputError("hand.approach_axis", "a nonzero 3-vector (palm frame)", axis)
    count = _integer(table.get("approach_candidates", 4), "hand.approach_candidates", 1)
    quat = tuple(
        _vector(
            table.get("palm_quaternion_xyzw", [0.0, 0.0, 0.0, 1.0]), "hand.palm_quaternion_xyzw", 4
        )
    )
    if not 0.5 < float(np.linalg.norm(quat)) < 2.0:
        raise InputError("hand.palm_quaternion_xyzw", "a unit quaternion (x, y, z, w)", quat)
    pre = table.get("preshape", {})
    if not isinstance(pre, dict):
        raise InputError("hand.preshape", "a table of joint name = angle [rad]", pre)
    preshape = {k: _number(v, f"hand.preshape.{k}") for k, v in pre.items()}
    fingers = table.get("fingers")
    if fingers is not None:
        if not isinstance(fingers, list):
            raise InputError("hand.fingers", "a list of finger names", fingers)
        fingers = tuple(_string(f, f"hand.fingers[{i}]") for i, f in enumerate(fingers))
    velocity = _finger_vectors(table, "task_velocities", "[vx, vy, vz]", "velocities", "m/s")
    task_forces = _finger_vectors(table, "task_forces", "[fx, fy, fz]", "forces", "N")
    clearance = _clearance(table)
    ik = table.get("ik_solver", DEFAULT_IK_SOLVER)  # fixed: not what else is installed
    return HandSetup(
        hand=hand,
        palm_position=pos,
        palm_quaternion_xyzw=tuple(np.asarray(quat) / np.linalg.norm(quat)),
        preshape=preshape,
        fingers=fingers,
        manipulability_weight=_number(
            table.get("manipulability_weight", 1.0), "hand.manipulability_weight", 0
        ),
        task_priority=_number(table.get("task_priority", 1.0), "hand.task_priority", 0),
        contact_force=_number(table.get("contact_force", 1.0), "hand.contact_force", 0, True),
        task_velocities=velocity,
        task_forces=task_forces,
        palm=_string(table.get("palm", "free"), "hand.palm"),
        reach_tolerance=_number(
            table.get("reach_tolerance", 1e-4), "hand.reach_tolerance", 0, True
        ),
        ik_solver=_string(ik, "hand.ik_solver"),
        urdf=str(hand.description.urdf),
        approach=approach,
        approach_axis=axis,
        approach_candidates=count,
        clearance=clearance,
        joint_margin=_number(table.get("joint_margin", 0.0), "hand.joint_margin", 0),
    )


def _clearance(table):
    """``clearance`` (bool, default true), ``pad_cone`` [deg] and ``clearance_margin`` [m]
    of ``[hand]`` -> :class:`dexqp.hand.clearance.ClearanceSettings` or None (off)."""
    from dexqp.hand.clearance import ClearanceSettings

    if not _bool(table.get("clearance", True), "hand.clearance"):
        return None
    kw = {}
    if "pad_cone" in table:
        kw["pad_cone"] = _number(table["pad_cone"], "hand.pad_cone", 0, True)
        if kw["pad_cone"] > 180:
            raise InputError("hand.pad_cone", "an angle in (0, 180] [deg]", kw["pad_cone"])
    if "clearance_margin" in table:
        kw["margin"] = _number(table["clearance_margin"], "hand.clearance_margin", 0)
    return ClearanceSettings(**kw)


def hand_sites(setup, raw_sites, center=(0.0, 0.0, 0.0)) -> list[SiteSpec]:
    """One site per finger of the hand, named after it, starting at its fingertip in the
    approach pose; ``[[sites]]`` entries (by finger name) may set ``start`` and ``fixed``.

    Without a palm pose (``approach = "auto"``) the starts are the preshaped fingertips
    with the palm unrotated and their centroid at ``center`` [m] (forward kinematics
    only): placeholders that the approach search replaces by projected fingertips."""
    if setup.palm_position is None:
        tips = setup.palm_tips()
        tips = tips - tips.mean(axis=0) + np.asarray(center, dtype=float)
    else:
        tips = setup.fingertips(setup.approach_configuration())
    override = {}
    if not isinstance(raw_sites, list):
        raise InputError("sites", "a list of [[sites]] tables", raw_sites)
    for i, s in enumerate(raw_sites):
        where = f"sites[{i}]"
        _check_keys(s, SITE_KEYS, where)
        name = _string(s.get("name"), f"{where}.name")
        if name not in setup.fingers:
            raise InputError(f"{where}.name", f"a finger of the hand {list(setup.fingers)}", name)
        override[name] = s
    sites = []
    for f, tip in zip(setup.fingers, tips):
        s = override.get(f, {})
        start = L.COORDINATE.vector(f"sites[{f}].start", s["start"], 3) if "start" in s else tip
        sites.append(SiteSpec(f, start, _bool(s.get("fixed", False), f"sites[{f}].fixed")))
    return sites


def problem_from_table(
    data: dict, base_dir: str | os.PathLike = ".", source: str | None = None
) -> GraspProblem:
    """Validate a task table and build the problem (errors carry ``source`` as the file)."""
    try:
        return _problem(data, Path(base_dir), source)
    except InputError as exc:
        if source is not None:
            exc.with_file(source)
        raise


def _problem(data: dict, base: Path, source: str | None) -> GraspProblem:
    _check_keys(data, TOP_KEYS, "")
    if "motion" in data and "hand" not in data:
        raise InputError("motion", "a [hand] section too (the fingers carry the object)", None)
    name = _string(data.get("name", "grasp"), "name")
    solver = _string(data.get("solver", "clarabel"), "solver")
    if "object" not in data:
        raise InputError("object", "an [object] table", None)
    obj = data["object"]
    surface = build_surface(obj, base, hand="hand" in data)

    contact = data.get("contact", {})
    _check_keys(contact, CONTACT_KEYS, "contact")
    model = ContactModel(
        friction=contact.get("friction", 0.5),
        cone_edges=contact.get("cone_edges", 4),
        torque_scale=obj.get("torque_scale"),
        center_of_mass=obj.get("center_of_mass"),
        torsional_friction=contact.get("torsional_friction", 0.0),
    )

    task_t = data.get("task", {})
    _check_keys(task_t, TASK_KEYS, "task")
    task = Task(**task_t)

    setup = None
    if "hand" in data:
        setup = build_hand(data["hand"], base, solver)
        surface = pad_fingertip_radius(obj, surface, setup)
        center = model.center_of_mass or surface.default_center_of_mass()
        sites = hand_sites(setup, data.get("sites", []), (0.0,) * 3 if center is None else center)
    else:
        sites = plain_sites(data.get("sites"))

    planner = data.get("planner", {})
    _check_keys(planner, PLANNER_KEYS, "planner")
    settings = PlannerSettings(**planner)

    load = None
    if "load" in data:
        _check_keys(data["load"], LOAD_KEYS, "load")
        load = Load(**data["load"])
    problem = GraspProblem(
        load=load,
        hand=setup,
        surface=surface,
        task=task,
        contact=model,
        sites=tuple(sites),
        settings=settings,
        solver=solver,
        source=source,
        name=name,
    )
    return problem


def load_task(path: str | os.PathLike) -> GraspProblem:
    """Read a TOML or JSON task file and build its :class:`GraspProblem`."""
    path = Path(path)
    data = read_table(path)
    return problem_from_table(data, base_dir=path.resolve().parent, source=str(path))
