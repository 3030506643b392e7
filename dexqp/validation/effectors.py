"""What squeezes the object in a validation: the :class:`Effector` interface, and the
fingertips mode.

Every mode is built from the sites (positions (n, 3) [m], outward normals (n, 3)) and the
internal forces (n, 3) [N] they should apply to the object (object frame,
:mod:`dexqp.grasp.internal_forces`), plus its own data, and implements:

- ``attach(spec)``: add its bodies, joints, geoms and actuators to ``spec.worldbody``
  (names prefixed by its mode). Every collision geom goes through
  :func:`dexqp.validation.scene.effector_geom` (contact parameters, and the filter by
  which effector geoms touch the object and never one another: the protocol counts
  every contact of the scene as one with the object);
- ``bind(model, data)``: after compiling, look up its ids and put its joints at the
  planned configuration;
- ``control(model, data, squeeze)``: write ``data.ctrl``; ``squeeze`` in [0, 1] ramps the
  grip from nothing to the full internal forces;
- ``contact_geoms()``: the names of its geoms that may touch the object;
- ``rebase(model, data)``: while the squeeze is held, move the servo targets by how far
  the servos have given, so that at the current state they push the full squeeze
  (:mod:`dexqp.validation.protocol`, step 2);
- ``site_geoms(model)``: per site, the ids of the geoms that should touch the object
  there (the squeeze realised at rest is measured on them,
  :mod:`dexqp.validation.realised`).

Fingertips (:class:`Fingertips`): one sphere of radius ``radius`` (6 mm) per site, on
three world-aligned slide joints (x, y, z), each driven by a MuJoCo position actuator of
gain ``kp`` [N/m] and damping ``kv = 2 sqrt(kp m)`` [N s/m] (critical for the fingertip's
mass m alone). The rest position of fingertip i touches the collision shape from outside
along the normal: ``r_i = p_i + (radius - d_i) n_i`` (``d_i`` the site's signed distance
to the collision shape, so the sphere touches the simulated surface, not the planned one).
Its target is ``b_i + squeeze f_i / kp``, ``b_i`` the rest ``r_i`` until the protocol
re-bases it on the fingertip's position x_i (``rebase``: ``b_i = x_i``): while the
object holds the fingertip at ``b_i``, the servo pushes with ``kp (target - b_i) =
squeeze f_i``, tangential part included, which is the force the contact passes to the
object. Without the re-base the fingertip sinks into the object by the contact's
penetration d and the servo loses ``kp d`` (13-15 % of a 3-5 N squeeze).

``kp`` = 2000 N/m: a disturbance of m g = 1.5 N (0.15 kg) moves a fingertip's servo
by under 1 mm, well inside the 2 cm criterion, while the squeeze offsets
``f_i / kp`` (1.5 mm at 3 N) keep the servo force nearly constant as the object moves
by a fraction of a millimetre. Fingertip mass 10 g: the servo's natural frequency
``sqrt(kp / m)`` = 450 rad/s is resolved by the 1 ms timestep (about 14 steps a period).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from dexqp.validation.scene import ContactSettings, effector_geom

AXES = ("x", "y", "z")


class Effector(Protocol):
    """The interface every validation mode implements (module docstring)."""

    mode: str  # "fingertips" or "hand"

    def attach(self, spec) -> None: ...

    def bind(self, model, data) -> None: ...

    def control(self, model, data, squeeze: float) -> None: ...

    def contact_geoms(self) -> set[str]: ...

    def rebase(self, model, data) -> None: ...

    def site_geoms(self, model) -> list[set[int]]: ...


class Fingertips:
    """Spheres on position-controlled slide joints, one per site (module docstring).

    Args:
        positions: (n, 3) sites [m]; normals: (n, 3) outward unit normals.
        forces: (n, 3) internal forces [N] each fingertip should apply to the object.
        settings: the scene's contact parameters (given to the fingertips' geoms).
        distances: (n,) the sites' signed distances to the collision shape [m] (0 default).
        radius [m], kp [N/m], mass [kg]: the fingertips.
    """

    mode = "fingertips"
    RADIUS = 6e-3  # [m]
    KP = 2000.0  # [N/m]
    MASS = 0.01  # [kg]

    def __init__(
        self,
        positions,
        normals,
        forces,
        settings: ContactSettings,
        distances=None,
        radius: float = RADIUS,
        kp: float = KP,
        mass: float = MASS,
    ):
        self.positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        n = np.asarray(normals, dtype=float).reshape(-1, 3)
        self.normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        self.forces = np.asarray(forces, dtype=float).reshape(-1, 3)
        d = np.zeros(len(self.positions)) if distances is None else np.asarray(distances)
        self.rest = self.positions + (radius - d)[:, None] * self.normals
        self.settings = settings
        self.radius, self.kp, self.mass = float(radius), float(kp), float(mass)
        self.kv = 2.0 * np.sqrt(self.kp * self.mass)
        self._actuators: np.ndarray | None = None

    def _name(self, i: int, what: str = "") -> str:
        return f"{self.mode}_{i}{what}"

    def attach(self, spec) -> None:
        import mujoco

        for i, r in enumerate(self.rest):
            body = spec.worldbody.add_body(name=self._name(i), pos=r.tolist())
            for k, axis in enumerate(AXES):
                joint = body.add_joint(
                    name=self._name(i, f"_{axis}"),
                    type=mujoco.mjtJoint.mjJNT_SLIDE,
                    axis=np.eye(3)[k].tolist(),
                )
                joint.armature = 0.0
                act = spec.add_actuator(name=self._name(i, f"_{axis}"), target=joint.name)
                act.trntype = mujoco.mjtTrn.mjTRN_JOINT
                act.set_to_position(kp=self.kp, kv=self.kv)
            geom = body.add_geom(
                name=self._name(i, "_tip"),
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[self.radius, 0.0, 0.0],
            )
            geom.mass = self.mass
            effector_geom(geom, self.settings)

    def bind(self, model, data) -> None:
        import mujoco

        ids, qpos = [], []
        for i in range(len(self.rest)):
            for axis in AXES:
                name = self._name(i, f"_{axis}")
                ids.append(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name))
                jnt = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
                qpos.append(model.jnt_qposadr[jnt])
                data.qpos[model.jnt_qposadr[jnt]] = 0.0  # the rest position
        self._actuators = np.asarray(ids, dtype=int)
        self._qpos = np.asarray(qpos, dtype=int)
        self._per_squeeze = self.forces.reshape(-1) / self.kp  # targets at squeeze 1 [m]
        self._base = np.zeros(len(self._qpos))  # [m] b_i - r_i

    def rebase(self, model, data) -> None:
        """``b_i = x_i``: the targets follow the fingertips' give (module docstring)."""
        self._base = data.qpos[self._qpos].copy()

    def control(self, model, data, squeeze: float) -> None:
        s = min(1.0, max(0.0, float(squeeze)))
        data.ctrl[self._actuators] = self._base + self._per_squeeze * s

    def contact_geoms(self) -> set[str]:
        return {self._name(i, "_tip") for i in range(len(self.rest))}

    def site_geoms(self, model) -> list[set[int]]:
        """Per site, the id of its fingertip sphere."""
        import mujoco

        kind = mujoco.mjtObj.mjOBJ_GEOM
        return [
            {mujoco.mj_name2id(model, kind, self._name(i, "_tip"))} for i in range(len(self.rest))
        ]
