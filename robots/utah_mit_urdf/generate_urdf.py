"""Write ``utah_mit_hand.urdf`` from the parameter table below.

The URDF is generated so that every inertia is computed from the same mass and
shape that the collision geometry uses (solid cylinders and a solid box), and so
that README.md, this table and the file cannot drift apart: the test suite
regenerates the text and compares it with the committed file byte for byte.

Run ``python robots/utah_mit_urdf/generate_urdf.py`` after changing a value, then
copy the result to ``dexqp/data/hands/utah_mit_hand.urdf`` (a test checks that the
two copies are identical).

Every number is explained, with its source or as an approximation, in README.md.
"""

from __future__ import annotations

import math
from pathlib import Path

# ---------------------------------------------------------------- parameters
# Lengths [m], angles [rad], masses [kg], torques [N m], speeds [rad/s].

DENSITY = 1350.0  # [kg/m^3] effective density (approximation, README "Masses")

PALM_SIZE = (0.100, 0.090, 0.030)  # [m] box along palm x, y, z (approximation)

LINK_RADIUS = 0.010  # [m] radius of every phalanx cylinder (approximation)
KNUCKLE_LENGTH = 0.010  # [m] abduction axis to first flexion axis (approximation)
PHALANX_LENGTHS = (0.050, 0.035, 0.030)  # [m] proximal, medial, distal (approximation)
# The pad is the sphere (radius LINK_RADIUS) that closes the distal phalanx, centred on
# its axis at its distal end. The tip frame sits on that sphere's surface in the
# direction PAD_AXIS from the palmar side (+z) towards the tip (+x): the pad normal
# a = (sin PAD_AXIS, 0, cos PAD_AXIS). A contact direction within 45 deg of a stays in
# the sphere's distal hemisphere (d . x >= 0), where the rest of the link lies behind the
# tangent plane, so a rolling contact there touches the real collision surface
# (README "Frame conventions").
PAD_AXIS = math.radians(45.0)  # [rad] pad normal from palmar +z towards distal +x

# (lower, upper) [rad], effort [N m], velocity [rad/s] per joint of a digit
# (abduction, flexion 1, flexion 2, flexion 3): approximations, see README.
JOINT_LIMITS = ((-0.35, 0.35), (-0.26, 1.57), (0.0, 1.75), (0.0, 1.57))
JOINT_EFFORTS = (0.8, 1.2, 0.8, 0.4)
JOINT_VELOCITIES = (10.0, 10.0, 10.0, 10.0)

FINGER_SPACING = 0.030  # [m] between adjacent finger abduction axes (approximation)

