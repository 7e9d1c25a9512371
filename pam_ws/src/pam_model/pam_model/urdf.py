"""
The rig as a URDF, and the frame transforms of its joints, from one parameter set.

Frames (z up; the upper arm hangs vertically, as in ``params.ArmParams``):

- ``base_link``: the rig's fixed frame, at the top of the upper arm.
- ``upper_arm``: fixed to ``base_link``; the bone runs from its origin down -z to the elbow.
- ``forearm``: joint ``elbow`` (revolute about +y), at the elbow. Its bone runs along its
  own +z, so the joint position is the elbow angle theta of ``kinematics.ArmGeometry``:
  0 folds the forearm up onto the upper arm, pi/2 holds it horizontal (pointing +x),
  pi lets it hang straight down. That is what ``/joint_states`` carries for ``elbow``.
- ``payload``: the forearm's tip, ``arm.forearm_length`` from the elbow.
- ``muscle_origin`` on the upper arm ``geometry.b`` above the elbow and
  ``muscle_insertion`` on the forearm ``geometry.a`` from it, as ``rig_default.yaml``
  names them (the cosine law is symmetric in a and b: only the drawing depends on which
  is which). Their distance is ``ArmGeometry.length_for_angle(theta)``.

The upper arm is drawn from the elbow to the muscle's origin (``geometry.b`` long) unless
a length is given. Radii and colours are drawing only; every length, the forearm's mass,
centre of mass and inertia come from the parameter set.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from pam_model.params import RigParams

ELBOW_JOINT = "elbow"
UPPER_ARM_RADIUS = 0.012  # m, drawing only
FOREARM_RADIUS = 0.010  # m
ANCHOR_RADIUS = 0.008  # m
PAYLOAD_RADIUS = 0.018  # m


@dataclass(frozen=True)
class Joint:
    """A URDF joint: ``child`` at ``xyz`` (m) in ``parent``; a revolute one turns on ``axis``."""

    name: str
    kind: str  # "fixed" or "revolute"
    parent: str
    child: str
    xyz: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0)


@dataclass(frozen=True)
class Transform:
    """``child`` in ``parent``: translation (m) and rotation quaternion (x, y, z, w)."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


def upper_arm_length(p: RigParams, length: float | None = None) -> float:
    """Return the drawn upper arm, m: ``length`` if given, else elbow to the muscle's origin."""
    value = p.geometry.b if length is None else float(length)
    if not (math.isfinite(value) and value >= p.geometry.b):
        raise ValueError(
            f"upper arm length must be >= geometry.b = {p.geometry.b} m (the muscle's "
            f"origin is on it), got {length!r}"
        )
    return value


def joints(p: RigParams, prefix: str = "", upper_length: float | None = None) -> list[Joint]:
    """List the rig's joints, parents first; frame names carry ``prefix`` (e.g. ``"left/"``)."""
    upper = upper_arm_length(p, upper_length)

    def f(name):
        return prefix + name
    return [
        Joint("base_to_upper_arm", "fixed", f("base_link"), f("upper_arm"), (0.0, 0.0, 0.0)),
        Joint(ELBOW_JOINT, "revolute", f("upper_arm"), f("forearm"), (0.0, 0.0, -upper)),
        Joint(
            "payload_joint", "fixed", f("forearm"), f("payload"), (0.0, 0.0, p.arm.forearm_length)
        ),
        Joint(
            "muscle_origin_joint",
            "fixed",
            f("upper_arm"),
            f("muscle_origin"),
            (0.0, 0.0, -upper + p.geometry.b),
        ),
        Joint(
            "muscle_insertion_joint",
            "fixed",
            f("forearm"),
            f("muscle_insertion"),
            (0.0, 0.0, p.geometry.a),
        ),
    ]


