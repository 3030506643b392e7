"""A physically valid hand: pads that face the object, links that stay out of it.

Two kinds of constraint, each a value ``g(q) >= 0`` [m] (satisfied when non-negative)
with its linearisation ``g(q) + dg/dq dq >= 0`` (``dq`` the hand's tangent step, the
convention of :mod:`dexqp.hand.model`), the rows of the inverse kinematics
(:func:`dexqp.hand.ik.solve_ik`, ``constraints=``) and of the step QP
(:mod:`dexqp.planning.terms`, ``PadOrientation`` and ``LinkClearance``).

**Pad orientation.** Each fingertip has a pad normal ``a_f``: a fixed unit axis of its
fingertip frame (``pad_normal`` of the hand description, default the frame's +z; the
Utah/MIT description's is (1, 0, 1)/sqrt(2), halfway between the distal link's palmar
side and its tip, so that the default cone's contacts lie on the link's end sphere),
``a_f = R_f(q) a_local`` in the object frame. The pad
faces the object within the cone ``theta_max`` when ``-n_i . a_f >= cos theta_max`` (n_i
the object's outward normal at the finger's site). With the fingertip's angular
Jacobian ``J_w`` (``d a = omega x a``, ``omega = J_w dq``)::

    g_pad = L (-n_i . a_f - cos theta_max),      dg_pad/dq = L (n_i x a_f)^T J_w

``L`` = :data:`PAD_LENGTH` [m] turns the cosine into a length (a turn of 1 rad moves a
point of the pad at L from its centre by L), so that all rows share one unit.

**Link clearance.** The URDF's collision shapes are covered by spheres (:func:`spheres`:
a sphere is itself; a cylinder or capsule of radius r, spheres of radius r along its
axis; a box, spheres of its smallest half-size on a grid over its mid-plane), spaced so
that the union's surface dips at most ``max_dip`` [m] between two neighbours. Sphere k
(centre ``c_k(q)``, radius ``r_k``) stays outside the object by its margin ``m_k``::

    g_k = d(c_k) - r_k - m_k,                     dg_k/dq = grad d(c_k)^T J_c,k

with ``d`` the object's signed distance (:func:`signed_distance`, positive outside) and
``J_c,k`` the Jacobian of the sphere's centre (the point Jacobian of its link). The
margin is ``margin`` for every link except the link that carries a site-making fingertip
(the distal phalanx, whose surface holds the pad): ``-pad_allowance`` there. A pad with
a radius rho (``pad_radius``, :meth:`dexqp.hand.model.Hand.pad_centres`) rolls on the
object: its centre sits at ``p + rho n`` and it touches the site tangentially, so the
link must stay out of the object (allowance ``max_dip``, the cover's own resolution). A
pad without one holds the contact at its frame point, and the allowance is the depth by
which the link dips around it when the pad tilts within the cone (a cylinder of radius r
rolled by theta about its axis dips ``r (1 - cos theta)``: 2.9 mm at r = 1 cm and 45
degrees; MuJoCo then sees the link in the object, docs/validation.md). Two spheres of
different digits, or of the palm and a digit's third or later link
(:data:`PALM_EXCLUDED_LINKS`), keep apart as well::

    g_kl = |c_k - c_l| - r_k - r_l - margin,   dg_kl/dq = u^T (J_c,k - J_c,l)

with u = unit(c_k - c_l).

Rows are built only for values below ``activation`` [m] (the classic velocity damper's
activation distance); :meth:`HandClearance.violation` measures every sphere. A sphere
whose centre a closed mesh shows to be farther out than ``r_k + m_k + activation``
(:meth:`dexqp.geometry.mesh.MeshSurface.outside_bound`: the mesh's bounding half-spaces)
has ``g_k > activation``: no row, no penalty, no violation, and its closest point is not
computed (:func:`signed_distance` with ``beyond``).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dexqp.errors import InputError
from dexqp.hand.ik import DEFAULT_IK_SOLVER
from dexqp.hand.model import Hand

__all__ = [
    "ClearanceRows",
    "ClearanceSettings",
    "HandClearance",
    "HandSpheres",
    "PAD_LENGTH",
    "pad_normals",
    "signed_distance",
    "spheres",
]

#: [m] L of the pad rows: the cosine's unit turned into a length (module docstring).
PAD_LENGTH = 0.01
#: links of each digit, counted from the palm, that are not checked against the palm:
#: the digit's first link (the palm's child) and the next, which sit at the palm's edge
#: (the Utah/MIT thumb's proximal cylinder overlaps the palm box by about 2 mm at its
#: mount); the same rule as the MuJoCo validation (dexqp.validation.hand).
PALM_EXCLUDED_LINKS = 2


@dataclass(frozen=True)
class ClearanceSettings:
    """What a valid hand configuration keeps (module docstring for the formulas).

    Attributes:
        pad_cone: theta_max [deg], the largest angle between a pad normal and the
            object's inward normal at its site. 30 degrees: the pad's centre stays the
            contact (a 1 cm pad radius rolled by 30 degrees moves the contact 5 mm).
        margin: [m] clearance of every link (and between digits). 1 mm: twice the
            sphere cover's dip, so that the URDF's shapes themselves stay clear.
        pad_allowance: [m] the depth the pad-carrying link may reach into the object, or
            None for: ``max_dip`` on a finger whose pad has a radius (``pad_radius`` > 0
            in the hand description: the pad centre sits at ``p + rho n``, so the pad
            touches the site tangentially at its point of normal -n, and the link is
            kept out of the object elsewhere to the sphere cover's resolution: a zero
            allowance leaves the touching sphere on its constraint's boundary, where the
            inverse kinematics iterates to its limit); else ``r (1 - cos pad_cone)``, what a link of
            radius r (the pad link's sphere nearest the pad) dips when rolled to the
            cone's edge about its axis with the contact held at the frame point (2.9 mm
            for the Utah/MIT 1 cm links at 45 degrees).
        activation: [m] a row is built when its value is below this (1 cm: one
            link radius; the trust region of one IK iteration moves a link by up to a
            few cm, and the merit check rejects a step that dives deeper).
        max_dip: [m] largest dip of the sphere cover's surface between two spheres.
        self_collision: also keep different digits (and palm and digits) apart.
    """

    pad_cone: float = 45.0
    margin: float = 1e-3
    pad_allowance: float | None = None
    activation: float = 1e-2
    max_dip: float = 5e-4
    self_collision: bool = True

    def __post_init__(self):
        if not 0.0 < self.pad_cone <= 180.0:
            raise InputError("hand.pad_cone", "an angle in (0, 180] [deg]", self.pad_cone)
        for key in ("margin", "pad_allowance", "activation", "max_dip"):
            v = getattr(self, key)
            if v is None and key == "pad_allowance":
                continue
            if not (math.isfinite(v) and v >= 0.0):
                raise InputError(f"hand.{key}", "a finite number >= 0 [m]", v)
        if not self.max_dip > 0.0:
            raise InputError("hand.max_dip", "a number > 0 [m]", self.max_dip)


@dataclass(frozen=True)
class HandSpheres:
    """The sphere cover of a hand's collision shapes (:func:`spheres`).

    Attributes:
        joint: (N,) the Pinocchio joint each sphere moves with.
        centre: (N, 3) [m] its centre in that joint's frame.
        radius: (N,) [m].
        digit: (N,) index of the finger in ``hand.fingers``, or -1 for a sphere on no
            finger's chain (the palm).
        depth: (N,) the link's place on its finger's chain (0: the palm's child), -1 for
            the palm.
        link: (N,) the URDF link (collision geometry) name, for reports.
    """

    joint: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    digit: np.ndarray
    depth: np.ndarray
    link: tuple[str, ...]

    @property
    def count(self) -> int:
        return int(self.radius.size)

    @property
    def groups(self) -> tuple[tuple[int, np.ndarray, np.ndarray], ...]:
        """``(joint, rows, centres)`` per joint that carries spheres, joints ascending:
        the spheres' indices (ascending) and their centres (k, 3) in the joint's frame
        (``centre[rows]``), computed once per cover."""
        hit = self.__dict__.get("_groups")
        if hit is None:
            hit = tuple(
                (int(j), rows, self.centre[rows])
                for j in np.unique(self.joint)
                for rows in [np.flatnonzero(self.joint == j)]
            )
            object.__setattr__(self, "_groups", hit)
        return hit

    @property
    def joint_index(self) -> tuple[np.ndarray, np.ndarray]:
        """``(joints, where)``: the joints that carry spheres (ascending) and each
        sphere's place among them (``np.unique(joint, return_inverse=True)``), computed
        once per cover."""
        hit = self.__dict__.get("_joint_index")
        if hit is None:
            hit = np.unique(self.joint.astype(np.int64), return_inverse=True)
            object.__setattr__(self, "_joint_index", hit)
        return hit


def _axis_offsets(half: float, radius: float, max_dip: float) -> np.ndarray:
    """Offsets along an axis in [-half, half] spaced so that spheres of ``radius`` dip at
    most ``max_dip`` between neighbours: spacing ``2 sqrt(r^2 - (r - dip)^2)``."""
    dip = min(max_dip, radius)
    spacing = 2.0 * math.sqrt(max(radius**2 - (radius - dip) ** 2, 0.0))
    if half <= 0.0 or spacing <= 0.0:
        return np.zeros(1)
    count = int(math.ceil(2.0 * half / spacing)) + 1
    return np.linspace(-half, half, count)


_MEMO: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def spheres(hand: Hand, max_dip: float = 5e-4) -> HandSpheres:
    """The sphere cover of ``hand.collision_model`` (module docstring), memoised per hand.

    Shapes: sphere (itself), cylinder and capsule (radius r, spheres along the axis, the
    cylinder's flat ends rounded to a capsule's); boxes are left to :func:`boxes`.
    Raises :class:`InputError` (key ``urdf``) for other shapes (meshes).
    """
    key = round(float(max_dip), 12)
    memo = _MEMO.setdefault(hand, {})
    if key in memo:
        return memo[key]
    model = hand.model
    owner = {}
    for i, f in enumerate(hand.fingers):
        for d, name in enumerate(f.joints):
            owner[int(model.getJointId(name))] = (i, d)
    joints, centres, radii, digits, depths, links = [], [], [], [], [], []
    for g in hand.collision_model.geometryObjects:
        shape = g.geometry
        kind = type(shape).__name__
        R, t = np.array(g.placement.rotation), np.array(g.placement.translation)
        if kind == "Sphere":
            local = np.zeros((1, 3))
            r = float(shape.radius)
        elif kind in ("Cylinder", "Capsule"):
            r = float(shape.radius)
            s = _axis_offsets(float(shape.halfLength), r, max_dip)
            local = np.outer(s, [0.0, 0.0, 1.0])
        elif kind == "Box":
            continue  # boxes are kept whole: :func:`boxes`
        else:
            raise InputError(
                "urdf",
                "collision shapes that are spheres, cylinders, capsules or boxes",
                f"{g.name}: {kind}",
            )
        joint = int(g.parentJoint)
        digit, depth = owner.get(joint, (-1, -1))
        n = local.shape[0]
        joints.append(np.full(n, joint))
        centres.append(local @ R.T + t)
        radii.append(np.full(n, r))
        digits.append(np.full(n, digit))
        depths.append(np.full(n, depth))
        links += [g.name] * n
    if not joints:  # no sphere-covered shapes (a URDF without collision geometry)
        joints, centres, radii = [np.zeros(0, int)], [np.zeros((0, 3))], [np.zeros(0)]
        digits, depths = [np.zeros(0, int)], [np.zeros(0, int)]
    out = HandSpheres(
        joint=np.concatenate(joints),
        centre=np.concatenate(centres),
        radius=np.concatenate(radii),
        digit=np.concatenate(digits),
        depth=np.concatenate(depths),
        link=tuple(links),
    )
    memo[key] = out
    return out


@dataclass(frozen=True)
class HandBox:
    """A box collision shape: its joint, its placement in the joint frame (rotation
    (3, 3), translation (3,) [m]), half sizes (3,) [m], digit and depth as in
    :class:`HandSpheres`, and its name."""

    joint: int
    rotation: np.ndarray
    translation: np.ndarray
    half: np.ndarray
    digit: int
    depth: int
    link: str


def boxes(hand: Hand) -> tuple[HandBox, ...]:
    """The box collision shapes of ``hand.collision_model`` (the Utah/MIT palm)."""
    model = hand.model
    owner = {}
    for i, f in enumerate(hand.fingers):
        for d, name in enumerate(f.joints):
            owner[int(model.getJointId(name))] = (i, d)
    out = []
    for g in hand.collision_model.geometryObjects:
        if type(g.geometry).__name__ != "Box":
            continue
        digit, depth = owner.get(int(g.parentJoint), (-1, -1))
        out.append(
            HandBox(
                joint=int(g.parentJoint),
                rotation=np.array(g.placement.rotation),
                translation=np.array(g.placement.translation),
                half=np.array(g.geometry.halfSide, dtype=float),
                digit=digit,
                depth=depth,
                link=g.name,
            )
        )
    return tuple(out)


def box_signed_distance(half: np.ndarray, points: np.ndarray, gradient: bool = True):
    """Signed distance [m] of points (N, 3), in the box's frame, to the box of half sizes
    ``half`` (positive outside) and its gradient (N, 3) in that frame (None without
    ``gradient``): with ``e = |p| - half``, ``d = |max(e, 0)| + min(max_a e_a, 0)``."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    e = np.abs(p) - half
    out = np.maximum(e, 0.0)
    norm = np.linalg.norm(out, axis=1)
    inside = np.minimum(e.max(axis=1), 0.0)
    if not gradient:
        return norm + inside, None
    grad = np.where(norm[:, None] > 0, out * np.sign(p) / np.maximum(norm, 1e-300)[:, None], 0.0)
    face = e.argmax(axis=1)
    inner = np.zeros_like(p)
    inner[np.arange(len(p)), face] = np.where(p[np.arange(len(p)), face] < 0, -1.0, 1.0)
    grad = np.where(norm[:, None] > 0, grad, inner)
    return norm + inside, grad


def sphere_kinematics(hand: Hand, cover: HandSpheres, q: np.ndarray, jacobians: bool = True):
    """Centres (N, 3) [m] in the object frame and, with ``jacobians``, their Jacobians
    (N, 3, nv): ``J_c = J_v - [c - o_j]x J_w`` from the parent joint's
    LOCAL_WORLD_ALIGNED Jacobian ``[J_v; J_w]`` (o_j the joint's origin)."""
    import pinocchio as pin

    hand._forward(np.asarray(q, dtype=float), jacobians=jacobians)
    data = hand.data
    C = np.empty((cover.count, 3))
    J = np.empty((cover.count, 3, hand.nv)) if jacobians else None
    for j, rows, local in cover.groups:
        M = data.oMi[j]
        o = np.array(M.translation)
        c = local @ np.array(M.rotation).T + o
        C[rows] = c
        if jacobians:
            J6 = np.array(pin.getJointJacobian(hand.model, data, j, pin.LOCAL_WORLD_ALIGNED))
            r = c - o  # (k, 3)
            Jw = J6[3:]
            # J_c = J_v - [r]x J_w = J_v + [J_w columns] x r, per row
            J[rows] = J6[:3][None] - np.cross(r[:, None, :], Jw.T[None, :, :]).transpose(0, 2, 1)
    return C, J


def signed_distance(surface, points, beyond=None) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance [m] of points (N, 3) to the surface (positive outside) and its
    gradient (N, 3), the unit vector from the closest point, signed by the outward
    normal there (the normal itself for a point on the surface).

    A mesh uses its closest points and the interpolated vertex normal of the closest
    face; a quadric its projection and gradient normal; other surfaces ``locate``.

    ``beyond`` (N,) [m], or None: a point that a surface with ``outside_bound`` (a closed
    mesh, :meth:`dexqp.geometry.mesh.MeshSurface.outside_bound`) shows to be outside by
    more than its ``beyond`` is not located: its distance is +inf and its gradient 0 (for
    callers that only use distances up to ``beyond``; every other point is exact).
    """
    x = np.atleast_2d(np.asarray(points, dtype=float)).reshape(-1, 3)
    if beyond is not None and hasattr(surface, "outside_bound") and len(x):
        near = np.flatnonzero(~(surface.outside_bound(x) > np.asarray(beyond, dtype=float)))
        dist, grad = np.full(len(x), np.inf), np.zeros_like(x)
        if near.size:
            dist[near], grad[near] = signed_distance(surface, x[near])
        return dist, grad
    if hasattr(surface, "closest") and hasattr(surface, "vertex_normals"):
        p, face, bary = surface.closest(x)
        n = np.einsum("nk,nkx->nx", bary, surface.vertex_normals[surface.faces[face]])
    elif hasattr(surface, "_normals"):
        p = surface.project(x)
        n = surface._normals(p)
    elif hasattr(surface, "_normals_and_curvatures"):
        p = surface.project(x)
        n = surface._normals_and_curvatures(p)[0]
    else:
        located = [surface.locate(xi) for xi in x]
        p = np.array([s.position for s in located])
        n = np.array([s.normal for s in located])
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    v = x - p
    dist = np.linalg.norm(v, axis=1)
    sign = np.where(np.einsum("nx,nx->n", v, n) < 0.0, -1.0, 1.0)
    unit = v / np.maximum(dist, 1e-300)[:, None]
    grad = np.where(dist[:, None] > 1e-12, sign[:, None] * unit, n)
    return sign * dist, grad


def pad_normals(hand: Hand, q: np.ndarray, fingers: Sequence[str] | None = None):
    """(n, 3) pad normals ``a_f`` (object frame) and (n, 3, nv) their fingertips' angular
    Jacobians ``J_w`` (LOCAL_WORLD_ALIGNED), for ``fingers`` (default all)."""
    import pinocchio as pin

    names = hand.finger_names if fingers is None else tuple(fingers)
    hand._forward(np.asarray(q, dtype=float), jacobians=True)
    local = {f.name: f.pad_normal for f in hand.description.fingers}
    A, Jw = [], []
    for name in names:
        f = hand.finger(name)
        R = np.array(hand.data.oMf[f.frame_id].rotation)
        A.append(R @ np.asarray(local.get(name) or (0.0, 0.0, 1.0), dtype=float))
        J = pin.getFrameJacobian(hand.model, hand.data, f.frame_id, pin.LOCAL_WORLD_ALIGNED)
        Jw.append(np.array(J[3:]))
    return np.array(A).reshape(-1, 3), np.array(Jw).reshape(-1, 3, hand.nv)


@dataclass(frozen=True)
class ClearanceRows:
    """Linearised constraints ``values + jacobian dq >= 0``.

    Attributes:
        values: (r,) g [m] at q.
        jacobian: (r, nv) dg/dq [m per unit dq].
        kinds: (r,) "pad", "object" or "self" per row.
        index: (r,) each row's constraint within its part (for "pad": the finger's
            place in ``fingers``; for a box: the object sample's index).
        part: (r,) the part (one kind of constraint of one shape family) each row is of,
            in the order of :meth:`HandClearance.values`.
    """

    values: np.ndarray
    jacobian: np.ndarray
    kinds: tuple[str, ...]
    index: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    part: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


#: [m] spacing of the object's surface sample that the boxes are checked against: the
#: object's surface can bulge into a flat box face between two samples by ``s^2 / (8 R)``
#: (R its radius of curvature): 0.04 mm at R = 2 cm.
SAMPLE_SPACING = 2.5e-3
#: rows per box and object: its deepest sample points (a flat face against a convex
#: object touches near one point; the neighbours keep the rows from switching).
BOX_ROWS = 4

_SAMPLES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
#: configurations whose constraint values :meth:`HandClearance._parts` keeps
MEMO_SIZE = 2


def object_sample(surface) -> np.ndarray:
    """(N, 3) [m] area-uniform points of the surface at :data:`SAMPLE_SPACING` (between
    500 and 20000 of them), memoised per surface."""
    try:
        hit = _SAMPLES.get(surface)
    except TypeError:  # an unhashable surface: no memo
        hit = None
    if hit is not None:
        return hit
    area = float(surface.sample(256).area)
    count = int(np.clip(area / SAMPLE_SPACING**2, 500, 20000))
    pts = np.asarray(surface.sample(count).position, dtype=float)
    try:
        _SAMPLES[surface] = pts
    except TypeError:
        pass
    return pts


def _point_jacobians(hand: Hand, joint: int, points: np.ndarray, memo=None) -> np.ndarray:
    """(k, 3, nv) Jacobians of world points (k, 3) moving with ``joint`` (kinematics of
    ``hand.data`` current): ``J_v - [x - o_j]x J_w``, the cross product of each column of
    ``J_w`` written out (``(r x w)_0 = r_1 w_2 - r_2 w_1``, ...). ``memo``: a dict that
    keeps the joint's Jacobian and origin for further calls at the same kinematics."""
    import pinocchio as pin

    joint = int(joint)
    hit = None if memo is None else memo.get(joint)
    if hit is None:
        J6 = np.array(pin.getJointJacobian(hand.model, hand.data, joint, pin.LOCAL_WORLD_ALIGNED))
        hit = (J6[:3], J6[3:], np.array(hand.data.oMi[joint].translation))
        if memo is not None:
            memo[joint] = hit
    Jv, Jw, o = hit
    r = np.asarray(points, dtype=float).reshape(-1, 3) - o
    r0, r1, r2 = r[:, 0:1], r[:, 1:2], r[:, 2:3]
    out = np.empty((r.shape[0], 3, Jv.shape[1]))
    out[:, 0] = Jv[0] - (r1 * Jw[2] - r2 * Jw[1])
    out[:, 1] = Jv[1] - (r2 * Jw[0] - r0 * Jw[2])
    out[:, 2] = Jv[2] - (r0 * Jw[1] - r1 * Jw[0])
    return out


def _smallest(values: np.ndarray, count: int) -> np.ndarray:
    """Indices of the ``count`` smallest values, smallest first (equal values by index):
    ``np.argsort(values, kind="stable")[:count]``, from a partition of the array."""
    if values.size <= count:
        return np.argsort(values, kind="stable")
    kth = np.partition(values, count - 1)[count - 1]
    near = np.flatnonzero(values <= kth)  # the count smallest and any tie of the last
    return near[np.argsort(values[near], kind="stable")][:count]


@dataclass(frozen=True)
class _Part:
    """Values g (r,) [m] of one kind of constraint, ``jac(rows) -> (k, nv)`` and a group
    per value (a link, a pair of links): :meth:`HandClearance.rows` keeps the lowest
    value of each group (None: every value its own group)."""

    kind: str
    values: np.ndarray
    jac: object
    groups: np.ndarray | None = None
    ids: np.ndarray | None = None


class _Shared:
    """What :class:`HandClearance` derives from (hand, surface, fingers, settings) alone,
    whatever the sites' normals: the sphere cover and boxes, the object sample, the
    spheres' margins and pairs (read-only arrays), and a memo of the boxes' deepest object
    samples per box pose (:meth:`box_samples`)."""

    def __init__(self, hand: Hand, surface, fingers: tuple[str, ...], st: ClearanceSettings):
        self.cover = spheres(hand, st.max_dip)
        self.boxes = boxes(hand)
        self.samples = object_sample(surface) if self.boxes else np.zeros((0, 3))
        cover = self.cover
        _, self.link_id = np.unique(np.array(cover.link), return_inverse=True)
        self.cos_cone = math.cos(math.radians(st.pad_cone))
        self.sphere_margin = np.full(cover.count, st.margin)
        for f in fingers:
            frame = hand.model.frames[hand.finger(f).frame_id]
            on_pad = np.flatnonzero(cover.joint == int(frame.parentJoint))
            if not on_pad.size:
                continue
            allowance = st.pad_allowance
            if allowance is None and hand.pad_radii[hand.finger_names.index(f)] > 0:
                allowance = st.max_dip  # the pad rolls to the site: tangent there
            elif allowance is None:
                tip = np.array(frame.placement.translation)  # in the joint's frame
                near = on_pad[np.argmin(np.linalg.norm(cover.centre[on_pad] - tip, axis=1))]
                allowance = float(cover.radius[near]) * (1.0 - self.cos_cone)
            self.sphere_margin[on_pad] = -allowance
        #: [m] per sphere: the distance of its centre beyond which g_k > activation
        self.beyond = cover.radius + self.sphere_margin + st.activation
        empty = (np.zeros(0, int), np.zeros(0, int))
        self.pairs = empty
        self.box_pairs = [np.zeros(0, int) for _ in self.boxes]
        if st.self_collision:
            a, b = np.triu_indices(cover.count, k=1)
            keep = HandClearance._apart(
                cover.digit[a], cover.depth[a], cover.digit[b], cover.depth[b]
            )
            self.pairs = (a[keep], b[keep])
            self.box_pairs = [
                np.flatnonzero(HandClearance._apart(bx.digit, bx.depth, cover.digit, cover.depth))
                for bx in self.boxes
            ]
        a, b = self.pairs
        #: per pair: the radii of its two spheres and its group (the pair of links)
        self.pair_radii = (cover.radius[a], cover.radius[b])
        self.pair_groups = self.link_id[a] * (self.link_id.max(initial=0) + 1) + self.link_id[b]
        self.box_pair_radii = [cover.radius[o] for o in self.box_pairs]
        self.box_pair_groups = [self.link_id[o] for o in self.box_pairs]
        arrays = [self.samples, self.link_id, self.sphere_margin, self.beyond, *self.pairs]
        arrays += [*self.box_pairs, *self.pair_radii, self.pair_groups]
        arrays += [*self.box_pair_radii, *self.box_pair_groups]
        for arr in arrays:
            arr.setflags(write=False)
        self._box_memo: dict = {}

    def box_samples(self, index: int, R: np.ndarray, t: np.ndarray):
        """For box ``index`` at pose (R, t) (its frame in the object frame): its signed
        distances to the :data:`BOX_ROWS` deepest object samples (smallest first), their
        indices, the sample points and the distance gradients there (object frame);
        memoised on the pose's exact numbers for the last :data:`BOX_MEMO_SIZE` poses
        (with the palm fixed, every configuration of an inverse kinematics shares them)."""
        key = (index, R.tobytes(), t.tobytes())
        hit = self._box_memo.get(key)
        if hit is not None:
            return hit
        box = self.boxes[index]
        local = (self.samples - t) @ R
        db, _ = box_signed_distance(box.half, local, gradient=False)
        deep = _smallest(db, BOX_ROWS)
        hit = (
            db[deep],
            deep,
            self.samples[deep],
            box_signed_distance(box.half, local[deep])[1] @ R.T,
        )
        if len(self._box_memo) >= BOX_MEMO_SIZE:
            self._box_memo.pop(next(iter(self._box_memo)))
        self._box_memo[key] = hit
        return hit


#: box poses whose deepest object samples :meth:`_Shared.box_samples` keeps
BOX_MEMO_SIZE = 16

#: (fingers, settings) whose :class:`_Shared` is kept per hand and surface (the
#: manipulation's relocations each ask for their own finger subset and pad cone)
SHARED_MEMO = 16
_SHARED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _shared(hand: Hand, surface, fingers: tuple[str, ...], settings: ClearanceSettings) -> _Shared:
    """The :class:`_Shared` of (hand, surface, fingers, settings), memoised per hand and
    surface for the last :data:`SHARED_MEMO` (fingers, settings) (a new one for an
    unhashable surface)."""
    per_hand = _SHARED.setdefault(hand, weakref.WeakKeyDictionary())
    try:
        per_surface = per_hand.setdefault(surface, {})
    except TypeError:  # an unhashable surface: no memo
        return _Shared(hand, surface, fingers, settings)
    key = (fingers, settings)
    hit = per_surface.pop(key, None)  # popped and put back: the most recent last
    if hit is None:
        hit = _Shared(hand, surface, fingers, settings)
        if len(per_surface) >= SHARED_MEMO:
            per_surface.pop(next(iter(per_surface)))
    per_surface[key] = hit
    return hit


class HandClearance:
    """The constraints of a hand on an object for the site-making ``fingers`` whose sites
    have outward normals ``normals`` (n, 3) (module docstring).

    Box shapes (the palm) are checked exactly against a sample of the object's surface
    (:func:`object_sample`): ``g = d_box(o) - margin`` at the :data:`BOX_ROWS` deepest
    samples o, ``dg/dq = -grad d_box(o)^T J_box(o)`` (J_box the Jacobian of the box's point
    at o), and against the other digits' spheres (``d_box(c_k) - r_k - margin``).

    Args:
        hand: the hand.
        surface: the object (a :class:`dexqp.geometry.surface.Surface`).
        fingers: the fingers that carry sites (their distal links get ``-pad_allowance``).
        normals: (n, 3) outward object normals at their sites (pad rows), or None
            (no pad rows).
        settings: :class:`ClearanceSettings`.
    """

    def __init__(
        self,
        hand: Hand,
        surface,
        fingers: Sequence[str],
        normals: np.ndarray | None = None,
        settings: ClearanceSettings | None = None,
    ):
        self.hand = hand
        # the solid the links must stay out of: a mesh planned on its fingertip offset
        # surface (dexqp.geometry.offset) is checked against the faceted mesh itself
        self.surface = getattr(surface, "base", surface)
        self.fingers = tuple(fingers)
        self.settings = settings or ClearanceSettings()
        self.normals = None if normals is None else np.asarray(normals, float).reshape(-1, 3)
        if self.normals is not None and self.normals.shape[0] != len(self.fingers):
            raise InputError("normals", f"({len(self.fingers)}, 3) normals", self.normals.shape)
        shared = _shared(hand, self.surface, self.fingers, self.settings)
        self._shared = shared
        self.cover, self.boxes, self.samples = shared.cover, shared.boxes, shared.samples
        self.link_id, self.cos_cone = shared.link_id, shared.cos_cone
        self.sphere_margin, self.beyond = shared.sphere_margin, shared.beyond
        self.pairs, self.box_pairs = shared.pairs, shared.box_pairs
        self._memo: list = []  # (q, parts) of the last MEMO_SIZE configurations

    @staticmethod
    def _apart(da, ea, db, eb):
        """Whether shapes (digit, depth) a and b are checked against each other: two
        digits, or the palm and a digit's link at depth >= PALM_EXCLUDED_LINKS."""
        da, ea, db, eb = (np.asarray(v) for v in (da, ea, db, eb))
        other = (da != db) & (da >= 0) & (db >= 0)
        palm = ((da < 0) & (eb >= PALM_EXCLUDED_LINKS)) | ((db < 0) & (ea >= PALM_EXCLUDED_LINKS))
        return other | palm

    # -- values ----------------------------------------------------------------------
    def pad_values(self, normals: np.ndarray, axes: np.ndarray) -> np.ndarray:
        """``g_pad = L (-n . a - cos theta_max)`` [m] of outward normals n and pad normals a
        (both (..., 3)): the pad rows' values (:meth:`_parts`), for any batch."""
        cos = -np.einsum("...x,...x->...", np.asarray(normals, float), np.asarray(axes, float))
        return PAD_LENGTH * (cos - self.cos_cone)

    def sphere_values(self, centres: np.ndarray, index: np.ndarray) -> np.ndarray:
        """``g_k = d(c_k) - r_k - m_k`` [m] of spheres ``index`` (k,) of the cover with
        centres (k, 3) [m] (any configurations: one signed-distance query for them all);
        +inf where the centre is farther out than :attr:`beyond` (:meth:`_parts`)."""
        index = np.asarray(index, dtype=int)
        d, _ = signed_distance(self.surface, centres, self.beyond[index])
        return d - self.cover.radius[index] - self.sphere_margin[index]

    def pad_cosines(self, q) -> np.ndarray:
        """(n,) ``-n_i . a_f`` per site-making finger (1: the pad faces the object)."""
        A, _ = pad_normals(self.hand, q, self.fingers)
        return -np.einsum("nx,nx->n", self.normals, A)

    def _box_frame(self, box: HandBox):
        M = self.hand.data.oMi[box.joint]
        R = np.array(M.rotation) @ box.rotation
        t = np.array(M.rotation) @ box.translation + np.array(M.translation)
        return R, t

    def _parts(self, q) -> tuple[list[_Part], np.ndarray, np.ndarray]:
        """Every constraint's values at q (memoised for the last :data:`MEMO_SIZE`
        configurations: the inverse kinematics evaluates a trial q and, when it rejects
        it, asks for the rows at the previous q again), the sphere centres
        and their clearances ``d - r`` (+inf for a sphere whose centre is farther out than
        :attr:`beyond`, whose value is then above ``activation``: :func:`signed_distance`)."""
        q = np.asarray(q, dtype=float)
        for i, (q_memo, hit) in enumerate(self._memo):
            if np.array_equal(q_memo, q):
                self.hand._forward(q, jacobians=True)  # the parts' Jacobians read hand.data
                self._memo.insert(0, self._memo.pop(i))
                return hit
        st, cover, hand = self.settings, self.cover, self.hand
        C, _ = sphere_kinematics(hand, cover, q, jacobians=False)
        # a sphere farther out than radius + margin + activation has g > activation: no
        # row, no penalty, no violation; its distance is not needed (+inf)
        d, grad = signed_distance(self.surface, C, self.beyond)
        clear = d - cover.radius
        joints = {}  # joint -> (J_v, J_w, origin) at q (filled on first use)
        jac_c = np.empty((cover.count, 3, hand.nv))  # the centres' Jacobians, on first use
        _, group_of = cover.joint_index  # each sphere's joint group
        known = np.zeros(len(cover.groups), dtype=bool)  # the groups filled in jac_c

        def centre_jac(k):
            k = np.asarray(k, dtype=np.int64)
            miss = np.zeros(known.size, dtype=bool)
            miss[group_of[k]] = True
            miss &= ~known
            for g in np.flatnonzero(miss):
                j, rows, _ = cover.groups[g]
                jac_c[rows] = _point_jacobians(hand, j, C[rows], joints)
            known[miss] = True
            return jac_c[k]

        shared = self._shared
        parts = [
            _Part(
                "object",
                clear - self.sphere_margin,
                lambda k: np.einsum("kx,kxv->kv", grad[k], centre_jac(k)),
                self.link_id,
            )
        ]
        if self.normals is not None:
            A, Jw = pad_normals(hand, q, self.fingers)
            axes = np.cross(self.normals, A)
            parts.append(
                _Part(
                    "pad",
                    self.pad_values(self.normals, A),
                    lambda k: PAD_LENGTH * np.einsum("kx,kxv->kv", axes[k], Jw[k]),
                )
            )
        a, b = self.pairs
        if a.size:
            v = np.take(C, a, axis=0) - np.take(C, b, axis=0)  # C[a] - C[b]
            dist = np.sqrt(np.add.reduce(v * v, axis=1))  # np.linalg.norm(v, axis=1)'s sum
            u = v / np.maximum(dist, 1e-12)[:, None]
            ra, rb = shared.pair_radii
            parts.append(
                _Part(
                    "self",
                    dist - ra - rb - st.margin,
                    lambda k: np.einsum("kx,kxv->kv", u[k], centre_jac(a[k]) - centre_jac(b[k])),
                    shared.pair_groups,
                )
            )
        for n_box, (box, others) in enumerate(zip(self.boxes, self.box_pairs, strict=True)):
            R, t = self._box_frame(box)
            d_deep, deep, pts, gw = shared.box_samples(n_box, R, t)

            def box_jac(k, box=box, pts=pts, gw=gw):
                J = _point_jacobians(hand, box.joint, pts[k], joints)
                return -np.einsum("kx,kxv->kv", gw[k], J)

            parts.append(_Part("object", d_deep - st.margin, box_jac, ids=deep))
            if others.size:
                ds, gs = box_signed_distance(box.half, (C[others] - t) @ R)
                gsw = gs @ R.T

                def pair_jac(k, box=box, others=others, gsw=gsw):
                    Jb = _point_jacobians(hand, box.joint, C[others[k]], joints)
                    return np.einsum("kx,kxv->kv", gsw[k], centre_jac(others[k]) - Jb)

                parts.append(
                    _Part(
                        "self",
                        ds - shared.box_pair_radii[n_box] - st.margin,
                        pair_jac,
                        shared.box_pair_groups[n_box],
                    )
                )
        hand._forward(q, jacobians=True)
        out = (parts, C, clear)
        self._memo = [(q.copy(), out)] + self._memo[: MEMO_SIZE - 1]
        return out

    def violation(self, q) -> float:
        """Largest ``max(0, -g)`` [m] over every constraint at q (0: valid)."""
        parts, _, _ = self._parts(q)
        return max([float(np.max(-p.values, initial=0.0)) for p in parts] + [0.0])

    def penalty(self, q) -> float:
        """``sum min(g, 0)^2`` [m^2] over every constraint at q: the IK merit's part."""
        parts, _, _ = self._parts(q)
        return float(sum(np.sum(np.minimum(p.values, 0.0) ** 2) for p in parts))

    def rows(self, q) -> ClearanceRows:
        """The linearised rows at q of the constraints whose value is below
        ``activation``."""
        act = self.settings.activation
        parts, _, _ = self._parts(q)
        self.hand._forward(np.asarray(q, dtype=float), jacobians=True)
        values, jac, kinds, index, part = [], [], [], [], []
        for n_part, p in enumerate(parts):
            on = np.flatnonzero(p.values < act)
            if on.size and p.groups is not None:
                order = on[np.lexsort((p.values[on], p.groups[on]))]
                g = p.groups[order]
                first = np.concatenate(([True], g[1:] != g[:-1]))
                on = np.sort(order[first])
            if not on.size:
                continue
            values.append(p.values[on])
            jac.append(p.jac(on))
            kinds += [p.kind] * on.size
            index.append(on if p.ids is None else p.ids[on])
            part.append(np.full(on.size, n_part))
        if not values:
            empty = np.zeros(0, int)
            return ClearanceRows(np.zeros(0), np.zeros((0, self.hand.nv)), (), empty, empty)
        return ClearanceRows(
            np.concatenate(values),
            np.concatenate(jac),
            tuple(kinds),
            np.concatenate(index),
            np.concatenate(part),
        )

    def values(self, q) -> list[tuple[str, np.ndarray]]:
        """``(kind, g)`` of every part at q (a box part's g over the whole object sample,
        indexed as :attr:`ClearanceRows.index`; a sphere's g is +inf where it is known to
        be above ``activation``, :meth:`_parts`)."""
        parts, _, _ = self._parts(q)
        out = []
        box_parts = iter(self.boxes)
        for p in parts:
            if p.ids is None:
                out.append((p.kind, p.values))
                continue
            box = next(box_parts)
            R, t = self._box_frame(box)
            out.append(
                (
                    p.kind,
                    box_signed_distance(box.half, (self.samples - t) @ R, gradient=False)[0]
                    - self.settings.margin,
                )
            )
        return out

    def pad_axes(self, q) -> np.ndarray:
        """(n, 3) the pad normals ``a_f`` at q, object frame."""
        return pad_normals(self.hand, q, self.fingers)[0]

    def report(self, q) -> dict:
        """Per site-making finger: ``pad_angle_deg`` (angle between the pad normal and the
        inward normal, None without normals) and ``clearance_m`` (the smallest
        ``d(c_k) - r_k`` over the finger's spheres, the pad link included); and
        ``palm_clearance_m`` (the boxes' smallest distance to the object sample, negative
        inside) and ``self_clearance_m`` (smallest distance between two digits, or palm
        and digit; None without such pairs)."""
        parts, C, _ = self._parts(q)
        cover, st = self.cover, self.settings
        clear = signed_distance(self.surface, C)[0] - cover.radius  # every sphere, exact
        angles = None
        if self.normals is not None:
            angles = np.degrees(np.arccos(np.clip(self.pad_cosines(q), -1.0, 1.0)))
        fingers = {}
        for i, f in enumerate(self.fingers):
            mask = cover.digit == self.hand.finger_names.index(f)
            fingers[f] = {
                "pad_angle_deg": None if angles is None else float(angles[i]),
                "clearance_m": float(np.min(clear[mask])) if mask.any() else None,
            }
        palm = [float(np.min(p.values)) + st.margin for p in parts[1:] if p.kind == "object"]
        sphere_palm = cover.digit < 0
        if sphere_palm.any():
            palm.append(float(np.min(clear[sphere_palm])))
        selfs = [
            float(np.min(p.values)) + st.margin for p in parts if p.kind == "self" and p.values.size
        ]
        return {
            "pad_cone_deg": st.pad_cone,
            "fingers": fingers,
            "palm_clearance_m": min(palm) if palm else None,
            "self_clearance_m": min(selfs) if selfs else None,
        }


@dataclass(frozen=True)
class Seating:
    """Outcome of :func:`seat_hand`.

    Attributes:
        q: (7 + m,) the configuration.
        sites: the sites (SurfacePoints) the fingertips are on (the free ones moved).
        residuals: (n,) [m] ``|p_f - x_f|`` per finger.
        violation: [m] the largest constraint violation left.
        iterations: QPs solved.
        converged: residuals and violation within the tolerance.
    """

    q: np.ndarray
    sites: tuple
    residuals: np.ndarray
    violation: float
    iterations: int
    converged: bool


#: [m] trust box of a site's tangent move in one :func:`seat_hand` QP.
SEAT_SITE_STEP = 5e-3
#: weight of ``|ds|^2`` [m^2] relative to the fingertip errors: keeps the sites' moves
#: unique where neither the fingertip nor a constraint asks for one.
SEAT_SITE_DAMPING = 1e-4


def seat_hand(
    hand: Hand,
    q0: np.ndarray,
    sites: Sequence,
    surface,
    fingers: Sequence[str],
    free: Sequence[bool] | None = None,
    settings: ClearanceSettings | None = None,
    solver: str = DEFAULT_IK_SOLVER,
    tolerance: float = 1e-5,
    max_iterations: int = 300,
    palm: str = "free",
    damping: float = 1e-6,
    max_step: float = 0.3,
    max_palm_step: float = 0.05,
) -> Seating:
    """Put the fingertips on the surface in a valid configuration, the free sites sliding
    along it: the start of a plan with a hand.

    Gauss-Newton over the hand's step dq and each free site's tangent move ds [m] (the
    site's retraction ``Surface.move``, derivative ``Dp``, normal derivative ``Dn``)::

        minimise   sum_f |c_f - x_f + J_f dq - Dp_f ds_f|^2 + lambda |dq|^2
                   + eps |ds|^2 + w_c |s|^2
        subject to g + G dq + s >= 0 (object and self rows), s >= 0
                   L (c'_f - a_f . Dn_f ds_f + (n_f x a_f)^T J_w dq - cos theta) + s >= 0
                   the joint limits, ``|dq| <= (max_palm_step, max_step)``,
                   ``|ds| <= SEAT_SITE_STEP``

    (c_f the pad centre and J_f its Jacobian, x_f = p_f + rho_f n_f its target,
    Dp_f = dp/ds + rho_f dn/ds: :meth:`dexqp.hand.model.Hand.pad_centres`, the fingertip
    and its site where rho_f = 0; :class:`HandClearance` for g, G and the pad rows,
    c'_f = -n_f . a_f in them; eps =
    :data:`SEAT_SITE_DAMPING`, w_c :data:`dexqp.hand.ik.CONSTRAINT_WEIGHT`). A step is
    accepted when the merit ``sum_f |c_f - x_f|^2 + w_c sum min(g, 0)^2`` falls, else the
    trust region shrinks by 4; it stops when the fingertips are on their sites within
    ``tolerance`` [m] and the constraints hold within it.
    """
    from dexqp.hand.ik import CONSTRAINT_WEIGHT, _solve

    pts = list(sites)
    n = len(pts)
    movable = np.ones(n, bool) if free is None else np.asarray(free, dtype=bool)
    mv = np.flatnonzero(movable)
    rows = [hand.finger_names.index(f) for f in fingers]
    rho = hand.pad_radii[rows]
    q = np.array(q0, dtype=float)
    q[7:] = np.clip(q[7:], hand.lower, hand.upper)
    cols = np.arange(hand.nv) if palm == "free" else np.arange(6, hand.nv)
    k = cols.size
    step_box = np.full(hand.nv, max_step)
    step_box[:3] = max_palm_step

    def evaluate(qc, pc):
        cons = HandClearance(hand, surface, fingers, np.array([p.normal for p in pc]), settings)
        e = hand.pad_centres(qc)[rows] - hand.pad_targets(
            [p.position for p in pc], [p.normal for p in pc], fingers
        )
        return cons, e, float(np.sum(e * e)) + CONSTRAINT_WEIGHT * cons.penalty(qc)

    cons, e, cost = evaluate(q, pts)
    viol = cons.violation(q)
    radius, it = 1.0, 0
    while it < max_iterations and (
        np.max(np.linalg.norm(e, axis=1)) > tolerance or viol > tolerance
    ):
        it += 1
        kin = hand.kinematics(q)
        nz = k + 2 * mv.size
        A = np.zeros((3 * n, nz))
        for i in range(n):
            A[3 * i : 3 * i + 3, :k] = kin.centre_jacobians[rows[i]][:, cols]
        for c, i in enumerate(mv):
            dp = pts[i].dp + rho[i] * pts[i].dn  # the centre target p + rho n moves so
            A[3 * i : 3 * i + 3, k + 2 * c : k + 2 * c + 2] = -dp
        reg = np.r_[np.full(k, damping), np.full(2 * mv.size, SEAT_SITE_DAMPING)]
        cr = cons.rows(q)
        r = cr.values.size
        Gz = np.zeros((r, nz))
        Gz[:, :k] = cr.jacobian[:, cols]
        axes = cons.pad_axes(q)
        for row in np.flatnonzero(np.array(cr.kinds) == "pad"):
            i = int(cr.index[row])
            if movable[i]:
                c = int(np.flatnonzero(mv == i)[0])
                Gz[row, k + 2 * c : k + 2 * c + 2] = -PAD_LENGTH * (axes[i] @ pts[i].dn)
        P = np.zeros((nz + r, nz + r))
        P[:nz, :nz] = A.T @ A + np.diag(reg)
        P[nz:, nz:] = CONSTRAINT_WEIGHT * np.eye(r)
        c_vec = np.concatenate([A.T @ e.reshape(-1), np.zeros(r)])
        lo, hi = hand.tangent_bounds(q)
        lb = np.r_[
            np.maximum(lo, -radius * step_box)[cols],
            np.full(2 * mv.size, -radius * SEAT_SITE_STEP),
            np.zeros(r),
        ]
        ub = np.r_[
            np.minimum(hi, radius * step_box)[cols],
            np.full(2 * mv.size, radius * SEAT_SITE_STEP),
            np.full(r, np.inf),
        ]
        G = np.hstack([-Gz, -np.eye(r)]) if r else None
        h = cr.values if r else None
        x = _solve(P, c_vec, lb, ub, solver, None, G, h)
        x = np.clip(x, lb, ub)
        dq = np.zeros(hand.nv)
        dq[cols] = x[:k]
        q_new = hand.integrate(q, dq)
        q_new[7:] = np.clip(q_new[7:], hand.lower, hand.upper)
        pts_new = list(pts)
        for c, i in enumerate(mv):
            ds = x[k + 2 * c : k + 2 * c + 2]
            if np.any(ds != 0.0):
                pts_new[i] = surface.move(pts[i], ds)
        cons_new, e_new, cost_new = evaluate(q_new, pts_new)
        if cost_new < cost:
            progress = cost - cost_new
            q, pts, cons, e, cost = q_new, pts_new, cons_new, e_new, cost_new
            viol = cons.violation(q)
            radius = min(1.0, 2.0 * radius)
            if progress <= 1e-14 * max(cost, 1e-12):
                break
        else:
            radius *= 0.25
            if radius < 1e-6:
                break
    res = np.linalg.norm(e, axis=1)
    return Seating(
        q=q,
        sites=tuple(pts),
        residuals=res,
        violation=float(viol),
        iterations=it,
        converged=bool(np.all(res <= tolerance) and viol <= tolerance),
    )
