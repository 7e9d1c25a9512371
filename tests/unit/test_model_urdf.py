"""pam_model.urdf: the rig's URDF and joint transforms agree with the model's geometry."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from pam_model import urdf
from pam_model.params import load_params


def rotate(q, v):
    """Rotate vector v by unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def pose_of(frame: str, transforms, root: str) -> tuple[np.ndarray, tuple]:
    """Position of ``frame``'s origin in ``root``, composing the transforms (child in parent)."""
    by_child = {t.child: t for t in transforms}
    chain = []
    while frame != root:
        t = by_child[frame]
        chain.append(t)
        frame = t.parent
    position = np.zeros(3)
    for t in chain:  # from the frame up: p_parent = R p_child + t
        position = rotate(t.rotation, position) + np.asarray(t.translation)
    return position


@pytest.mark.parametrize("set_name", ["rig_default", "thesis"])
def test_urdf_parses_with_the_rigs_links_joints_and_numbers(set_name):
    p = load_params(set_name)
    root = ET.fromstring(urdf.robot_description(p))
    assert root.tag == "robot"
    links = {link.get("name") for link in root.iter("link")}
    assert links == {
        "base_link",
        "upper_arm",
        "forearm",
        "payload",
        "muscle_origin",
        "muscle_insertion",
    }
    joints = {j.get("name"): j for j in root.iter("joint")}
    elbow = joints["elbow"]
    assert elbow.get("type") == "revolute"
    assert (
        elbow.find("parent").get("link") == "upper_arm"
        and elbow.find("child").get("link") == "forearm"
    )
    assert [float(v) for v in elbow.find("axis").get("xyz").split()] == [0.0, 1.0, 0.0]
    assert float(elbow.find("limit").get("upper")) == pytest.approx(math.pi)
    # every other joint is fixed, and every link but the root is some joint's child
    assert all(j.get("type") == "fixed" for name, j in joints.items() if name != "elbow")
    assert {j.find("child").get("link") for j in joints.values()} == links - {"base_link"}
    payload = joints["payload_joint"].find("origin").get("xyz").split()
    assert float(payload[2]) == pytest.approx(p.arm.forearm_length)
    forearm = next(link for link in root.iter("link") if link.get("name") == "forearm")
    assert float(forearm.find("inertial/mass").get("value")) == pytest.approx(p.arm.forearm_mass)
    i_com = float(forearm.find("inertial/inertia").get("iyy"))
    # parallel axis back to the elbow gives the model's inertia
    assert i_com + p.arm.forearm_mass * p.arm.com_distance**2 == pytest.approx(
        p.arm.forearm_inertia
    )


@pytest.mark.parametrize("angle", [0.3, math.radians(38), math.pi / 2, math.radians(100), 3.0])
def test_muscle_anchors_are_the_cosine_law_length_apart(angle):
    p = load_params()
    origin, insertion = urdf.muscle_anchors(p, angle)
    assert math.dist(origin, insertion) == pytest.approx(
        p.geometry.length_for_angle(angle), rel=1e-12
    )
    # and the same points come out of the joint transforms, as the 3D panel composes them
    transforms = urdf.joint_transforms(urdf.joints(p), {"elbow": angle})
    o = pose_of("muscle_origin", transforms, "upper_arm")
    q = pose_of("muscle_insertion", transforms, "upper_arm")
    assert np.allclose(o, origin) and np.allclose(q, insertion)


def test_elbow_angle_is_the_joint_position_pi_hangs_down_half_pi_is_horizontal():
    p = load_params()
    joints = urdf.joints(p)
    elbow = pose_of("forearm", urdf.joint_transforms(joints, {}), "base_link")
    hanging = (
        pose_of("payload", urdf.joint_transforms(joints, {"elbow": math.pi}), "base_link") - elbow
    )
    level = (
        pose_of("payload", urdf.joint_transforms(joints, {"elbow": math.pi / 2}), "base_link")
        - elbow
    )
    assert np.allclose(hanging, [0, 0, -p.arm.forearm_length])
    assert np.allclose(level, [p.arm.forearm_length, 0, 0])


def test_frame_prefix_and_upper_arm_length():
    p = load_params()
    root = ET.fromstring(urdf.robot_description(p, prefix="left/", upper_length=0.4))
    assert "left/forearm" in {link.get("name") for link in root.iter("link")}
    elbow = next(j for j in root.iter("joint") if j.get("name") == "elbow")
    assert float(elbow.find("origin").get("xyz").split()[2]) == pytest.approx(-0.4)
    with pytest.raises(ValueError, match="geometry.b"):
        urdf.robot_description(p, upper_length=p.geometry.b / 2)
