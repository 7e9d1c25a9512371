"""
The parameters of the ``sim`` and ``virtual_pic`` nodes, one declaration each (no rclpy).

``SimSettings`` and ``VirtualPicSettings`` are the one source of every default,
unit, range, description and read-only/live flag of their nodes (and of the
plain ``python -m pam_core.sim.virtual_pic`` program's defaults). ``max_pressure``
defaults to the rating of the parameter set (``params_file``): the node computes
it at start (``pam_core.settings.rating_defaults``). Live settings act between two
physics ticks (sim) or two frames (virtual_pic).
"""
from __future__ import annotations

from dataclasses import dataclass

from pam_core.driver.codec import PROTOCOLS
from pam_core.driver.config import MAX_RATE_CUTOFF, MIN_RATE_CUTOFF, DriverSettings
from pam_core.settings import FROM_SET, SettingError, load_params_file, setting
from pam_model.params import DEFAULT_SET

DEFAULT_LINK = "/tmp/pam_virtual_pic"
MAX_PAYLOAD = 20.0         # kg: four times the thesis's heaviest load (5 kg)
MAX_SENSOR_NOISE = 0.1     # V: 2.5 mm of contraction, 100 x a Hall sensor's mV noise
MAX_FAULT_DURATION = 60.0  # s: a stall or unplug longer than a minute is a dead rig
_SET = load_params_file(DEFAULT_SET)


def _rate(default: float, description: str):
    return setting(default, description, unit="Hz", low=0.0, low_open=True)


PARAMS_FILE = ("pam_model parameter set, a name or a YAML path: the plant, valve chain, Hall "
               "sensor and arm geometry.")
PAYLOAD = "Mass at the forearm tip; a change acts from the next physics step."


def _payload():
    return setting(0.0, PAYLOAD, unit="kg", low=0.0, high=MAX_PAYLOAD, live=True)


def _sensor_noise():
    return setting(0.0, SENSOR_NOISE, unit="V", low=0.0, high=MAX_SENSOR_NOISE, live=True)


def _fault_duration(description: str):
    return setting(1.0, description, unit="s", low=0.0, high=MAX_FAULT_DURATION, live=True)


SENSOR_NOISE = "Standard deviation of the Hall voltage noise; a change acts from the next sample."
SEED = "Seed of the sensor noise and of the fault draws; -1: unseeded."


@dataclass(frozen=True)
class SimSettings:
    """Parameters of the ``sim`` node."""

    params_file: str = setting(DEFAULT_SET, PARAMS_FILE)
    physics_rate: float = _rate(1000.0, "Fixed integration rate: the plant is stepped every "
                                "1 / physics_rate s on absolute deadlines.")
    sensor_rate: float = _rate(500.0, "Rate of muscle/contraction, joint_states and "
                               "sim/joint_states (at most physics_rate).")
    state_rate: float = _rate(100.0, "Rate of muscle/pressure and valve/current_command (at "
                              "most physics_rate).")
    publish_clock: bool = setting(False, "Publish simulated time on /clock.")
    clock_rate: float = _rate(500.0, "Rate of /clock when publish_clock (at most physics_rate).")
    payload: float = _payload()
    sensor_noise: float = _sensor_noise()
    seed: int = setting(-1, "Seed of the sensor noise; -1: unseeded.", low=-1)
    initial_pressure: float = setting(0.0, "The plant starts at rest at the pressure of this "
                                      "setpoint's tap (at most max_pressure).", unit="Pa",
                                      low=0.0)
    max_pressure: float = setting(float(_SET.valve.max_pressure), "Safety limit: setpoints "
                                  "above it are clamped to its tap. At most the set's rating "
                                  "(its valve.max_pressure).", unit="Pa", low=0.0,
                                  default_note=FROM_SET)
    rate_filter_cutoff: float = setting(DriverSettings.rate_filter_cutoff, "Low-pass cut-off "
                                        "of the measured rates, as the driver's; a change acts "
                                        "from the next sample; at most sensor_rate / 2.",
                                        unit="Hz", low=MIN_RATE_CUTOFF, high=MAX_RATE_CUTOFF,
                                        live=True)

    def __post_init__(self):
        """Check that every stream is at most the physics rate."""
        streams = ("sensor_rate", "state_rate") + (("clock_rate",) if self.publish_clock else ())
        for name in streams:
            rate = getattr(self, name)
            if rate > self.physics_rate:
                raise SettingError(f"{name} {rate:g} Hz is above physics_rate "
                                   f"{self.physics_rate:g} Hz")
        if self.rate_filter_cutoff > self.sensor_rate / 2.0:   # above it filters nothing
            raise SettingError("rate_filter_cutoff must be at most sensor_rate / 2, "
                               f"{self.sensor_rate / 2.0:g} Hz; got "
                               f"{self.rate_filter_cutoff:g} Hz")


@dataclass(frozen=True)
class VirtualPicSettings:
    """Parameters of the ``virtual_pic`` node (and the plain program's defaults)."""

    link: str = setting(DEFAULT_LINK, "Symlink to the pty's slave, the path the driver opens as "
                        "its port (give each test its own); a regular file there is never "
                        "replaced.")
    baud: float = setting(9600.0, "Line rate that paces the frames: 170 / baud + loop_delay s "
                          "apart.", unit="bit/s", low=0.0, low_open=True)
    protocol: str = setting("v2", "v2: tap and frame counter in each frame, T###/V commands "
                            "applied; v1 (seed firmware): constant trailer, commands ignored.",
                            choices=PROTOCOLS)
    loop_delay: float = setting(-1.0, "Firmware delay after each frame; negative: the "
                                "protocol's (0.05 s v1, Appendix E's Delay_ms(50); 0 s v2).",
                                unit="s")
    physics_rate: float = _rate(1000.0, "Integration rate of the plant between frames.")
    state_rate: float = _rate(100.0, "Rate of the ground truth: sim/joint_states and "
                              "muscle/pressure.")
    params_file: str = setting(DEFAULT_SET, PARAMS_FILE)
    payload: float = _payload()
    sensor_noise: float = _sensor_noise()
    seed: int = setting(-1, SEED, low=-1)
    initial_tap: int = setting(0, "Tap applied at start; the plant starts at rest there.",
                               low=0, high=255)
    corrupt_probability: float = setting(0.0, "Per byte: replaced by a different byte; a "
                                         "change acts from the next frame.", low=0.0, high=1.0,
                                         live=True)
    drop_probability: float = setting(0.0, "Per frame: not sent (the v2 counter still "
                                      "advances: a gap); a change acts from the next frame.",
                                      low=0.0, high=1.0, live=True)
    stall_duration: float = _fault_duration("Length of a stall triggered at run time "
                                            "(~/stall, SIGUSR1).")
    unplug_duration: float = _fault_duration("Length of an unplug triggered at run time "
                                             "(~/unplug, SIGUSR2).")
