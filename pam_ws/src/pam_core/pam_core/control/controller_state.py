"""
The tracker's controller state for one answered sample, as ``tracker/controller_state`` carries it.

Like joint_trajectory_controller's ``controller_state``, one message per
answered sample, stamped with the sample's stamp, holds everything a reader
needs to pair the reference with the contraction *of the same sample* (the
unstamped ``tracker/reference`` cannot be paired right). The contract's layout
(``docs/interfaces.md``, "Controller state") is a ``sensor_msgs/JointState``
whose ``name`` entries are roles, in this order:

- ``reference``, ``measured``, ``estimated``, ``error``: ``position`` m of
  contraction and ``velocity`` m/s; ``effort`` NaN;
- ``feedforward``, ``feedback``, ``learned``, ``command``, ``setpoint``:
  ``effort`` Pa (gauge), ``position`` and ``velocity`` NaN.

``measured`` is the contraction the tracker took (the sample's, plus the
``unbias_sensor`` offset), so ``error = reference - measured`` exactly;
``estimated`` is the state observer's (NaN when the feedback has none: pid,
off). ``command`` is the setpoint before the tap quantisation. No ROS here:
the node patches these numbers into a pre-serialised message, and readers
(``pam report``) decode it with ``decode``. Light to import: the tracker's
modules are not (a reader needs only the layout).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

STATE_ROLES = ("reference", "measured", "estimated", "error")             # m, m/s
COMMAND_ROLES = ("feedforward", "feedback", "learned", "command", "setpoint")   # Pa
ROLES = STATE_ROLES + COMMAND_ROLES
NAN = math.nan
_NO_EFFORT = (NAN,) * len(STATE_ROLES)
_NO_MOTION = (NAN,) * len(COMMAND_ROLES)


@dataclass(frozen=True)
class ControllerState:
    """
    One answered sample's controller state (SI: m, m/s, Pa).

    ``positions``, ``velocities`` and ``efforts`` give the message's three arrays,
    one entry per role of ``ROLES``.
    """

    reference: float
    reference_rate: float
    measured: float
    measured_rate: float
    estimated: float
    estimated_rate: float
    feedforward: float
    feedback: float
    learned: float
    command: float
    setpoint: float

    @property
    def error(self) -> float:
        """Return reference - measured, m."""
        return self.reference - self.measured

    def positions(self) -> tuple:
        return (self.reference, self.measured, self.estimated, self.error) + _NO_MOTION

    def velocities(self) -> tuple:
        return (self.reference_rate, self.measured_rate, self.estimated_rate,
                self.reference_rate - self.measured_rate) + _NO_MOTION

    def efforts(self) -> tuple:
        return _NO_EFFORT + (self.feedforward, self.feedback, self.learned, self.command,
                             self.setpoint)

    def values(self) -> tuple:
        """Return positions, velocities and efforts in one tuple (the message's order)."""
        return self.positions() + self.velocities() + self.efforts()


def controller_state(tracker, out, measured_rate: float = NAN) -> ControllerState:
    """
    Return the controller state of the sample ``tracker`` just answered with ``out``.

    Call it right after ``Tracker.step``, under the lock that guards the tracker, so
    that the plan and the observer are those the answer came from.

    Parameters
    ----------
    tracker : pam_core.control.tracker.Tracker
        The tracker that answered.
    out : pam_core.control.tracker.TrackerOutput
        Its answer.
    measured_rate : float
        The sample's contraction rate, m/s (NaN when the sample carries none).

    """
    t = tracker.last_t
    reference_rate = tracker.plan.state(t)[1] if t is not None else NAN
    estimated, estimated_rate = NAN, NAN
    observer = getattr(tracker.feedback, "observer", None)    # StateFeedback's; pid has none
    if observer is not None:
        # the observer's output is (measured - reference); its rate c a x (c b = 0: the
        # model's contraction does not jump with the pressure command)
        offset = float(observer.c[0] @ observer.state)
        estimated = out.reference + offset
        estimated_rate = reference_rate + float(observer.c[0] @ (observer.a @ observer.state))
    return ControllerState(out.reference, reference_rate, out.reference - out.error,
                           float(measured_rate), estimated, estimated_rate, out.feedforward,
                           out.feedback, out.learned, out.command, out.setpoint)


def decode(names, positions, velocities, efforts) -> ControllerState:
    """
    Return the ControllerState a ``tracker/controller_state`` message carries (by role name).

    Raises
    ------
    ValueError
        When a role is missing or an array is shorter than ``name``.

    """
    names = list(names)
    missing = [role for role in ROLES if role not in names]
    if missing:
        raise ValueError(f"controller state without {', '.join(missing)}")
    if not len(positions) == len(velocities) == len(efforts) == len(names):
        raise ValueError("controller state arrays differ in length from its names")
    at = {role: names.index(role) for role in ROLES}
    return ControllerState(
        float(positions[at["reference"]]), float(velocities[at["reference"]]),
        float(positions[at["measured"]]), float(velocities[at["measured"]]),
        float(positions[at["estimated"]]), float(velocities[at["estimated"]]),
        *(float(efforts[at[role]]) for role in COMMAND_ROLES))
