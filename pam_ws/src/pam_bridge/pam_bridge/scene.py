"""
What the 3D panel draws: the arm's frame transforms and the muscle, as Foxglove messages.

Both are Foxglove's own schemas (``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``)
in protobuf encoding, from Foxglove's ``foxglove-schemas-protobuf`` package; the
advertised schema is the FileDescriptorSet of the message's file and its imports, as
the ws-protocol and MCAP specs ask for protobuf channels. Pure: no rclpy.
"""

from __future__ import annotations

import math

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2

from pam_bridge.protocol import Channel

ENCODING = "protobuf"
MUSCLE_ENTITY = "muscle"
MUSCLE_THICKNESS = 0.018  # m, drawn
RELAXED_RGB = (0.35, 0.55, 0.95)  # 0 Pa: blue
INFLATED_RGB = (0.95, 0.2, 0.1)  # max_pressure: red
UNKNOWN_RGB = (0.6, 0.6, 0.6)  # no pressure seen yet: grey


def descriptor_set(message_class) -> bytes:
    """Return the FileDescriptorSet (serialised) of the message's .proto and its imports."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor) -> None:
        if file_descriptor.name in seen:
            return
        seen.add(file_descriptor.name)
        for dependency in file_descriptor.dependencies:
            add(dependency)
        file_descriptor.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()


def channel_for(channel_id: int, topic: str, message_class) -> Channel:
    return Channel(
        channel_id,
        topic,
        ENCODING,
        message_class.DESCRIPTOR.full_name,
        descriptor_set(message_class),
        ENCODING,
    )


def frame_transforms(transforms, stamp_ns: int) -> bytes:
    """``foxglove.FrameTransforms`` of ``pam_model.urdf.Transform`` items, stamped ``stamp_ns``."""
    msg = FrameTransforms()
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    for t in transforms:
        ft = msg.transforms.add()
        ft.timestamp.seconds, ft.timestamp.nanos = sec, nsec
        ft.parent_frame_id, ft.child_frame_id = t.parent, t.child
        ft.translation.x, ft.translation.y, ft.translation.z = t.translation
        ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w = t.rotation
    return msg.SerializeToString()


def pressure_colour(
    pressure: float | None, max_pressure: float
) -> tuple[float, float, float, float]:
    """RGBA of the muscle: blue at 0 Pa to red at ``max_pressure``; grey when unknown."""
    if pressure is None or not math.isfinite(pressure):
        return (*UNKNOWN_RGB, 1.0)
    s = min(max(pressure / max_pressure, 0.0), 1.0)
    return (*(lo + s * (hi - lo) for lo, hi in zip(RELAXED_RGB, INFLATED_RGB)), 1.0)


def muscle_scene(
    origin,
    insertion,
    pressure: float | None,
    max_pressure: float,
    frame_id: str,
    stamp_ns: int,
    source: str = "",
) -> bytes:
    """
    Return a serialised ``foxglove.SceneUpdate`` drawing the muscle.

    The muscle is a line from ``origin`` to ``insertion`` (m, in ``frame_id``) coloured by
    ``pressure`` (Pa), with its pressure in bar as a label.
    """
    msg = SceneUpdate()
    entity = msg.entities.add()
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    entity.timestamp.seconds, entity.timestamp.nanos = sec, nsec
    entity.frame_id = frame_id
    entity.id = MUSCLE_ENTITY
    entity.frame_locked = True
    line = entity.lines.add()
    line.type = line.LINE_STRIP
    line.thickness = MUSCLE_THICKNESS
    line.scale_invariant = False
    line.pose.orientation.w = 1.0
    for point in (origin, insertion):
        p = line.points.add()
        p.x, p.y, p.z = point
    line.color.r, line.color.g, line.color.b, line.color.a = pressure_colour(
        pressure, max_pressure
    )
    text = entity.texts.add()
    text.pose.position.x = 0.5 * (origin[0] + insertion[0]) + 0.03
    text.pose.position.z = 0.5 * (origin[2] + insertion[2])
    text.pose.orientation.w = 1.0
    text.billboard = True
    text.font_size = 14.0
    text.scale_invariant = True
    text.color.r = text.color.g = text.color.b = text.color.a = 1.0
    label = "pressure unknown" if pressure is None else f"{pressure / 1e5:.2f} bar"
    text.text = f"{label} ({source})" if source and pressure is not None else label
    meta = entity.metadata.add()
    meta.key, meta.value = "pressure_pa", "" if pressure is None else f"{pressure:.1f}"
    return msg.SerializeToString()
