"""Every live parameter of every node, driven with extreme values through the one set path.

In process, without DDS: ``pam_core.settings.apply_change`` is what ``LiveSettings``
runs for every set a node receives (``pam_ros.parameters``), here with the cores'
own apply functions (the tracker's supervisor, the driver's core, the sim's core,
the virtual PIC). Each example sets one to three live parameters at once to values
of any type (tests/extreme_values.py), then checks that the set was refused with a
reason and changed nothing, or was applied and left valid settings; that the node's
safety functions still work (the tracker's setpoints stay within [0, max_pressure],
the driver's frames are converted to finite samples and its watchdog trips, the sim
steps to finite states); and that a set back to the defaults is still accepted (no
value may block later sets). The same values go to the real node processes over
the parameter services in tests/integration/test_parameter_extremes.py.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pam_bridge.settings import BridgeSettings
from pam_core.control.supervisor import TrackerSupervisor
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.driver import codec
from pam_core.driver.config import DriverSettings, configure, rig_defaults, set_defaults
from pam_core.driver.core import DriverCore
from pam_core.settings import apply_change, build, load_params_file, rating_defaults, specs
from pam_core.sim.settings import SimSettings, VirtualPicSettings
from pam_core.sim.sim_core import SimCore
from pam_core.sim.virtual_pic import VirtualPic, from_settings

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from extreme_values import changes, live_names, same  # noqa: E402

EXAMPLES = settings(max_examples=100, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
# each tracker set may rebuild a design and a blend (tens of ms): fewer, each up to 3 sets
TRACKER_EXAMPLES = settings(max_examples=80, deadline=None,
                            suppress_health_check=[HealthCheck.too_slow])


class Clock:
    """Monotonic seconds the test moves (the cores take their clock as a parameter)."""

    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def live_defaults(settings_class) -> dict:
    return {spec.name: spec.default for spec in specs(settings_class) if spec.live}


def check_outcome(old, new, reason, change, settings_class):
    """A refusal names a reason and changes nothing; an acceptance holds every value set."""
    if reason:
        assert new is old and reason.strip() and "\n" not in reason, reason
        return
    for name, value in change.items():
        field = next(s.field for s in specs(settings_class) if s.name == name)
        got = getattr(new, field)
        assert same(got, value) or (isinstance(value, int) and got == float(value)), (name, value)
    build(settings_class, {s.name: getattr(new, s.field) for s in specs(new)})  # still valid


class TrackerRig:
    """A tracker supervisor on the default set, fed samples by the test."""

    def __init__(self):
        self.clock = Clock()
        params = load_params_file("")
        self.sup = TrackerSupervisor(TrackerSettings(), params, lambda level, text: None,
                                     clock=self.clock, wall_ns=lambda: int(self.clock.t * 1e9))
        self.stamp_ns = 10**18
        self.feed(300)                 # the rate measured: the tracker runs
        assert self.sup.tracker.running
        _, reason = apply_change(self.sup.settings, TRACKER_BASE, self.sup.change_settings)
        assert not reason, reason

    def pause(self, seconds: float) -> None:
        """No sample for ``seconds``: the wall clock and the stamps move on together."""
        self.clock.t += seconds
        self.stamp_ns += int(seconds * 1e9)

    def feed(self, count: int = 3) -> list:
        out = []
        for _ in range(count):
            self.clock.t += 0.002
            self.stamp_ns += 2_000_000
            out.append(self.sup.on_sample(self.stamp_ns, 0.02))
        return out


_tracker = None
# each example starts from the defaults but a sine: a moving reference, restarts that blend
TRACKER_BASE = {**live_defaults(TrackerSettings), "reference": "sine"}


def tracker() -> TrackerRig:
    global _tracker
    if _tracker is None:
        _tracker = TrackerRig()
    return _tracker


@TRACKER_EXAMPLES
@given(sets=st.lists(changes(TrackerSettings), min_size=1, max_size=3))
def test_the_tracker_survives_any_live_set_and_keeps_its_setpoints_safe(sets):
    rig = tracker()
    sup = rig.sup
    for change in sets:
        old = sup.settings
        new, reason = apply_change(old, change, sup.change_settings)
        check_outcome(old, new, reason, change, TrackerSettings)
        assert sup.settings == (old if reason else new)
        limit = sup.designer.max_pressure
        for out in rig.feed():
            if out is not None:
                assert math.isfinite(out.setpoint) and 0.0 <= out.setpoint <= limit, out
    rig.pause(1.0)                          # no sample for a second: the watchdog holds 0 Pa
    assert sup.check() and sup.holding_safe
    for out in rig.feed(3):                 # and samples return: a soft restart (lead_in)
        if out is not None:
            assert math.isfinite(out.setpoint) and 0.0 <= out.setpoint <= sup.designer.max_pressure
    back, reason = apply_change(sup.settings, TRACKER_BASE, sup.change_settings)
    assert not reason, f"the defaults were refused after {sets}: {reason}"


class DriverRig:
    """A driver core on the default set, its link open, fed frames by the test."""

    def __init__(self):
        self.clock = Clock()
        rig = rig_defaults()
        settings = build(DriverSettings, {}, defaults=set_defaults(rig))
        self.core = DriverCore(configure(settings, rig), clock=self.clock)
        self.core.link_opened()
        self.counter = 0
        self.arrival_ns = 10**18

    def frames(self, count: int = 4) -> list:
        published = []
        for _ in range(count):
            self.clock.t += 0.0177
            self.arrival_ns += 17_700_000
            frame = codec.encode_frame(3000, 0, self.counter % 1000)
            self.counter += 1
            self.core.on_bytes(frame, self.arrival_ns, 0, lambda ns, s: published.append(s))
        return published


_driver = None


def driver() -> DriverRig:
    global _driver
    if _driver is None:
        _driver = DriverRig()
    return _driver


@EXAMPLES
@given(sets=st.lists(changes(DriverSettings), min_size=1, max_size=3))
def test_the_driver_survives_any_live_set_converts_frames_and_trips_its_watchdog(sets):
    rig = driver()
    core = rig.core
    for change in sets:
        old = core.settings
        new, reason = apply_change(old, change, lambda _old, candidate: core.apply(candidate))
        check_outcome(old, new, reason, change, DriverSettings)
        assert core.settings == (old if reason else new)
        samples = rig.frames()
        assert samples, "no frame was published"
        for sample in samples:
            assert all(math.isfinite(v) for v in (sample.contraction, sample.contraction_rate,
                                                   sample.elbow_angle, sample.elbow_rate))
    rig.clock.t += 1.0                       # the PIC goes silent: the watchdog trips (vent)
    assert core.check_watchdog() is not None
    rig.frames(3)                            # and frames bring it back
    core.diagnostic()
    _, reason = apply_change(core.settings, live_defaults(DriverSettings),
                             lambda _old, candidate: core.apply(candidate))
    assert not reason, reason


def sim_apply(core: SimCore):
    """The sim node's apply (pam_sim.sim_node.SimNode._apply): the live fields that changed."""
    def apply(old, new):
        core.update(**{name: getattr(new, name) for name in SimCore.LIVE
                       if getattr(new, name) != getattr(old, name)})
    return apply


