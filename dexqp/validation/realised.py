"""The squeeze the simulation realises at rest, against the planned one.

After the settle (:mod:`dexqp.validation.protocol`) every contact that involves the
object is attributed to the site whose effector geoms it touches (a fingertip sphere;
a hand's fingertip link, :meth:`dexqp.validation.hand.Hand.site_geoms`) or, when it
touches none of them, to "other" (a hand's palm or another phalanx). Per site i, with
MuJoCo's contacts k on its geoms (point ``x_k`` [m], outward object normal ``m_k``, force
``F_k`` [N] on the object, normal force ``F_n,k = -m_k . F_k``):

- ``force`` ``F_i = sum_k F_k`` [N] against the planned internal force ``f_i``: the
  relative error ``|F_i - f_i| / |f_i|``;
- ``offset`` [m]: the distance from the planned site ``p_i`` to the contacts' centre
  ``x_i = sum_k F_n,k x_k / sum_k F_n,k`` (the plain mean when no normal force);
- ``normal_deviation`` [deg]: the angle between the planned normal ``n_i`` (the simulated
  surface's at the site) and ``sum_k F_n,k m_k`` (normalised);
- ``utilisation``: the largest ``|F_t,k| / (mu F_n,k)`` of its contacts (1: on the cone,
  the contact slides), against the planned ``|f_t,i| / (mu f_n,i)``.

The squeeze the disturbances test is the planned one only where each site is touched
within :data:`OFFSET_TOLERANCE` of where it was planned: a contact elsewhere on the
fingertip's shapes (a hand pad whose collision shape is not the planner's pad model)
has another normal and another lever arm, so the planned internal forces do not
balance there and the cones the planner certified are not the ones that are loaded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: [m] largest distance between a site and the centre of its simulated contacts for the
#: grasp to count as the planned one. A fingertip that touches where it was planned
#: moves its contact only by the soft contacts' penetration at rest (0.1-0.3 mm,
#: docs/validation.md) and the pad's roll over it; measured 0.02-0.13 mm on hand grasps
#: whose pads are the planner's, 2.2-5.6 mm where the URDF's distal cylinder touched
#: instead (docs/validation.md, "Pads that touch off their sites").
OFFSET_TOLERANCE = 1e-3


@dataclass(frozen=True)
class SiteAtRest:
    """One site's simulated contacts at rest (module docstring); lengths [m], forces [N]."""

    site: str
    contacts: int
    offset_m: float | None
    force: np.ndarray
    planned_force: np.ndarray
    force_error: float
    normal_deviation_deg: float | None
    utilisation: float | None
    planned_utilisation: float | None

    def to_json(self) -> dict:
        return {
            "site": self.site,
            "contacts": self.contacts,
            "offset_m": self.offset_m,
            "force": self.force.tolist(),
            "planned_force": self.planned_force.tolist(),
            "force_error": self.force_error,
            "normal_deviation_deg": self.normal_deviation_deg,
            "utilisation": self.utilisation,
            "planned_utilisation": self.planned_utilisation,
        }


@dataclass(frozen=True)
class RealisedSqueeze:
    """The contacts at rest: per site, and the force [N] each other body puts on the
    object (``other``: body name -> |sum of its contact forces|)."""

    sites: tuple[SiteAtRest, ...]
    other: dict

    @property
    def max_offset_m(self) -> float | None:
        offsets = [s.offset_m for s in self.sites if s.offset_m is not None]
        return max(offsets) if offsets else None

    @property
    def max_force_error(self) -> float:
        return max((s.force_error for s in self.sites), default=0.0)

    @property
    def as_planned(self) -> bool:
        """Every site touched within OFFSET_TOLERANCE of where it was planned."""
        return all(s.offset_m is not None and s.offset_m <= OFFSET_TOLERANCE for s in self.sites)

    def to_json(self) -> dict:
        return {
            "as_planned": self.as_planned,
            "offset_tolerance_m": OFFSET_TOLERANCE,
            "max_offset_m": self.max_offset_m,
            "max_force_error": self.max_force_error,
            "sites": [s.to_json() for s in self.sites],
            "other": dict(self.other),
        }

    def summary(self) -> str:
        """One line for the command's report."""
        offsets = [s.offset_m for s in self.sites if s.offset_m is not None]
        untouched = [s.site for s in self.sites if s.offset_m is None]
        use = max((s.utilisation or 0.0) for s in self.sites)
        planned = max((s.planned_utilisation or 0.0) for s in self.sites)
        text = "at rest: "
        if offsets:
            text += (
                f"contacts {min(offsets) * 1e3:.2f}-{max(offsets) * 1e3:.2f} mm from their "
                f"sites, squeeze within {100 * self.max_force_error:.0f} % of the planned, "
                f"largest cone use {use:.2f} (planned {planned:.2f})"
            )
        if untouched:
            text += f"; untouched: {', '.join(untouched)}"
        if self.other:
            text += "; other bodies: " + ", ".join(f"{k} {v:.2f} N" for k, v in self.other.items())
        if not self.as_planned:
            text += (
                f" -- NOT the planned grasp (a site's contacts more than "
                f"{OFFSET_TOLERANCE * 1e3:g} mm from it)"
            )
        return text


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _utilisation(force: np.ndarray, outward: np.ndarray, mu: float) -> float:
    """``|f_t| / (mu f_n)`` of a force on the object at a contact of outward normal m
    (inf when the normal force is not positive)."""
    fn = -float(force @ outward)
    ft = float(np.linalg.norm(force + fn * outward))
    return ft / (mu * fn) if fn > 0 else float("inf")


