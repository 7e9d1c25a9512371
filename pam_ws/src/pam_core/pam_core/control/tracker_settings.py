"""
The tracker's settings: one declaration per parameter of the ``tracker`` node.

``TrackerSettings`` is flat, one field per ROS parameter, and is the only
place a default is written: the node declares it (``pam_ros.parameters``),
``build_tracker``, the bench and the tests build from it. The design objects
of the control laws (``StateFeedbackDesign``, ``PidGains``, ``IlcConfig``) are
derived from it beside the designer (``pam_core.control.design``:
``state_design``, ``pid_gains``, ``ilc_config``, ``feedforward_lead``); this
file imports no control law.

Read-only (set at start): the model (``params_file``, ``model_scale``), the
safety limits (``max_pressure``, ``watchdog_timeout``) and the rig's timing
(``sensor_rate``, ``rate_tolerance``, ``latency``, ``command_rate``). Everything else is tuning
and live: a running tracker applies a valid set between two samples and
blends it in (see ``pam_core.control.supervisor``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from pam_core.settings import FROM_SET, SettingError, load_params_file, setting, specs

from .feedforward import FEEDFORWARD_MODES
from .references import MAX_DURATION as MAX_TIME   # periods, lead-ins, blends too
from .references import PROFILE_KINDS

REFERENCE_KINDS = ("hold",) + PROFILE_KINDS
FEEDBACK_MODES = ("state", "pid", "none")
FEASIBILITY_POLICIES = ("clip", "refuse", "warn")
INFEASIBLE_POLICIES = ("reject", "slow_down")
# Physical bounds of the live settings (each says why where it is used).
MAX_CONTRACTION = 0.1      # m: half the 0.2 m muscle, beyond what any PAM contracts
MIN_PERIOD = 0.05          # s: 25 samples at 500 Hz; the valve's ~3 Hz lag ends far above
MIN_BLEND = 0.01           # s: a few samples; shorter is a jump, not a blend
MIN_POLE = 0.5             # rad/s: a 2 s time constant; slower leaves the loop open in effect
MIN_MEASUREMENT_STD = 1.0e-6   # m: a micron, far below the ADC's 0.12 mm step
MAX_MEASUREMENT_STD = 0.01     # m: a fifth of the stroke; more is no measurement
MAX_DISTURBANCE_RATE = 1.0e8   # Pa/s^0.5: 100 x the default; the valve slews 2e6 Pa/s
MAX_PID_KP = 1.0e9         # Pa/m: 6 bar for 0.6 mm, five ADC steps
MAX_PID_KI = 1.0e11        # Pa/(m s): kp over 10 ms
MAX_PID_KD = 1.0e7         # Pa s/m: kp times 10 ms
MAX_TOLERANCE = 0.05       # m: the muscle's stroke
DEFAULT_LATENCY = 1.0e-3   # s: DDS and the sim's physics tick, when no link says otherwise
ILC_BINS = 100             # phase bins of the learned input (ilc.IlcConfig.bins)
RATING = float(load_params_file("").valve.max_pressure)   # Pa: the default set's rating


def parse_poles(text: str) -> tuple:
    """
    Parse ``'-35+35j, -35-35j, -25'`` into complex poles, rad/s.

    Parameters
    ----------
    text : str
        Comma-separated numbers, complex ones as ``a+bj``.

    Returns
    -------
    tuple of complex

    Raises
    ------
    SettingError
        If a part is not a number or a pole is not finite.

    """
    try:
        poles = tuple(complex(part.replace(" ", "")) for part in text.split(",") if part.strip())
    except (ValueError, OverflowError):
        raise SettingError("poles must be comma-separated numbers such as "
                           f"'-35+35j, -35-35j, -25', got {text!r}") from None
    if not poles or not all(math.isfinite(p.real) and math.isfinite(p.imag) for p in poles):
        raise SettingError(f"poles must be finite numbers, got {text!r}")
    return poles


def check_poles(poles: tuple, sensor_rate: float) -> tuple:
    """
    Return ``poles`` if a sampled design at ``sensor_rate`` can place them, else raise.

    Parameters
    ----------
    poles : tuple of complex
        Continuous-time closed-loop poles, rad/s.
    sensor_rate : float
        Sample rate the design assumes, Hz.

    Raises
    ------
    SettingError
        For an unstable pole, one slower than ``MIN_POLE`` or one beyond the Nyquist
        frequency (``pi * sensor_rate``).

    """
    fastest = math.pi * sensor_rate
    for pole in poles:
        if pole.real >= 0.0:
            raise SettingError(f"poles must be stable (real part < 0), got {pole:g}")
        if not MIN_POLE <= abs(pole) <= fastest:
            raise SettingError(f"poles must be of magnitude {MIN_POLE:g} to {fastest:g} rad/s "
                               f"(pi * sensor_rate {sensor_rate:g} Hz), got {pole:g}")
    return poles


@dataclass(frozen=True)
class TrackerSettings:
    """Every parameter of the tracker, SI units (see the module docstring)."""

    reference: str = setting(
        "hold", "Desired contraction: hold (hold the position found, follow trajectories on "
        "tracker/joint_trajectory), or a periodic sine, triangle, step, smooth_steps, or a csv "
        "profile.", choices=REFERENCE_KINDS, live=True)
    period: float = setting(1.0, "Period of the periodic references.", unit="s",
                            low=MIN_PERIOD, high=MAX_TIME, live=True)
    amplitude: float = setting(0.01, "Half the peak-to-peak excursion of the periodic references.",
                               unit="m", low=0.0, high=MAX_CONTRACTION, live=True)
    offset: float = setting(0.02, "Mid contraction of the periodic references; also the point the "
                            "feedback is linearised at for hold and trajectories.", unit="m",
                            low=-MAX_CONTRACTION, high=MAX_CONTRACTION, live=True)
    csv_file: str = setting("", "File of (time s, contraction m) rows for reference csv; repeats "
                            "if it ends where it starts.", live=True)
    lead_in: float = setting(1.0, "Soft (re)start: at the start and after a sample gap the "
                             "reference is blended in from the measured contraction over this "
                             "time (at least blend_time's floor, 0.01 s); 0 starts on it "
                             "directly.", unit="s", low=0.0, high=MAX_TIME,
                             live=True)
    blend_time: float = setting(1.0, "A live change of the reference, feedforward, feedback or "
                                "learning blends in from what runs over this time.", unit="s",
                                low=MIN_BLEND, high=MAX_TIME, live=True)
    feasibility: str = setting("clip", "A periodic reference the rig cannot follow: clip (clamp "
                               "it into the stroke at start, warn for the rest), refuse, or warn. "
                               "A live set beyond the stroke is refused unless warn.",
                               choices=FEASIBILITY_POLICIES, live=True)
    feedforward: str = setting("nonlinear", "Feedforward: nonlinear (model inversion), thesis "
                               "(the thesis's inversion-based control; periodic references only) "
                               "or none.", choices=FEEDFORWARD_MODES, live=True)
    feedback: str = setting("state", "Feedback: state (observer-based state feedback with "
                            "integral action), pid (the baseline) or none.",
                            choices=FEEDBACK_MODES, live=True)
    feedback_method: str = setting("place", "State feedback design: place (pole placement) or "
                                   "lqr.", choices=("place", "lqr"), live=True)
    poles: str = setting("-35+35j, -35-35j, -25", "Closed-loop poles of place, one per model "
                         "state (theta, omega, pressure); each stable (real part < 0), of "
                         f"magnitude {MIN_POLE:g} rad/s to pi * sensor_rate (beyond, the "
                         "sampled pole aliases).", unit="rad/s", live=True)
    measurement_std: float = setting(0.3e-3, "Contraction noise the observer assumes (larger: "
                                     "slower, robust to late sample stamps).", unit="m",
                                     low=MIN_MEASUREMENT_STD, high=MAX_MEASUREMENT_STD,
                                     live=True)
    disturbance_rate: float = setting(1.0e6, "Expected drift of the input disturbance while "
                                      "the innovations say the model is wrong (larger: faster "
                                      "integral action); 2 % of it while they are white; "
                                      "with ilc a fixed 20 % of it.",
                                      unit="Pa/s^0.5", low=0.0, high=MAX_DISTURBANCE_RATE,
                                      live=True)
    pid_kp: float = setting(6.325e6, "PID proportional gain (tuned by "
                            "pam_core.control.tuning).", unit="Pa/m", low=0.0, high=MAX_PID_KP,
                            live=True)
    pid_ki: float = setting(3.162e8, "PID integral gain.", unit="Pa/(m s)", low=0.0,
                            high=MAX_PID_KI, live=True)
    pid_kd: float = setting(1.0e5, "PID derivative gain.", unit="Pa s/m", low=0.0,
                            high=MAX_PID_KD, live=True)
    ilc: bool = setting(False, "Iterative learning: periodic references learn from period to "
                        "period, a repeated trajectory from its previous executions.", live=True)
    ilc_gain: float = setting(0.5, "Learning gain of the ILC update.", low=0.0, high=1.0,
                              low_open=True, high_open=True, live=True)
    ilc_harmonics: int = setting(8, "Harmonics the ILC learns per period (its Q filter); a "
                                 "trajectory keeps the same highest frequency.", low=1,
                                 high=ILC_BINS // 2 - 1, live=True)
    dither: bool = setting(True, "Publish tap-exact setpoints with noise shaping.", live=True)
    unbias_sensor: bool = setting(True, "Add back the ADC's mean flooring error to the measured "
                                  "contraction.", live=True)
    infeasible: str = setting("reject", "A trajectory the muscle cannot make: reject it, or "
                              "slow_down (stretch its time until it can).",
                              choices=INFEASIBLE_POLICIES, live=True)
    goal_tolerance: float = setting(0.5e-3, "A trajectory succeeds when the error is within this "
                                    "of its last point within goal_time of its end.", unit="m",
                                    low=0.0, low_open=True, high=MAX_TOLERANCE, live=True)
    goal_time: float = setting(0.5, "Time after a trajectory's end to come within "
                               "goal_tolerance.", unit="s", low=0.0, high=MAX_TIME,
                               live=True)
    path_tolerance: float = setting(0.0, "A trajectory whose error exceeds this while it runs is "
                                    "aborted to a hold of the current position; 0: off.",
                                    unit="m", low=0.0, high=MAX_TOLERANCE, live=True)
    params_file: str = setting("", "pam_model parameter set (a name such as rig_default, or a "
                               "YAML path): the model the feedforward inverts and the feedback "
                               "is designed on.", default_note="the default rig set")
    model_scale: float = setting(1.0, "Scale of the controller's model forces "
                                 "(pam_model.params.scaled), for mismatch studies.", low=0.0,
                                 low_open=True)
    max_pressure: float = setting(RATING, "Setpoints are clamped to [0, max_pressure]; never "
                                  "above the model set's rating (its valve.max_pressure).",
                                  unit="Pa", low=0.0, low_open=True, default_note=FROM_SET)
    watchdog_timeout: float = setting(0.2, "No sample for this long: stop integrating and hold "
                                      "the safe setpoint (0 Pa) until samples return.", unit="s",
                                      low=0.0, low_open=True)
    sensor_rate: float = setting(500.0, "Sample rate the designs assume at start; the rate "
                                 "received is measured from the first samples and the designs "
                                 "redone once if it differs by more than rate_tolerance.",
                                 unit="Hz", low=0.0, low_open=True)
    rate_tolerance: float = setting(0.1, "Relative difference between the measured and the "
                                    "designed sample rate that makes the tracker redesign.",
                                    low=0.0, high=1.0, low_open=True)
    latency: float = setting(-1.0, "Sample-to-setpoint-effect time the feedforward leads by; "
                             "negative: the link's (driver/link) when a driver publishes it, "
                             "else 1 ms (the sim).", unit="s", high=1.0, high_open=True,
                             default_note="automatic")
    command_rate: float = setting(0.0, "Setpoints per second: each sample's answer and, between "
                                  "samples, commands from the plan and the observer's prediction "
                                  "(the most whole commands per sample period this rate allows, "
                                  "at least one). 0: 90 % of what the link carries beside its "
                                  "frames (driver/link), at most 500/s; one per sample without a "
                                  "link (the sim).",
                                  unit="Hz", low=0.0, default_note="automatic")

    def __post_init__(self):
        for spec in specs(self):    # direct construction is checked like build()
            object.__setattr__(self, spec.name, spec.check(getattr(self, spec.name)))
        check_poles(parse_poles(self.poles), self.sensor_rate)
        if 0.0 < self.lead_in < MIN_BLEND:   # a lead-in is a blend: as short as one, or none
            raise SettingError(f"lead_in must be 0 (start on the reference) or at least "
                               f"{MIN_BLEND:g} s, got {self.lead_in!r}")

    @property
    def explicit_command_rate(self) -> float | None:
        """Return the configured command rate, Hz, or None when it is automatic."""
        return self.command_rate if self.command_rate > 0.0 else None

    @property
    def explicit_latency(self) -> float | None:
        """Return the configured latency, s, or None when it is automatic."""
        return self.latency if self.latency >= 0.0 else None
