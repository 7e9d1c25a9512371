"""pam_core.driver.core.DriverCore: the driver node's decisions, without DDS or a port."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pam_core.driver import codec
from pam_core.driver.config import DriverSettings, configure, rig_defaults, set_defaults
from pam_core.driver.core import ERROR, OK, WARN, Command, DriverCore, link_values
from pam_core.settings import SettingError, build, changed
from pam_model.sensor import HallCalibration

BAUD = 9600
FRAME_NS = round(1e9 * 170 / BAUD)


class FakeClock:
    """Monotonic seconds that only move when the test says so."""

    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def make_core(clock=None, **changes):
    rig = rig_defaults()
    settings = build(DriverSettings, changes, defaults=set_defaults(rig))
    perf = iter(range(0, 10**12, 1000))   # 1 us per call
    return DriverCore(configure(settings, rig), clock=clock or FakeClock(),
                      perf_ns=lambda: next(perf))


class Published(list):
    """The samples a core publishes: (taken_ns, sample)."""

    def __call__(self, taken_ns, sample):
        self.append((taken_ns, sample))


def frames(*millivolts, tap=0, counter=0, protocol="v2"):
    """Consecutive frames as one read delivers them."""
    if protocol == "v1":
        return b"".join(codec.encode_frame(mv, protocol="v1") for mv in millivolts)
    return b"".join(codec.encode_frame(mv, tap, counter + i) for i, mv in enumerate(millivolts))


def connected(core, clock, millivolts=3000, tap=0):
    """Open the link, run the watchdog timer once and give the core two agreeing frames."""
    core.link_opened()
    core.tick()
    published = Published()
    core.on_bytes(frames(millivolts, millivolts, tap=tap), 10**18, 0, published)
    assert len(published) == 1
    return published


def test_frames_of_one_read_are_stamped_a_frame_time_apart_before_the_arrival():
    core = make_core()
    core.link_opened()
    published = Published()
    arrival_ns = 5 * 10**18
    assert core.frame_ns == FRAME_NS
    core.on_bytes(frames(3000, 3000, 3000), arrival_ns, 0, published)
    # the first value of a connection is withheld until the next frame confirms it
    assert [taken for taken, _ in published] == [arrival_ns - 2 * FRAME_NS, arrival_ns - FRAME_NS]
    contraction = float(HallCalibration().contraction_for_millivolts(3000))
    assert all(sample.contraction == pytest.approx(contraction) for _, sample in published)
    values = core.diagnostic()[2]
    assert values["good_frames"] == 3 and values["publish_latency_p99_ms"] > 0


def test_read_stamps_are_a_measured_period_apart_and_always_advance():
    from pam_core.driver.sensing import read_stamps_ns
    # three frames of a 67 ms firmware loop in one read: the freshest a line frame before it
    assert read_stamps_ns(10**9, 3, FRAME_NS, 67_000_000) == [
        10**9 - FRAME_NS - 2 * 67_000_000, 10**9 - FRAME_NS - 67_000_000, 10**9 - FRAME_NS]
    # a backlog that would reach back before the previous read is spread after it instead
    after = 10**9 - 50_000_000
    stamps = read_stamps_ns(10**9, 4, FRAME_NS, 67_000_000, after_ns=after)
    assert all(b > a for a, b in zip([after, *stamps], stamps)) and stamps[-1] == 10**9 - FRAME_NS
    # a read at or before the previous one (the clock stepped back): still after it
    assert read_stamps_ns(10**9, 2, FRAME_NS, FRAME_NS, after_ns=10**9) == [10**9 + 1, 10**9 + 2]


def test_a_backlog_is_stamped_at_the_firmwares_period_after_the_last_read():
    core = make_core()
    core.link_opened()
    published = Published()
    period_ns = 67_000_000            # 9600 baud would be 17.7 ms; this firmware waits 50 ms more
    arrival = 10**18
    for counter in range(40):         # one frame per read: the gate measures the period
        arrival += period_ns
        core.on_bytes(frames(3000, counter=counter), arrival, 0, published)
    assert core.gate.period == pytest.approx(period_ns * 1e-9, rel=0.01)
    before = published[-1][0]
    arrival += 5 * period_ns          # a stall of the host: five frames in one read
    core.on_bytes(frames(3000, 3000, 3000, 3000, 3000, counter=40), arrival, 0, published)
    stamps = [taken for taken, _ in published[-5:]]
    assert stamps[-1] == arrival - core.frame_ns and stamps[0] > before
    assert np.diff(stamps) == pytest.approx(period_ns, rel=0.01)


def test_an_implausible_frame_is_not_published_and_does_not_feed_the_watchdog():
    clock = FakeClock()
    core = make_core(clock)
    connected(core, clock)
    clock.t += 0.3      # the watchdog would trip without a credible frame
    published = Published()
    assert not core.on_bytes(frames(2000, counter=2), 10**18 + FRAME_NS, 0,
                             published).recovered   # 25 mm
    assert published == [] and core.gate.rejected == 1
    assert core.diagnostic()[2]["implausible_frames"] == 1
    assert core.check_watchdog() is not None   # the rejected frame did not count as one


def test_setpoints_are_held_until_a_valid_frame_then_mapped_to_taps():
    clock = FakeClock()
    core = make_core(clock)
    action = core.on_setpoint(3.0e5)
    assert action.held and action.write is None and core.held == 1
    core.link_opened()
    assert core.on_setpoint(3.0e5).held   # armed, but no frame yet
    connected(core, clock)
    action = core.on_setpoint(3.0e5)
    assert action.write == Command(b"T109\n", 109, action.command.current, "setpoint")
    assert action.command.current == pytest.approx(0.0099843, abs=1e-7)
    assert core.valve_current is None     # only what was written is commanded
    core.command_written(action.write, True)
    assert core.valve_current == action.command.current and core.sent_tap == 109
    clock.t += 0.01
    ten_bar = core.on_setpoint(10.0e5)
    assert ten_bar.command.tap == 218 and ten_bar.write.tap == 218 and core.saturated == 1


def test_an_unchanged_tap_is_resent_only_while_the_pic_reports_another():
    clock = FakeClock()
    core = make_core(clock)
    connected(core, clock, tap=0)
    action = core.on_setpoint(3.0e5, received_perf_ns=0)
    core.command_written(action.write, True)
    assert core.diagnostic()[2]["command_latency_p99_ms"] > 0
    # the echo cannot have come back yet: the same tap is in force, not sent again
    clock.t += 0.001
    assert core.on_setpoint(3.0e5).in_force
    # the PIC's echo still shows tap 0 after a frame period: the command was lost, send it again
    clock.t += 0.1
    core.on_bytes(frames(3000, tap=0, counter=2), 10**18 + FRAME_NS, 0, Published())
    again = core.on_setpoint(3.0e5)
    assert again.write is not None and again.write.tap == 109
    core.command_written(again.write, True)
    # the echo shows 109: nothing to send for the same setpoint
    clock.t += 0.1
    core.on_bytes(frames(3000, tap=109, counter=3), 10**18 + 2 * FRAME_NS, 0, Published())
    assert core.on_setpoint(3.0e5).in_force
    assert core.on_setpoint(2.0e5).write is not None   # a new tap always goes out


def test_the_watchdog_trips_once_holds_setpoints_and_clears_on_a_credible_frame():
    clock = FakeClock()
    core = make_core(clock)
    assert core.check_watchdog() is None          # not armed before the link opens
    core.link_opened()
    core.tick()
    clock.t += 0.25
    error = core.check_watchdog()
    assert error == "watchdog: no frame since the link opened, venting (V)"
    assert core.check_watchdog() is None          # once per silence
    level, message, values = core.diagnostic()
    assert level == ERROR and "watchdog tripped" in message and values["watchdog"] == "tripped"
    assert core.on_setpoint(3.0e5).held
    published = Published()
    assert core.on_bytes(frames(3000, 3000), 10**18, 0, published).recovered
    assert core.diagnostic()[0] == OK and core.on_setpoint(3.0e5).write is not None
    clock.t += 0.5
    assert core.check_watchdog().startswith("watchdog: no valid frame for 0.500 s")
    assert core.diagnostic()[2]["watchdog_trips"] == 2


def test_a_rejected_setpoint_is_warn_for_one_diagnostics_period():
    clock = FakeClock()
    core = make_core(clock)
    connected(core, clock)
    for bad in (math.nan, math.inf, -1.0):
        action = core.on_setpoint(bad)
        assert action.command is None and action.rejection and action.write is None
    level, message, values = core.diagnostic()
    assert level == WARN and message.startswith("setpoint rejected: setpoint -1.0 Pa is negative")
    assert values["rejected_setpoints"] == 3
    clock.t += 0.1
    core.on_bytes(frames(3000, counter=2), 10**18 + FRAME_NS, 0, Published())
    clock.t += 0.95       # past the 1 s period since the last rejection
    assert core.diagnostic()[0] == OK


def test_link_states_are_errors_until_connected():
    core = make_core()
    level, message, _ = core.diagnostic()
    assert level == ERROR and message == "serial link connecting: "
    assert core.set_link_state("down", "cannot open /dev/x")
    assert not core.set_link_state("down", "")      # no change
    assert core.diagnostic()[1] == "serial link down: "
    assert core.link_opened() and core.connects == 1
    level, message, values = core.diagnostic()
    assert values["link"] == "connected" and values["watchdog"] == "waiting for frames"


def test_protocol_v1_is_sensor_only():
    clock = FakeClock()
    core = make_core(clock, protocol="v1")
    assert not core.commands_enabled
    core.link_opened()
    published = Published()
    core.on_bytes(frames(2500, 2500, protocol="v1"), 10**18, 0, published)
    assert len(published) == 1 and core.applied_tap is None
    assert core.diagnostic()[1].endswith("; sensor only (protocol v1)")
    clock.t += 1.0
    assert core.check_watchdog().endswith("cannot vent in protocol v1")


def test_frame_rate_is_counted_over_the_diagnostics_period():
    clock = FakeClock()
    core = make_core(clock)
    core.link_opened()
    core.on_bytes(frames(*[3000] * 20), 10**18, 0, Published())
    clock.t += 2.0
    core.update_frame_rate()
    values = core.diagnostic()[2]
    assert values["frame_rate"] == pytest.approx(10.0)
    assert values["frame_rate_fraction_of_line"] == pytest.approx(10.0 / (BAUD / 170))


def test_live_settings_take_effect_without_a_jump():
    clock = FakeClock()
    core = make_core(clock)
    connected(core, clock)
    rate_filter = core.converter.rate_filter
    rate_before = rate_filter.rate
    core.apply(changed(core.settings, {"rate_filter_cutoff": 20.0, "diagnostics_period": 5.0}))
    assert rate_filter.time_constant == pytest.approx(1.0 / (2 * math.pi * 20.0))
    assert rate_filter.rate == rate_before and core.converter.rate_filter is rate_filter
    core.on_setpoint(math.nan)
    clock.t += 4.0
    assert core.diagnostic()[0] == WARN   # the new period: WARN for 5 s


def test_the_shutdown_ramp_starts_from_the_last_tap_sent():
    core = make_core()
    assert core.shutdown_taps(0.02) == []     # nothing sent: V at once
    core.command_written(core.tap_command(200, "test"), True)
    ramp = core.shutdown_taps(0.02)
    assert len(ramp) == 14 and ramp == sorted(ramp, reverse=True) and 0 < ramp[-1] < ramp[0] < 200
    assert make_core(shutdown_ramp_time=0.0).shutdown_taps(0.02) == []


def test_link_values_are_exact_si_strings():
    values = link_values(9600, "v2")
    assert set(values) == {"baud", "protocol", "frame_time", "command_time", "link_latency",
                           "frame_rate_limit", "command_rate_limit"}
    assert float(values["command_rate_limit"]) == 9600 / 50
    assert all(isinstance(v, str) for v in values.values())
    assert values["baud"] == "9600" and values["protocol"] == "v2"
    assert float(values["frame_time"]) == 170 / 9600
    assert float(values["command_time"]) == 50 / 9600
    assert float(values["link_latency"]) == codec.link_latency(9600)
    assert float(values["link_latency"]) == pytest.approx(0.0249, abs=1e-4)
    assert float(values["frame_rate_limit"]) == 9600 / 170
    assert float(link_values(115200, "v1")["frame_time"]) == 170 / 115200


def fresh_frames(core, clock, counter, tap=0):
    """One more credible frame now (keeps the samples fresh)."""
    core.on_bytes(frames(3000, tap=tap, counter=counter), 10**18 + counter * FRAME_NS, 0,
                  Published())


def test_the_guard_trips_when_the_watchdog_timer_stops_running_and_holds_setpoints():
    clock = FakeClock()
    core = make_core(clock)
    connected(core, clock)
    assert core.check_guard() is None
    clock.t += 0.15
    fresh_frames(core, clock, 2)
    assert core.check_guard() is None            # the timer is late, but within watchdog_timeout
    clock.t += 0.1                               # 0.25 s since the timer last ran; frames flow
    fresh_frames(core, clock, 3)
    error = core.check_guard()
    assert error.startswith("watchdog guard: the watchdog timer did not run for 0.250 s, venting")
    assert core.check_guard() is None            # once per stall
    assert core.on_setpoint(3.0e5).held          # the watchdog is not watching: nothing goes out
    level, message, values = core.diagnostic()
    assert level == ERROR and message.startswith("watchdog timer stalled for 0.250 s, valve vented")
    assert values["watchdog_timer"] == "stalled" and values["watchdog_timer_stalls"] == 1
    vent = core.vent_command("watchdog guard")
    assert vent.data == b"V\n" and vent.tap == 0
    resumed, error, _, _ = core.tick()           # the timer runs again
    assert resumed and error is None and core.diagnostic()[0] == OK
    assert core.on_setpoint(3.0e5).write is not None


def test_no_setpoint_is_forwarded_before_the_watchdog_timer_has_run():
    clock = FakeClock()
    core = make_core(clock)
    core.link_opened()
    core.on_bytes(frames(3000, 3000), 10**18, 0, Published())
    assert core.on_setpoint(3.0e5).held and core.check_guard() is None
    assert core.diagnostic()[2]["watchdog_timer"] == "not started"


def test_the_setpoint_timeout_vents_once_warns_and_the_next_setpoint_resumes():
    clock = FakeClock()
    core = make_core(clock)
    connected(core, clock)
    assert core.tick()[2] is None and core.diagnostic()[2]["setpoints"] == "none yet"
    core.command_written(core.on_setpoint(3.0e5).write, True)
    for counter in range(2, 12):                 # frames keep coming for 1.0 s
        clock.t += 0.1
        fresh_frames(core, clock, counter, tap=109)
        assert core.tick()[2] is None
    clock.t += 0.05
    fresh_frames(core, clock, 12, tap=109)
    timeout = core.tick()[2]
    assert timeout == ("no setpoint for 1.050 s (setpoint_timeout 1 s): venting (V) "
                       "until the next setpoint")
    assert core.tick()[2] is None                # once
    core.command_written(core.vent_command("setpoint timeout"), True)
    level, message, values = core.diagnostic()
    assert level == WARN and message.startswith("no setpoint for 1.050 s: valve vented")
    assert values["setpoints"] == "timed out: vented" and values["setpoint_timeouts"] == 1
    assert values["last_tap"] == 0
    assert core.due_command() is None            # no keepalive of a timed-out setpoint
    clock.t += 0.01
    resumed = core.on_setpoint(3.0e5)
    assert resumed.write is not None and resumed.write.tap == 109
    assert core.diagnostic()[0] == OK and core.diagnostic()[2]["setpoints"] == "fresh"


def test_the_keepalive_resends_the_held_tap_only_while_setpoints_are_fresh():
    clock = FakeClock()
    core = make_core(clock)
    connected(core, clock)
    assert core.due_command() is None            # no setpoint yet: nothing to keep alive
    core.command_written(core.on_setpoint(3.0e5).write, True)
    clock.t += 0.05
    assert core.due_command() is None            # written 50 ms ago
    assert core.next_wake() == pytest.approx(0.05)
    clock.t += 0.051
    fresh_frames(core, clock, 2, tap=109)
    keepalive = core.due_command()
    assert keepalive == Command(b"T109\n", 109, keepalive.current, "keepalive")
    assert not keepalive.publish                 # the current did not change: not republished
    core.command_written(keepalive, True)
    assert core.due_command() is None and core.keepalives == 1
    # ... but not while the frames are stale (the watchdog vents then)
    clock.t += 0.25
    assert core.due_command() is None
    # and not after the setpoints went stale
    fresh_frames(core, clock, 3, tap=109)
    clock.t += 0.8
    fresh_frames(core, clock, 4, tap=109)
    assert core.due_command() is None            # 1.2 s since the setpoint
    assert core.diagnostic()[2]["keepalives_sent"] == 1


def test_keepalive_period_must_be_below_setpoint_timeout_and_the_firmwares_silence():
    with pytest.raises(SettingError, match="keepalive_period 0.3 s must be below setpoint_timeout"):
        make_core(keepalive_period=0.3, setpoint_timeout=0.25)
    with pytest.raises(SettingError, match="keepalive_period"):
        make_core(keepalive_period=0.5)          # the firmware vents after 0.5 s


@pytest.mark.parametrize("baud", [9600, 115200])
def test_a_flood_of_setpoints_never_queues_more_than_the_line_sends(baud):
    """2000 setpoints/s of changing taps for 2 s: the newest goes out, the line never overfills."""
    clock = FakeClock()
    core = make_core(clock, baud=baud, diagnostics_period=60.0)   # none during the flood
    connected(core, clock)
    core.update_frame_rate()
    command_time = 50 / baud
    written = []                                 # (time, tap)

    def write(command):
        core.command_written(command, True)
        written.append((clock.t, command.tap))

    last_tap, counter, offered = None, 2, 0
    step = 0.5e-3
    for i in range(4000):
        clock.t += step
        if i % 20 == 0:
            counter += 1
            fresh_frames(core, clock, counter)
        core.tick()
        action = core.on_setpoint(1.0e5 + 1.0e5 * (i % 40) / 40)
        offered += action.write is not None or action.queued
        last_tap = action.command.tap
        if action.write is not None:
            write(action.write)
        due = core.due_command()
        if due is not None:
            write(due)
    for _ in range(3):                           # the last one waiting goes out once free
        clock.t += command_time
        due = core.due_command()
        if due is not None:
            write(due)
    times = np.array([t for t, _ in written])
    # never two commands within one command's line time: nothing waits in the port's buffer
    assert np.diff(times).min() >= command_time - 1e-12
    assert written[-1][1] == last_tap            # the newest setpoint won
    values = core.diagnostic()[2]
    sent, dropped = values["commands_sent"], values["commands_dropped"]
    assert sent == len(written) and sent <= 2.0 / command_time + 2
    assert values["command_rate_limit"] == baud / 50
    if baud == 9600:                             # 2000/s offered, 192/s carried
        assert dropped > 0.8 * offered and sent > 0.9 * 2.0 / command_time
    else:                                        # 2304/s carried: each change goes out
        assert dropped == 0
    clock.t += 0.5
    core.update_frame_rate()
    values = core.diagnostic()[2]
    assert values["commands_sent_per_s"] == pytest.approx(sent / 2.5, rel=0.01)
    assert values["commands_dropped_per_s"] == pytest.approx(dropped / 2.5, rel=0.01)


def test_a_command_that_is_not_written_is_not_in_force():
    clock = FakeClock()
    core = make_core(clock)
    connected(core, clock)
    core.command_written(core.on_setpoint(3.0e5).write, True)
    current = core.valve_current
    core.set_link_state("lost", "pty closed")
    core.command_written(core.vent_command("watchdog"), False)   # V could not be written
    values = core.diagnostic()[2]
    assert values["valve_current"] == current and values["last_tap"] == 109
    assert values["write_errors"] == 1


def test_a_waiting_command_is_dropped_by_a_vent_and_by_a_lost_link():
    clock = FakeClock()
    core = make_core(clock)
    connected(core, clock)
    core.command_written(core.on_setpoint(3.0e5).write, True)
    assert core.on_setpoint(4.0e5).queued        # within 5.2 ms: the line is busy
    core.vent_command("watchdog")
    clock.t += 0.01
    assert core.due_command() is None and core.line.dropped == 1
    core.command_written(core.on_setpoint(4.0e5).write, True)   # the line is free again
    clock.t += 0.001
    assert core.on_setpoint(5.0e5).queued
    core.set_link_state("lost", "gone")
    clock.t += 0.01
    assert core.due_command() is None and core.line.dropped == 2


@pytest.mark.parametrize("cutoff", [1.0e-300, 5e-324, 1.0e300, 1.0e308, 1.7e308])
def test_frame_handling_never_raises_for_any_rate_filter_cutoff(cutoff):
    with pytest.raises(SettingError, match="rate_filter_cutoff must be"):
        make_core(rate_filter_cutoff=cutoff)     # the declaration's bounds refuse it first
    clock = FakeClock()
    core = make_core(clock)
    core.converter.rate_filter.set_cutoff(cutoff)   # and the core survives it regardless
    core.link_opened()
    published = Published()
    arrival = 10**18
    for counter in range(30):
        arrival += FRAME_NS
        core.on_bytes(frames(3000 + counter, counter=counter), arrival, 0, published)
    assert len(published) == 29
    assert all(math.isfinite(sample.contraction_rate) for _, sample in published)
    core.apply(changed(core.settings, {"rate_filter_cutoff": 5.0}))
    core.converter.rate_filter.set_cutoff(cutoff)
    core.on_bytes(frames(3030, counter=30), arrival + FRAME_NS, 0, published)
    assert len(published) == 30


@pytest.mark.parametrize("period", [1.0e-9, 5e-324, 1.0e308])
def test_any_diagnostics_period_keeps_the_diagnostics_at_most_once_a_tick(period):
    with pytest.raises(SettingError, match="diagnostics_period must be"):
        make_core(diagnostics_period=period)     # the declaration's bounds refuse it first
    clock = FakeClock()
    core = make_core(clock)                      # and the core survives it regardless
    core.apply(dataclasses.replace(core.settings, diagnostics_period=period))
    connected(core, clock)
    due = []
    for counter in range(2, 52):
        clock.t += 0.02
        fresh_frames(core, clock, counter)
        due.append(core.tick()[3])
    if period > 1e300:
        assert not any(due)                      # not again for 1e308 s
    else:
        assert all(due)                          # once per tick, never more
    core.on_setpoint(math.nan)                   # WARN for one period: no overflow either
    level, _, values = core.diagnostic()
    assert values["rejected_setpoints"] == 1 and level == (WARN if period > 1.0 else level)
    core.apply(changed(core.settings, {"diagnostics_period": 1.0}))
    clock.t += 1.01
    assert core.tick()[3]