def realised_squeeze(
    model, data, object_body: int, site_geoms, names, positions, normals, forces, mu: float
) -> RealisedSqueeze:
    """The contacts of ``data`` (after a step or ``mj_forward``) attributed to the sites
    (module docstring).

    Args:
        model, data: MuJoCo's.
        object_body: the object's body id.
        site_geoms: per site, the geom ids of its effector (a sequence of sets).
        names: (n,) site names; positions (n, 3) [m]; normals (n, 3) outward unit
            normals; forces (n, 3) [N] the planned internal forces on the object.
        mu: the friction coefficient.
    """
    import mujoco

    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=float).reshape(-1, 3)
    f = np.asarray(forces, dtype=float).reshape(-1, 3)
    owner = {int(g): i for i, geoms in enumerate(site_geoms) for g in geoms}
    per_site: list[list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = [[] for _ in p]
    other: dict[str, np.ndarray] = {}
    wrench = np.zeros(6)
    for k in range(data.ncon):
        con = data.contact[k]
        b1, b2 = model.geom_bodyid[con.geom1], model.geom_bodyid[con.geom2]
        if object_body not in (b1, b2) or con.efc_address < 0:
            continue
        mujoco.mj_contactForce(model, data, k, wrench)
        frame = con.frame.reshape(3, 3)
        on_geom2 = frame.T @ wrench[:3]  # the force on geom2, world frame
        if b1 == object_body:  # the frame's normal points from geom1 (the object) out
            force, outward, geom = -on_geom2, frame[0].copy(), int(con.geom2)
        else:
            force, outward, geom = on_geom2, -frame[0], int(con.geom1)
        if geom in owner:
            per_site[owner[geom]].append((np.array(con.pos), outward, force))
        else:
            body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[geom])
            other[body or str(geom)] = other.get(body or str(geom), np.zeros(3)) + force
    out = []
    for i, found in enumerate(per_site):
        planned = f[i]
        realised = sum((c[2] for c in found), np.zeros(3))
        scale = max(float(np.linalg.norm(planned)), 1e-12)
        offset = deviation = use = None
        if found:
            x = np.array([c[0] for c in found])
            m = np.array([c[1] for c in found])
            F = np.array([c[2] for c in found])
            fn = np.maximum(-np.einsum("ka,ka->k", F, m), 0.0)
            w = fn / fn.sum() if fn.sum() > 0 else np.full(len(fn), 1.0 / len(fn))
            offset = float(np.linalg.norm(w @ x - p[i]))
            mean = w @ m
            cos = float(mean @ nrm[i]) / max(float(np.linalg.norm(mean)), 1e-12)
            deviation = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
            # a contact without normal force carries nothing: its ratio says nothing
            loaded = [_utilisation(Fk, mk, mu) for Fk, mk, n in zip(F, m, fn, strict=True) if n > 0]
            use = _finite(max(loaded)) if loaded else None
        out.append(
            SiteAtRest(
                site=str(names[i]),
                contacts=len(found),
                offset_m=offset,
                force=realised,
                planned_force=planned.copy(),
                force_error=float(np.linalg.norm(realised - planned)) / scale,
                normal_deviation_deg=deviation,
                utilisation=use,
                planned_utilisation=_finite(_utilisation(planned, nrm[i], mu)),
            )
        )
    others = {k: float(np.linalg.norm(v)) for k, v in sorted(other.items())}
    return RealisedSqueeze(sites=tuple(out), other=others)
