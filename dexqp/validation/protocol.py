"""The validation protocol: squeeze, settle, then push the object six ways.

1. Build the scene (:mod:`dexqp.validation.scene`) with the effector attached, compile,
   bind (the effector at its planned configuration).
2. Squeeze: ``squeeze`` ramps linearly from 0 to 1 over ``ramp_s`` (0.2 s), then is held
   for ``hold_s`` (0.3 s). At each of ``rebase_s`` (0.1 s and 0.2 s into the hold) the
   effector re-bases its servo targets on where it sits (``effector.rebase``): a servo
   of stiffness k whose target is ``rest + f / k`` pushes only ``f - k d`` once the
   contact has given by d (a fingertip's penetration: 13-15 % of the squeeze at
   kp 2000 N/m), so the targets become ``x + f / k`` (x the settled position) and the
   servos push the planned squeeze at rest (measured after two re-bases: fingertips
   within 0.2 %, a hand whose pads touch where planned within 0.5-1.4 %; the second
   re-base takes the further give that the first one's extra force causes). The settle
   drift is the object's displacement [m] and rotation [deg] from its start (the origin,
   identity) at the end of the hold; the penetration at rest the largest contact
   penetration then (``-dist`` over the object's contacts).
   A grasp that moves more than ``max_settle_displacement`` (5 mm) or turns more than
   ``max_settle_rotation_deg`` (5 degrees) while settling did not hold: the grasp the
   disturbances would test is then not the planned one (an object pushed out of the
   hand and wedged elsewhere can resist the pushes; measured on the Utah/MIT sphere
   example's hand grasp: 17 mm, 12 degrees). Grasps that settle in place move far less:
   0.1-0.9 mm (docs/validation.md).
3. From the same settled state (``mj_copyData``), for each of +x, -x, +y, -y, +z, -z: a
   force ``m g`` (g = 9.81 m/s^2, m the object's mass) on the object at its centre of
   mass (``data.xfrc_applied``) for ``disturb_s`` (1 s), the squeeze kept at 1. The
   direction holds when the largest displacement of the centre of mass over that
   second, from where it settled, is under ``max_displacement`` (2 cm) and the largest
   rotation (the angle of ``R_settled^T R``) under ``max_rotation_deg`` (15 degrees).
4. The peak contact force is the largest normal force of any contact over the whole run.

A non-finite state (the simulation blew up), or one MuJoCo flags as unstable, ends that
phase: the direction (or the whole validation, while settling) does not hold, with a
reason; MuJoCo's warnings are caught during the run (``set_mju_user_warning``) and the
first is added to the reason; no NaN reaches the JSON.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from dexqp.validation.scene import OBJECT_BODY

GRAVITY = 9.81  # [m/s^2]
DIRECTIONS = (
    ("+x", (1.0, 0.0, 0.0)),
    ("-x", (-1.0, 0.0, 0.0)),
    ("+y", (0.0, 1.0, 0.0)),
    ("-y", (0.0, -1.0, 0.0)),
    ("+z", (0.0, 0.0, 1.0)),
    ("-z", (0.0, 0.0, -1.0)),
)
SCHEMA = "dexqp.validation/1"


@dataclass(frozen=True)
class ProtocolSettings:
    """Durations [s] and the hold criterion (module docstring)."""

    ramp_s: float = 0.2
    hold_s: float = 0.3
    rebase_s: tuple = (0.1, 0.2)  # [s] into the hold: the effector re-bases its targets
    disturb_s: float = 1.0
    max_displacement: float = 0.02  # [m]
    max_rotation_deg: float = 15.0
    max_settle_displacement: float = 0.005  # [m]
    max_settle_rotation_deg: float = 5.0
    record_every: int = 10  # trajectory samples: every this many steps

    def to_json(self) -> dict:
        return {
            "ramp_s": self.ramp_s,
            "hold_s": self.hold_s,
            "rebase_s": list(self.rebase_s),
            "disturb_s": self.disturb_s,
            "max_displacement_m": self.max_displacement,
            "max_rotation_deg": self.max_rotation_deg,
            "max_settle_displacement_m": self.max_settle_displacement,
            "max_settle_rotation_deg": self.max_settle_rotation_deg,
        }


@dataclass(frozen=True)
class DirectionOutcome:
    """One disturbance direction: the largest displacement [m] and rotation [deg] of the
    object over the disturbance, whether it held, and why not (or "")."""

    direction: str
    held: bool
    displacement_m: float
    rotation_deg: float
    reason: str = ""
    times: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    displacement: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    rotation: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def to_json(self) -> dict:
        return {
            "direction": self.direction,
            "held": self.held,
            "displacement_m": _finite(self.displacement_m),
            "rotation_deg": _finite(self.rotation_deg),
            "reason": self.reason,
        }


def _finite(x) -> float | None:
    """x as a float, or None when not finite (JSON has no NaN)."""
    x = float(x)
    return x if np.isfinite(x) else None


@dataclass(frozen=True)
class Validation:
    """The outcome of a validation (``to_json``: dexqp.validation/1, docs/definitions.md)."""

    result: str | None
    mode: str
    grip_force: float
    disturbance: float
    held: bool
    directions: tuple
    penetration_m: float
    max_contact_force: float
    settle_drift_m: float
    settle_rotation_deg: float
    reason: str
    internal_forces: dict
    object: dict
    site_distances_m: list
    normal_deviation_deg: list
    normals: str
    contact: dict
    protocol: dict
    timing: dict
    engine: dict
    rest: object = None  # dexqp.validation.realised.RealisedSqueeze, or None

    @property
    def held_count(self) -> int:
        return sum(d.held for d in self.directions)

    def to_json(self) -> dict:
        return {
            "schema": SCHEMA,
            "result": self.result,
            "mode": self.mode,
            "grip_force": self.grip_force,
            "disturbance": self.disturbance,
            "held": self.held,
            "held_directions": self.held_count,
            "directions": [d.to_json() for d in self.directions],
            "penetration_m": _finite(self.penetration_m),
            "max_contact_force": _finite(self.max_contact_force),
            "settle_drift_m": _finite(self.settle_drift_m),
            "settle_rotation_deg": _finite(self.settle_rotation_deg),
            "reason": self.reason,
            "internal_forces": self.internal_forces,
            "object": self.object,
            "site_distances_m": self.site_distances_m,
            "normal_deviation_deg": self.normal_deviation_deg,
            "normals": self.normals,
            "contact": self.contact,
            "protocol": self.protocol,
            "timing": self.timing,
            "engine": self.engine,
            "rest": None if self.rest is None else self.rest.to_json(),
        }


def _angle_deg(q0, q) -> float:
    """The rotation angle [deg] between unit quaternions q0 and q: 2 acos |q0 . q|."""
    dot = abs(q0[0] * q[0] + q0[1] * q[1] + q0[2] * q[2] + q0[3] * q[3])
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


class _Run:
    """The compiled scene and the bookkeeping of one validation."""

    def __init__(self, spec, effector, settings: ProtocolSettings):
        import mujoco

        self.mj = mujoco
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.effector = effector
        self.settings = settings
        effector.bind(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        self.body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
        self.object_geom = self.model.geom_bodyid == self.body  # (ngeom,) bool
        bad = mujoco.mjtWarning
        self._bad = [
            int(w)
            for w in (
                bad.mjWARN_BADQPOS,
                bad.mjWARN_BADQVEL,
                bad.mjWARN_BADQACC,
                bad.mjWARN_BADCTRL,
            )
        ]
        self.peak_force = 0.0

    def com(self, data) -> np.ndarray:
        return data.xipos[self.body].copy()

    def quat(self, data) -> np.ndarray:
        return data.xquat[self.body].copy()

    def finite(self, data) -> bool:
        """False when the state is not finite, or MuJoCo met a bad qpos, qvel, qacc (it
        then resets the state to the model's rest, which must not read as a hold) or ctrl
        (it then zeroes the controls) at any step so far: its warning counters keep
        count, so one check at the end of a phase covers every step of it."""
        if any(data.warning[w].number > 0 for w in self._bad):
            return False
        return bool(np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel)))

    def contacts(self, data) -> tuple[float, float]:
        """(largest penetration [m], largest normal force [N]) over the contacts that
        involve the object (a hand's links also touch one another: those are left out).
        With elliptic cones a contact's normal force is its first constraint row's force,
        ``efc_force[efc_address]`` (the first entry of ``mj_contactForce``)."""
        if data.ncon == 0:
            return 0.0, 0.0
        con = data.contact
        on_object = self.object_geom[con.geom1] | self.object_geom[con.geom2]
        if not on_object.any():
            return 0.0, 0.0
        addr = con.efc_address[on_object]
        addr = addr[addr >= 0]  # -1: a contact that is no constraint (not active)
        force = float(data.efc_force[addr].max()) if len(addr) else 0.0
        return max(0.0, -float(con.dist[on_object].min())), force

    def step(self, data, squeeze: float) -> None:
        self.effector.control(self.model, data, squeeze)
        self.mj.mj_step(self.model, data)
        if data.ncon:
            _, f = self.contacts(data)
            if f > self.peak_force:
                self.peak_force = f


def run_protocol(
    spec, effector, mass: float, settings: ProtocolSettings = ProtocolSettings(), at_rest=None
):
    """Squeeze, settle, push six ways (module docstring).

    ``at_rest(model, data, object_body)``, when given, is called on the settled state
    (before the disturbances) and its value returned (the squeeze realised at rest,
    :func:`dexqp.validation.realised.realised_squeeze`); None when the settle diverged.

    Returns:
        (directions, penetration [m], peak contact force [N], settle drift [m], settle
        rotation [deg], reason ("" or why it did not hold), timing {build_s, settle_s,
        directions_s}, the value of ``at_rest``).
    """
    import mujoco

    warnings: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(warnings.append)  # not to stdout and MUJOCO_LOG.TXT
    try:
        out = _run_protocol(spec, effector, mass, settings, at_rest)
    finally:
        mujoco.set_mju_user_warning(previous)
    outcomes, penetration, peak, drift, turn, reason, timing, rest = out
    if warnings and reason:
        reason += f" (MuJoCo: {warnings[0].strip()})"
    return outcomes, penetration, peak, drift, turn, reason, timing, rest


def _run_protocol(spec, effector, mass: float, settings: ProtocolSettings, at_rest=None):
    t0 = time.perf_counter()
    run = _Run(spec, effector, settings)
    model, data = run.model, run.data
    dt = model.opt.timestep
    t1 = time.perf_counter()
    com0, q0 = run.com(data), run.quat(data)
    n_ramp, n_hold = int(round(settings.ramp_s / dt)), int(round(settings.hold_s / dt))
    rebase = {n_ramp + int(round(t / dt)) for t in settings.rebase_s if 0 <= t < settings.hold_s}
    for k in range(n_ramp + n_hold):
        if k in rebase and hasattr(effector, "rebase"):
            effector.rebase(model, data)
        run.step(data, min(1.0, (k + 1) / max(n_ramp, 1)))
    t2 = time.perf_counter()
    disturbance = mass * GRAVITY
    if not run.finite(data):
        nan = float("nan")
        why = "the simulation diverged while settling"
        outcomes = tuple(DirectionOutcome(name, False, nan, nan, why) for name, _ in DIRECTIONS)
        timing = {"build_s": t1 - t0, "settle_s": t2 - t1, "directions_s": 0.0}
        return outcomes, nan, nan, nan, nan, why, timing, None
    rest = None if at_rest is None else at_rest(model, data, run.body)
    settled_com, settled_q = run.com(data), run.quat(data)
    drift = float(np.linalg.norm(settled_com - com0))
    turn = _angle_deg(q0, settled_q)
    penetration, _ = run.contacts(data)
    reason = ""
    if drift >= settings.max_settle_displacement or turn >= settings.max_settle_rotation_deg:
        reason = (
            f"the object moved {drift * 1e3:.1f} mm and turned {turn:.1f} deg while "
            "the grip settled"
        )
    work = run.mj.MjData(model)
    n_dist = int(round(settings.disturb_s / dt))
    every = max(1, settings.record_every)
    xipos, xquat, body = work.xipos, work.xquat, run.body
    cx, cy, cz = (float(v) for v in settled_com)
    outcomes = []
    for name, d in DIRECTIONS:
        run.mj.mj_copyData(work, model, data)
        work.xfrc_applied[body, :3] = disturbance * np.asarray(d)
        times, disp, rot = [], [], []
        worst_d = worst_r = 0.0
        for k in range(n_dist):
            run.step(work, 1.0)
            p, q = xipos[body], xquat[body]
            x = math.sqrt((p[0] - cx) ** 2 + (p[1] - cy) ** 2 + (p[2] - cz) ** 2)
            a = _angle_deg(settled_q, q)
            if x > worst_d:
                worst_d = x
            if a > worst_r:
                worst_r = a
            if (k + 1) % every == 0:
                times.append((k + 1) * dt)
                disp.append(x)
                rot.append(a)
        why = ""
        if not run.finite(work):
            worst_d = worst_r = float("nan")
            why = "the simulation diverged"
        held = (
            not why and worst_d < settings.max_displacement and worst_r < settings.max_rotation_deg
        )
        if not held and not why:
            why = f"moved {worst_d * 1e3:.1f} mm, turned {worst_r:.1f} deg"
        outcomes.append(
            DirectionOutcome(
                name,
                bool(held),
                worst_d,
                worst_r,
                why,
                np.array(times),
                np.array(disp),
                np.array(rot),
            )
        )
    t3 = time.perf_counter()
    timing = {"build_s": t1 - t0, "settle_s": t2 - t1, "directions_s": t3 - t2}
    return tuple(outcomes), penetration, run.peak_force, drift, turn, reason, timing, rest
