"""
The Foxglove layout shipped with the bridge (``foxglove/pam_rig_layout.json``).

Foxglove's layout file (the form "Import layout" reads and "Export layout" writes, which
Lichtblick reads too): ``configById`` (one config per panel, keyed ``Type!id``) and a
``layout`` mosaic tree. Panels: the arm in 3D (URDF from ``/robot_description``, the
bridge's transforms and muscle), reference vs contraction, setpoint with feedforward and
feedback, pressure, diagnostics, a Publish panel holding a ready trajectory for
``/tracker/joint_trajectory`` and the Parameters panel.

``python -m pam_bringup.layout > pam_ws/src/pam_bringup/foxglove/pam_rig_layout.json``
writes the file; a unit test checks the committed file is this output.
"""

from __future__ import annotations

import json

TRAJECTORY_TOPIC = "/tracker/joint_trajectory"
TRAJECTORY_TYPE = "trajectory_msgs/msg/JointTrajectory"
# the ready motion: to 2.5 cm of contraction in 2 s, back to 1 cm by 4 s (joint muscle, m);
# stamp zero = start on receipt (interfaces.md, "Commanding motions")
READY_POINTS = ((0.025, 2), (0.010, 4))


def ready_trajectory() -> dict:
    """Return the Publish panel's message, as the ROS 2 message's fields."""
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
        "joint_names": ["muscle"],
        "points": [
            {
                "positions": [position],
                "velocities": [],
                "accelerations": [],
                "effort": [],
                "time_from_start": {"sec": seconds, "nanosec": 0},
            }
            for position, seconds in READY_POINTS
        ],
    }


def _series(path: str, label: str, color: str) -> dict:
    return {
        "value": path,
        "enabled": True,
        "timestampMethod": "receiveTime",
        "label": label,
        "color": color,
    }


def _plot(title: str, series: list[dict], y_label: str) -> dict:
    return {
        "title": title,
        "paths": series,
        "showLegend": True,
        "legendDisplay": "floating",
        "xAxisVal": "timestamp",
        "followingViewWidth": 10,
        "yAxisLabel": y_label,
        "isSynced": True,
    }


def layout(bridge_node: str = "/bridge", frame_prefix: str = "") -> dict:
    """Return the layout for the bridge node ``bridge_node`` (its transforms, muscle channels)."""
    base = frame_prefix + "base_link"
    three_d = {
        "followTf": base,
        "followMode": "follow-pose",
        "cameraState": {
            "perspective": True,
            "distance": 1.1,
            "phi": 75,
            "thetaOffset": 90,
            "target": [0, 0, 0],
            "targetOffset": [0.1, 0, -0.3],
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.01,
            "far": 100,
        },
        "scene": {"transforms": {"showLabel": True, "labelSize": 0.02, "axisSize": 0.05}},
        "transforms": {},
        "layers": {
            "pam-grid": {
                "layerId": "foxglove.Grid",
                "instanceId": "pam-grid",
                "label": "Grid",
                "visible": True,
                "frameId": base,
                "size": 2,
                "divisions": 20,
                "lineWidth": 1,
                "color": "#248eff",
                "position": [0, 0, -0.7],
                "rotation": [0, 0, 0],
                "order": 1,
            },
            "pam-urdf": {
                "layerId": "foxglove.Urdf",
                "instanceId": "pam-urdf",
                "label": "PAM rig",
                "visible": True,
                "sourceType": "topic",
                "topic": "/robot_description",
                "framePrefix": frame_prefix,
                "controlMode": "transforms",
                "displayMode": "auto",
                "fallbackColor": "#c8c8be",
                "order": 2,
            },
        },
        "topics": {
            f"{bridge_node}/muscle": {"visible": True},
            f"{bridge_node}/transforms": {"visible": True},
        },
        "publish": {
            "type": "point",
            "poseTopic": "/move_base_simple/goal",
            "pointTopic": "/clicked_point",
            "poseEstimateTopic": "/initialpose",
        },
        "imageMode": {},
    }
    config = {
        "3D!arm": three_d,
        "Plot!tracking": _plot(
            "Reference vs contraction",
            [
                _series("/tracker/reference.data", "reference", "#4e98e2"),
                _series("/muscle/contraction.data", "contraction", "#f5774d"),
            ],
            "m",
        ),
        "Plot!setpoint": _plot(
            "Setpoint = feedforward + feedback",
            [
                _series("/muscle/pressure_setpoint.fluid_pressure", "setpoint", "#f7df71"),
                _series("/tracker/feedforward.fluid_pressure", "feedforward", "#5cd6a9"),
                _series("/tracker/feedback.fluid_pressure", "feedback", "#dc5b8a"),
            ],
            "Pa",
        ),
        "Plot!pressure": _plot(
            "Muscle pressure",
            [
                _series("/muscle/pressure.fluid_pressure", "pressure (sim)", "#f5774d"),
                _series("/muscle/pressure_setpoint.fluid_pressure", "setpoint", "#f7df71"),
            ],
            "Pa",
        ),
        "DiagnosticSummary!rig": {
            "topicToRender": "/diagnostics",
            "minLevel": 0,
            "pinnedIds": [],
            "hardwareIdFilter": "",
            "sortByLevel": True,
        },
        "DiagnosticStatusPanel!rig": {
            "topicToRender": "/diagnostics",
            "selectedHardwareId": "pam_rig",
            "selectedName": "tracker: control",
        },
        "Publish!trajectory": {
            "topicName": TRAJECTORY_TOPIC,
            "datatype": TRAJECTORY_TYPE,
            "buttonText": "Send trajectory",
            "buttonTooltip": "muscle to 2.5 cm in 2 s, then 1 cm at 4 s",
            "buttonColor": "#00a871",
            "advancedView": True,
            "value": json.dumps(ready_trajectory(), indent=2),
        },
        "Parameters!nodes": {"title": "Parameters"},
    }
    mosaic = {
        "direction": "row",
        "first": {
            "direction": "column",
            "first": "3D!arm",
            "second": {
                "direction": "row",
                "first": "Publish!trajectory",
                "second": "Parameters!nodes",
                "splitPercentage": 50,
            },
            "splitPercentage": 65,
        },
        "second": {
            "direction": "column",
            "first": "Plot!tracking",
            "second": {
                "direction": "column",
                "first": "Plot!setpoint",
                "second": {
                    "direction": "column",
                    "first": "Plot!pressure",
                    "second": {
                        "direction": "row",
                        "first": "DiagnosticSummary!rig",
                        "second": "DiagnosticStatusPanel!rig",
                    },
                    "splitPercentage": 50,
                },
                "splitPercentage": 33,
            },
            "splitPercentage": 25,
        },
        "splitPercentage": 50,
    }
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": mosaic,
    }


def layout_text() -> str:
    return json.dumps(layout(), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_text(), end="")