def axis_angle_quaternion(axis, angle: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``angle`` rad about the unit vector ``axis``."""
    s = math.sin(0.5 * angle)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle))


def joint_transforms(joint_list: list[Joint], positions: dict[str, float]) -> list[Transform]:
    """Every joint's transform; a revolute one turned by ``positions[name]`` rad (0 if absent)."""
    out = []
    for j in joint_list:
        angle = positions.get(j.name, 0.0) if j.kind == "revolute" else 0.0
        out.append(Transform(j.parent, j.child, j.xyz, axis_angle_quaternion(j.axis, angle)))
    return out


def muscle_anchors(p: RigParams, elbow_angle: float, upper_length: float | None = None):
    """
    Locate the muscle's origin and insertion in the ``upper_arm`` frame at ``elbow_angle`` rad, m.

    Returns
    -------
    (origin, insertion) : tuple of (x, y, z) tuples
        Their distance is ``p.geometry.length_for_angle(elbow_angle)``.

    """
    upper = upper_arm_length(p, upper_length)
    a, b = p.geometry.a, p.geometry.b
    origin = (0.0, 0.0, -upper + b)
    insertion = (a * math.sin(elbow_angle), 0.0, -upper + a * math.cos(elbow_angle))
    return origin, insertion


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def _cylinder_link(robot, name: str, length: float, radius: float, material: str, up: bool):
    link = ET.SubElement(robot, "link", name=name)
    visual = ET.SubElement(link, "visual")
    ET.SubElement(visual, "origin", xyz=_fmt(0, 0, length / 2 if up else -length / 2), rpy="0 0 0")
    geometry = ET.SubElement(visual, "geometry")
    ET.SubElement(geometry, "cylinder", radius=_fmt(radius), length=_fmt(length))
    ET.SubElement(visual, "material", name=material)
    return link


def _sphere_link(robot, name: str, radius: float, material: str):
    link = ET.SubElement(robot, "link", name=name)
    visual = ET.SubElement(link, "visual")
    geometry = ET.SubElement(visual, "geometry")
    ET.SubElement(geometry, "sphere", radius=_fmt(radius))
    ET.SubElement(visual, "material", name=material)
    return link


def robot_description(
    p: RigParams, name: str = "pam_rig", prefix: str = "", upper_length: float | None = None
) -> str:
    """Return the URDF (XML text) of the rig for set ``p``; frame names carry ``prefix``."""
    upper = upper_arm_length(p, upper_length)
    robot = ET.Element("robot", name=name)
    for material, rgba in (
        ("bone", "0.78 0.78 0.74 1"),
        ("anchor", "0.2 0.2 0.2 1"),
        ("payload", "0.85 0.55 0.1 1"),
    ):
        ET.SubElement(ET.SubElement(robot, "material", name=material), "color", rgba=rgba)
    ET.SubElement(robot, "link", name=prefix + "base_link")
    _cylinder_link(robot, prefix + "upper_arm", upper, UPPER_ARM_RADIUS, "bone", up=False)
    # the cylinder hangs from the origin; the elbow is at its lower end
    forearm = _cylinder_link(
        robot, prefix + "forearm", p.arm.forearm_length, FOREARM_RADIUS, "bone", up=True
    )
    inertial = ET.SubElement(forearm, "inertial")
    ET.SubElement(inertial, "origin", xyz=_fmt(0, 0, p.arm.com_distance), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_fmt(p.arm.forearm_mass))
    # about the centre of mass (parallel axis), about x and y: the bar swings about y
    i_com = max(p.arm.forearm_inertia - p.arm.forearm_mass * p.arm.com_distance**2, 0.0)
    ET.SubElement(
        inertial, "inertia", ixx=_fmt(i_com), ixy="0", ixz="0", iyy=_fmt(i_com), iyz="0", izz="0"
    )
    _sphere_link(robot, prefix + "payload", PAYLOAD_RADIUS, "payload")
    _sphere_link(robot, prefix + "muscle_origin", ANCHOR_RADIUS, "anchor")
    _sphere_link(robot, prefix + "muscle_insertion", ANCHOR_RADIUS, "anchor")
    for j in joints(p, prefix, upper):
        joint = ET.SubElement(robot, "joint", name=j.name, type=j.kind)
        ET.SubElement(joint, "parent", link=j.parent)
        ET.SubElement(joint, "child", link=j.child)
        ET.SubElement(joint, "origin", xyz=_fmt(*j.xyz), rpy="0 0 0")
        if j.kind == "revolute":
            ET.SubElement(joint, "axis", xyz=_fmt(*j.axis))
            # the cosine law's whole range; the muscle's stroke covers part of it
            ET.SubElement(
                joint, "limit", lower="0", upper=_fmt(math.pi), effort="1000", velocity="100"
            )
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