_sim = None


@EXAMPLES
@given(change=changes(SimSettings))
def test_the_sim_survives_any_live_set_and_steps_to_finite_states(change):
    global _sim
    if _sim is None:
        params = load_params_file("")
        _sim = [SimCore.from_settings(build(SimSettings, {}, defaults=rating_defaults(params)),
                                      params)]
        _sim.append(build(SimSettings, {}, defaults=rating_defaults(params)))
    core, old = _sim
    new, reason = apply_change(old, change, sim_apply(core))
    check_outcome(old, new, reason, change, SimSettings)
    _sim[1] = new
    core.submit_setpoint(3.0e5)
    for _ in range(5):
        core.step()
    sample = core.sample()
    assert all(math.isfinite(v) for v in (sample.contraction, sample.pressure)), sample
    back, reason = apply_change(new, live_defaults(SimSettings), sim_apply(core))
    assert not reason, reason
    _sim[1] = back


_pic = None


@EXAMPLES
@given(change=changes(VirtualPicSettings))
def test_the_virtual_pic_takes_or_refuses_any_live_set(change):
    global _pic
    if _pic is None:
        start = VirtualPicSettings()
        _pic = [from_settings(start), start]
    pic, old = _pic

    def apply(before, after):
        pic.update(**{name: getattr(after, name) for name in VirtualPic.LIVE
                      if getattr(after, name) != getattr(before, name)})

    new, reason = apply_change(old, change, apply)
    check_outcome(old, new, reason, change, VirtualPicSettings)
    _pic[1] = new
    back, reason = apply_change(new, live_defaults(VirtualPicSettings), apply)
    assert not reason, reason
    _pic[1] = back


def test_every_live_parameter_of_every_node_is_driven():
    """The strategies above draw from every live name (a new one is covered without edits)."""
    for settings_class in (TrackerSettings, DriverSettings, SimSettings, VirtualPicSettings):
        names = live_names(settings_class)
        assert names, settings_class.__name__
        assert set(names) == {s.name for s in specs(settings_class) if s.live}


@settings(max_examples=300, deadline=None)
@given(value=st.one_of(st.floats(), st.integers(-(1 << 63), (1 << 63) - 1)))
def test_any_number_for_a_bounded_float_is_refused_or_within_its_bounds(value):
    """The declaration's bounds are what apply_change enforces, before any apply runs."""
    for settings_class in (TrackerSettings, DriverSettings, SimSettings, VirtualPicSettings,
                           BridgeSettings):
        current = build(settings_class, {}) if settings_class is not DriverSettings else \
            build(DriverSettings, {}, defaults=set_defaults(rig_defaults()))
        for spec in specs(settings_class):
            if not spec.live or spec.kind != "float":
                continue
            called = []
            new, reason = apply_change(current, {spec.name: value},
                                       lambda old, candidate: called.append(candidate))
            got = getattr(new, spec.field)
            if reason:
                assert not called and new is current
            else:
                assert math.isfinite(got)
                assert spec.low is None or got >= spec.low, (spec.name, got)
                assert spec.high is None or got <= spec.high, (spec.name, got)
