"""The MuJoCo scene of a validation: the object as a free body, gravity off.

Built with ``mujoco.MjSpec`` (MuJoCo >= 3.2). The world frame is the object frame: the
object is a free body whose frame starts at the origin with identity orientation, its
centre of mass at c (``SimObject.center_of_mass``), its inertia the solid's
(:mod:`dexqp.validation.sim_object`). Gravity is off: the only loads are the squeeze and
the disturbance the protocol applies (:mod:`dexqp.validation.protocol`).

Contact parameters (:class:`ContactSettings`), the same on every geom so that MuJoCo's
mixing of two geoms' parameters changes nothing:

- ``friction``: the result's ``model.friction`` mu, with an **elliptic** cone (the exact
  circular cone the planner's SOC force model uses; the pyramid would be weaker by
  ``cos(pi/k)`` in some directions), and ``condim`` 3 (hard point contact); with a
  positive ``model.torsional_friction`` gamma [m], ``condim`` 4 and MuJoCo's torsional
  coefficient gamma (a moment ``<= gamma f_n`` about the normal, the soft-finger model of
  docs/definitions.md).
- ``impratio`` 10: the friction directions' constraint is ten times harder than the
  normal one, so that static friction creeps less (MuJoCo's documentation recommends
  a large impratio with elliptic cones to reduce slip).
- ``solref`` (timeconst 4 ms = 4 timesteps, damping ratio 1) and ``solimp`` (0.95, 0.99,
  1 mm): stiffer than MuJoCo's defaults (20 ms, 0.9/0.95) so that a 3-6 N squeeze on a
  6 mm fingertip penetrates well under 1 mm (measured: docs/validation.md); timeconst
  must stay >= 2 timesteps for a stable constraint.
- ``noslip_iterations`` 20: MuJoCo's soft contacts let a sticking contact creep under a
  steady tangential load (the constraint's regularisation); the no-slip pass removes that
  drift. Measured: without it the tangential part of a hand's squeeze had faded almost
  completely after 1 s (a 27 % force error, docs/validation.md, hand mode), and on the
  benchmark meshes' grasps at robustness 1.0, 2 of 7 gained held directions with it and
  none lost any (docs/validation.md).
- ``timestep`` 1 ms, ``integrator`` implicitfast (implicit in the actuators' velocity
  terms, stable for the stiff position servos), Newton solver.

Collision filter: the object's geoms have ``contype`` OBJECT_TYPE and ``conaffinity``
EFFECTOR_TYPE; an effector's geoms that may touch the object have ``contype``
EFFECTOR_TYPE and ``conaffinity`` OBJECT_TYPE (:func:`effector_geom`), so effector geoms
touch the object and never one another. A hand's links (:func:`hand_geom`) also carry
HAND_TYPE in both, so that its fingers collide with one another and with the palm as well
as with the object (the protocol counts only the contacts that involve the object).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OBJECT_BODY = "object"
OBJECT_TYPE, EFFECTOR_TYPE, HAND_TYPE = 1, 2, 4


@dataclass(frozen=True)
class ContactSettings:
    """Simulation and contact parameters (module docstring)."""

    friction: float
    torsional_friction: float = 0.0
    timestep: float = 1e-3  # [s]
    solref: tuple = (0.004, 1.0)  # (timeconst [s], damping ratio)
    solimp: tuple = (0.95, 0.99, 0.001, 0.5, 2.0)
    impratio: float = 10.0
    noslip_iterations: int = 20

    @property
    def condim(self) -> int:
        return 4 if self.torsional_friction > 0 else 3

    def to_json(self) -> dict:
        return {
            "friction": self.friction,
            "torsional_friction": self.torsional_friction,
            "condim": self.condim,
            "cone": "elliptic",
            "timestep": self.timestep,
            "solref": list(self.solref),
            "solimp": list(self.solimp),
            "impratio": self.impratio,
            "noslip_iterations": self.noslip_iterations,
            "integrator": "implicitfast",
        }


def _quat(R: np.ndarray) -> list[float]:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, dtype=float).reshape(-1))
    return q.tolist()


def effector_geom(geom, settings: ContactSettings) -> None:
    """Give an effector's geom the contact parameters and the collision filter."""
    geom.contype, geom.conaffinity = EFFECTOR_TYPE, OBJECT_TYPE
    _contact(geom, settings)


def hand_geom(geom, settings: ContactSettings) -> None:
    """A hand link's geom: the object's contact parameters, and the collision filter that
    lets it touch the object and the hand's other links (module docstring)."""
    geom.contype = EFFECTOR_TYPE | HAND_TYPE
    geom.conaffinity = OBJECT_TYPE | HAND_TYPE
    _contact(geom, settings)


def _contact(geom, settings: ContactSettings) -> None:
    geom.condim = settings.condim
    geom.friction = [settings.friction, settings.torsional_friction, 0.0]
    geom.solref = list(settings.solref)
    geom.solimp = list(settings.solimp)


def build_spec(obj, settings: ContactSettings):
    """An ``mujoco.MjSpec`` with the object (a :class:`SimObject`) as a free body."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "dexqp_validation"
    opt = spec.option
    opt.gravity = [0.0, 0.0, 0.0]
    opt.timestep = settings.timestep
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    opt.impratio = settings.impratio
    opt.noslip_iterations = settings.noslip_iterations
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    body = spec.worldbody.add_body(name=OBJECT_BODY, pos=[0.0, 0.0, 0.0])
    body.add_freejoint(name="object_free")
    body.explicitinertial = True
    body.mass = obj.mass
    body.ipos = obj.center_of_mass.tolist()
    I = obj.inertia  # noqa: E741
    body.fullinertia = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    kinds = {
        "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
        "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
        "mesh": mujoco.mjtGeom.mjGEOM_MESH,
    }
    for k, part in enumerate(obj.parts):
        geom = body.add_geom(name=f"object_{k}", type=kinds[part.kind])
        if part.kind == "mesh":
            spec.add_mesh(
                name=f"object_part_{k}",
                uservert=part.vertices.reshape(-1).tolist(),
                userface=part.faces.reshape(-1).tolist(),
            )
            geom.meshname = f"object_part_{k}"
        else:
            size = list(part.size) + [0.0] * (3 - len(part.size))
            geom.size = size
            geom.pos = part.pos.tolist()
            geom.quat = _quat(part.rotation)
        geom.contype, geom.conaffinity = OBJECT_TYPE, EFFECTOR_TYPE
        geom.density = 0.0  # the body's inertia is explicit
        _contact(geom, settings)
    return spec