# Digit base placements in the palm frame: (name, xyz [m], rpy [rad]).
# The fingers sit on the palm's distal edge; the thumb on its palmar face,
# near the wrist, pointing out of the palm and tilted towards the fingers.
THUMB_TILT = math.radians(40.0)  # angle between the thumb's axis and the palm normal
DIGITS = (
    ("index", (0.050, -FINGER_SPACING, 0.0), (0.0, 0.0, 0.0)),
    ("middle", (0.050, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ("ring", (0.050, FINGER_SPACING, 0.0), (0.0, 0.0, 0.0)),
    # rpy = (pi, -(90 deg - tilt), 0): the digit's x axis (extension) is
    # (sin tilt, 0, cos tilt) in the palm frame, its z axis (flexion side)
    # (cos tilt, 0, -sin tilt), i.e. towards the fingers, and its y axis -y.
    ("thumb", (-0.035, -0.015, PALM_SIZE[2] / 2), (math.pi, -(math.pi / 2 - THUMB_TILT), 0.0)),
)

SEGMENTS = ("base", "proximal", "medial", "distal")
JOINTS = ("abduction", "flex1", "flex2", "flex3")


# ---------------------------------------------------------------- helpers


def pad_normal() -> tuple[float, float, float]:
    """The pad normal ``a = (sin PAD_AXIS, 0, cos PAD_AXIS)`` in the distal link's frame."""
    return (math.sin(PAD_AXIS), 0.0, math.cos(PAD_AXIS))


def tip_offset() -> tuple[float, float, float]:
    """The tip frame in the distal link's frame [m]: ``c + r a``.

    ``c = (L_distal, 0, 0)`` is the end sphere's centre (the pad centre), ``r`` its
    radius (LINK_RADIUS, the hand description's pad_radius) and ``a`` :func:`pad_normal`.
    The tip frame keeps the distal link's axes.
    """
    a = pad_normal()
    return (PHALANX_LENGTHS[2] + LINK_RADIUS * a[0], 0.0, LINK_RADIUS * a[2])


def _f(x: float) -> str:
    """A float printed with enough digits to round-trip, without noise."""
    text = f"{x:.9g}"
    return "0" if text in ("0", "-0") else text


def _v(values) -> str:
    return " ".join(_f(v) for v in values)


def cylinder_inertia_x(mass: float, radius: float, length: float):
    """Solid cylinder along x about its centre: (ixx, iyy, izz) [kg m^2].

    ``ixx = m r^2 / 2``, ``iyy = izz = m (3 r^2 + L^2) / 12``.
    """
    transverse = mass * (3 * radius**2 + length**2) / 12
    return (mass * radius**2 / 2, transverse, transverse)


def box_inertia(mass: float, size):
    """Solid box about its centre: ``ixx = m (b^2 + c^2) / 12`` etc. [kg m^2]."""
    a, b, c = size
    return (mass * (b * b + c * c) / 12, mass * (a * a + c * c) / 12, mass * (a * a + b * b) / 12)


def _inertial(mass: float, xyz, inertia) -> list[str]:
    ixx, iyy, izz = inertia
    return [
        "    <inertial>",
        f'      <origin xyz="{_v(xyz)}" rpy="0 0 0"/>',
        f'      <mass value="{_f(mass)}"/>',
        f'      <inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(izz)}"/>',
        "    </inertial>",
    ]


def _shape(kind: str, xyz, rpy, geometry: str, material: str | None) -> list[str]:
    lines = [f"    <{kind}>", f'      <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>']
    lines += ["      <geometry>", f"        {geometry}", "      </geometry>"]
    if material is not None:
        lines.append(f'      <material name="{material}"/>')
    lines.append(f"    </{kind}>")
    return lines


def _cylinder_link(name: str, length: float, tip_sphere: bool) -> list[str]:
    r = LINK_RADIUS
    mass = DENSITY * math.pi * r * r * length
    centre = (length / 2, 0.0, 0.0)
    along_x = (0.0, math.pi / 2, 0.0)  # URDF cylinders lie along z; turn them onto x
    cyl = f'<cylinder radius="{_f(r)}" length="{_f(length)}"/>'
    lines = [f'  <link name="{name}">']
    lines += _inertial(mass, centre, cylinder_inertia_x(mass, r, length))
    lines += _shape("visual", centre, along_x, cyl, "finger_grey")
    lines += _shape("collision", centre, along_x, cyl, None)
    if tip_sphere:
        # a rounded end: a sphere at the distal end of the last phalanx
        sph = f'<sphere radius="{_f(r)}"/>'
        lines += _shape("visual", (length, 0.0, 0.0), (0.0, 0.0, 0.0), sph, "pad_black")
        lines += _shape("collision", (length, 0.0, 0.0), (0.0, 0.0, 0.0), sph, None)
    lines.append("  </link>")
    return lines


def _joint(name, kind, parent, child, xyz, rpy, axis=None, index=None) -> list[str]:
    lines = [f'  <joint name="{name}" type="{kind}">']
    lines += [f'    <parent link="{parent}"/>', f'    <child link="{child}"/>']
    lines.append(f'    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>')
    if axis is not None:
        lo, hi = JOINT_LIMITS[index]
        lines.append(f'    <axis xyz="{_v(axis)}"/>')
        lines.append(
            f'    <limit lower="{_f(lo)}" upper="{_f(hi)}" '
            f'effort="{_f(JOINT_EFFORTS[index])}" velocity="{_f(JOINT_VELOCITIES[index])}"/>'
        )
    lines.append("  </joint>")
    return lines


def urdf_text() -> str:
    """The whole URDF as a string (deterministic)."""
    out = [
        '<?xml version="1.0"?>',
        "<!-- Utah/MIT dextrous hand: a kinematic model authored for dexqp.",
        "     Generated by robots/utah_mit_urdf/generate_urdf.py; do not edit by hand.",
        "     Dimensions, limits and masses are approximations: see README.md.",
        "     Palm frame: x from wrist to fingers, z out of the palmar face,",
        "     y = z cross x. Positive flexion closes a digit towards its palmar side. -->",
        '<robot name="utah_mit_hand">',
        '  <material name="palm_blue"><color rgba="0.25 0.35 0.6 1"/></material>',
        '  <material name="finger_grey"><color rgba="0.7 0.7 0.72 1"/></material>',
        '  <material name="pad_black"><color rgba="0.1 0.1 0.1 1"/></material>',
        '  <link name="palm">',
    ]
    palm_mass = DENSITY * PALM_SIZE[0] * PALM_SIZE[1] * PALM_SIZE[2]
    out += _inertial(palm_mass, (0.0, 0.0, 0.0), box_inertia(palm_mass, PALM_SIZE))
    box = f'<box size="{_v(PALM_SIZE)}"/>'
    out += _shape("visual", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), box, "palm_blue")
    out += _shape("collision", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), box, None)
    out.append("  </link>")

    abduction_axis = (0.0, 0.0, 1.0)  # digit z: the palm normal for the fingers
    flexion_axis = (0.0, -1.0, 0.0)  # rotation about -y turns x towards +z
    lengths = (KNUCKLE_LENGTH,) + PHALANX_LENGTHS
    for digit, xyz, rpy in DIGITS:
        parent = "palm"
        origin = xyz
        rot = rpy
        for k, (segment, joint) in enumerate(zip(SEGMENTS, JOINTS, strict=True)):
            link = f"{digit}_{segment}"
            axis = abduction_axis if k == 0 else flexion_axis
            out += _joint(f"{digit}_{joint}", "revolute", parent, link, origin, rot, axis, k)
            out += _cylinder_link(link, lengths[k], tip_sphere=(k == 3))
            parent = link
            origin = (lengths[k], 0.0, 0.0)
            rot = (0.0, 0.0, 0.0)
        out += _joint(
            f"{digit}_tip_joint", "fixed", parent, f"{digit}_tip", tip_offset(), (0.0, 0.0, 0.0)
        )
        out.append(f'  <link name="{digit}_tip"/>')
    out.append("</robot>")
    return "\n".join(out) + "\n"


def main() -> None:
    path = Path(__file__).with_name("utah_mit_hand.urdf")
    path.write_text(urdf_text())
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
