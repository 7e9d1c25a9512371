"""The sim's CPU savings keep its messages and physics: pre-serialised messages, the cached RK4 substeps."""
import math

import pytest

from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64

from pam_model.dynamics import ArmModel, rk4_step
from pam_model.params import load_params
from pam_model.plant import Plant
from pam_ros import messages
from pam_ros.serialized import (SerializedTemplate, _stamped_fluid_pressure, clock_template, float64_template,
                                 fluid_pressure_template, joint_state_template)

STAMPS = [(0, 0), (1_797_106_258, 145_685_735), (2_147_483_647, 999_999_999)]
VALUES = [(0.0, 0.0, 0.0, 0.0), (0.0123, 1.57, -0.04, 2.5), (-1e-300, 3.14159, 1e300, -0.0)]


@pytest.mark.parametrize("sec,nanosec", STAMPS)
@pytest.mark.parametrize("contraction,angle,rate,elbow_rate", VALUES)
def test_joint_state_bytes_decode_to_the_messages_builder(sec, nanosec, contraction, angle, rate, elbow_rate):
    template = joint_state_template()
    decoded = deserialize_message(template.fill(sec, nanosec, contraction, angle, rate, elbow_rate), JointState)
    assert decoded == messages.joint_state(Time(sec=sec, nanosec=nanosec), contraction, rate, angle, elbow_rate)
    assert list(decoded.name) == messages.JOINT_NAMES


def test_a_fill_leaves_nothing_of_the_previous_one():
    template = joint_state_template()
    template.fill(5, 6, 1.0, 2.0, 3.0, 4.0)
    decoded = deserialize_message(template.fill(7, 8, -1.0, -2.0, -3.0, -4.0), JointState)
    assert decoded == messages.joint_state(Time(sec=7, nanosec=8), -1.0, -3.0, -2.0, -4.0)


@pytest.mark.parametrize("sec,nanosec", STAMPS)
def test_fluid_pressure_and_clock_bytes_decode_to_their_builders(sec, nanosec):
    pressure = fluid_pressure_template()
    decoded = deserialize_message(pressure.fill(sec, nanosec, 3.5e5), FluidPressure)
    assert decoded == messages.fluid_pressure(3.5e5, Time(sec=sec, nanosec=nanosec))
    assert decoded.header.frame_id == "muscle"
    clock = clock_template()
    assert deserialize_message(clock.fill(sec, nanosec), Clock) == Clock(clock=Time(sec=sec, nanosec=nanosec))


@pytest.mark.parametrize("value", [0.0, -0.0, 1.0e-3, 0.0125, -7.5, 1e308, math.inf])
def test_float64_bytes_decode_to_the_value(value):
    template = float64_template()
    assert deserialize_message(template.fill(value), Float64).data == value


def test_a_layout_that_depends_on_the_values_is_refused():
    # the frame_id's length follows the value: patching numbers cannot reproduce it
    def build(sec, nanosec, pressure):
        msg = messages.fluid_pressure(pressure, Time(sec=sec, nanosec=nanosec))
        msg.header.frame_id = "x" * (sec % 7)
        return msg
    with pytest.raises(ValueError):
        SerializedTemplate(FluidPressure, build, "iId")


def test_values_out_of_serialisation_order_are_refused():
    with pytest.raises(ValueError, match="order"):
        SerializedTemplate(FluidPressure, lambda pressure, sec, nanosec: _stamped_fluid_pressure(sec, nanosec, pressure),
                           "diI")


def test_plant_substeps_follow_a_changed_dt():
    p = load_params()
    plant = Plant(p, initial_pressure=1.0e5, max_substep=1.0e-3)
    model = ArmModel(p)
    theta, omega, pressure = plant.elbow_angle, plant.elbow_rate, plant.pressure
    for dt, command, substeps in ((1.0e-3, 3.0e5, 1), (2.5e-3, 4.0e5, 3), (1.0e-3, 2.0e5, 1), (0.4e-3, 5.0e5, 1)):
        plant.step(dt, command)
        for _ in range(substeps):
            theta, omega, pressure = rk4_step(model, theta, omega, pressure, command, command, dt / substeps)
        assert (plant.elbow_angle, plant.elbow_rate, plant.pressure) == (theta, omega, pressure)
    with pytest.raises(ValueError):
        plant.step(float("nan"), 1.0e5)
    with pytest.raises(ValueError):
        plant.step(-1.0e-3, 1.0e5)
