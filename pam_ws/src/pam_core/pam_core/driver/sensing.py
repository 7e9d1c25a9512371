"""
From frame millivolts to the joint state the driver publishes (pure, no rclpy).

Contraction comes from the Hall calibration, the elbow angle from the cosine
law of the arm geometry (pam_model owns both conversions). Rates are filtered
finite differences over frame arrival times: the rig measures position only.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Sequence

from pam_core.driver.codec import COUNTER_MODULUS
from pam_model.kinematics import ArmGeometry
from pam_model.sensor import HallCalibration


class RateFilter:
    """
    Finite-difference rate through a first-order low-pass filter.

    Samples closer than ``min_interval`` to the last one used (frames read in
    one burst) update nothing: their time difference says nothing about motion.
    A gap longer than ``max_interval`` restarts the filter (link outage).

    Parameters
    ----------
    cutoff_hz : float
        Low-pass cut-off frequency, Hz.
    min_interval, max_interval : float
        Time differences, s, outside which a finite difference is not used.

    """

    def __init__(self, cutoff_hz: float, min_interval: float = 1.0e-3,
                 max_interval: float = 0.5):
        self.set_cutoff(cutoff_hz)
        self.min_interval = min_interval
        self.max_interval = max_interval
        self.rate = 0.0
        self._last_time: float | None = None
        self._last_value = 0.0

    def set_cutoff(self, cutoff_hz: float) -> None:
        """Change the cut-off (Hz) from the next sample on; the filtered rate is kept."""
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ValueError("rate filter cut-off must be a positive frequency, "
                             f"got {cutoff_hz!r}")
        # one store: never half-changed. A cut-off near the float range makes the angular
        # frequency inf (its time constant 0): update() then follows the raw rate, no division
        self._omega = 2.0 * math.pi * cutoff_hz

    @property
    def time_constant(self) -> float:
        """Return the filter's time constant, s (0 for an infinite angular frequency)."""
        return 1.0 / self._omega

    def reset(self) -> None:
        self.rate = 0.0
        self._last_time = None

    def update(self, time_s: float, value: float) -> float:
        """Feed a sample at ``time_s`` (s); return the filtered rate (units of value per s)."""
        if self._last_time is None or time_s - self._last_time > self.max_interval:
            self.rate = 0.0
            self._last_time, self._last_value = time_s, value
            return self.rate
        dt = time_s - self._last_time
        if dt < self.min_interval:
            return self.rate
        raw = (value - self._last_value) / dt
        self.rate += -math.expm1(-dt * self._omega) * (raw - self.rate)   # gain in [0, 1]
        self._last_time, self._last_value = time_s, value
        return self.rate


CONFIRM_AFTER_LOST = 3   # lost frames after which a value must be confirmed again
JUMP_CONFIRMATIONS = 3   # consistent frames in a row that make a jump the sensor's truth
START_CARRY_SLACK = 2    # frames beyond what the line carried between two stamps, at a start
PERIOD_READS = 32        # reads the frame period is measured over
DELATE_PASSES = 8        # at most, undoing late reads (each brings the period closer)
DELATE_SETTLED = 1e-3    # relative change below which undoing late reads has settled


class FramePeriod:
    """
    Measure the firmware's frame period from the reads that brought the frames.

    The PIC reads its ADC, sends a frame and waits its loop delay (Appendix E),
    so frames leave every ``170 / baud + loop delay`` s, not at the line's rate.
    The host reads them late, by varying amounts, and several at once after a
    stall; the earlier frames of one read are stamped from the period itself
    (``read_stamps_ns``), which says nothing new of it. The freshest frame of a
    read, though, arrived at most about a period before the read, even after a
    stall. So each read gives one point: its freshest frame's counter and
    stamp. The period is the lower quartile of the slopes between points a
    quarter of the window apart, over the last ``PERIOD_READS`` reads: over
    that baseline the reads' timing averages out (a host reading in batches),
    and the pairs that span a PIC
    that hung (time without counts: the slope is long) are a third of them
    (two hangs, two thirds); a late point, a corrupted counter or a frame the
    kernel dropped spoils two pairs. A pair that claims more frames than the
    line can carry (a corrupted counter) is not used, nor are both points of
    two successive reads that claim that or no frame: one of them is
    corrupted, and a counter corrupted upwards (two in a row at a 50 ms loop
    were the quartile of a young window) still fits a baseline pair. The
    line's frame time is the period until there are three pairs, and its
    floor. While the window holds fewer than 8 reads (a start) the baseline is
    one read, and one delayed read or reads in batches can make the quartile
    long: the slope from the first read to the last caps it then. At a start
    the period can only be short, which withholds more of the start (a fast
    motion may wait for the fourth read), never lets more through.

    While the window fills the baseline is short, and a read late by
    most of a period (the first one, the first after a stall) makes the slope
    from it short by up to half: two such reads were the lower quartile (37 ms
    for 51.5 ms, so a credible 0.43 m/s refused). So each point is then moved
    back to its successor's stamp less the frames between them times the
    period so far, by less than that period (no read is later than that), and
    the quartile is taken again until it settles. From a period that is short
    no point moves before its frame was sampled, so the slopes it adds are no
    longer than those of prompt reads; a point whose successor claims more
    frames than the line carried (a corrupted counter) is not moved.

    Parameters
    ----------
    frame_time : float
        One frame on the line (``170 / baud``), s.

    """

    def __init__(self, frame_time: float):
        self.frame_time = frame_time
        self.reset()

    def reset(self) -> None:
        """Forget every read (a new connection: perhaps another firmware)."""
        self.period = self.frame_time
        self._points: collections.deque = collections.deque(maxlen=PERIOD_READS)

    def add_read(self, time_s: float, count: int) -> None:
        """
        Learn from one read and update ``period``.

        Parameters
        ----------
        time_s : float
            Stamp of the read's freshest frame, s.
        count : int
            Its v2 counter, or the frames received so far (v1), modulo
            ``COUNTER_MODULUS``.

        """
        self._points.append((count, time_s))
        points = self._carried(list(self._points))
        if not points:
            return
        period = self._quartile(points, None)
        if period is None:
            return     # one read the host delayed cannot be told from a long period yet
        for _ in range(DELATE_PASSES if len(points) < PERIOD_READS else 0):
            # while the window fills, a few late reads (the first after a stall) are a large
            # share of it: undo them with the period so far, which is short then, and measure
            # again (in a full window the quartile outvotes them; this costs 5x a read)
            longer = self._quartile(points, period)
            if longer is None or longer <= period * (1.0 + DELATE_SETTLED):
                break
            period = longer
        if len(points) // 4 <= 1:
            # a few reads after a start: one read the host delayed, or reads in batches, can
            # make the median long; the slope over all of them is not, though it may be short
            (count0, time0), (count1, time1) = points[0], points[-1]
            frames = (count1 - count0) % COUNTER_MODULUS
            if frames and time1 > time0:
                period = min(period, (time1 - time0) / frames)
        self.period = max(self.frame_time, period)

    def _carried(self, points: list) -> list:
        """
        Drop each point its neighbour claims more frames than the line carried from (or none).

        One of the two has a corrupted counter; the slopes from it would be short by the
        frames it adds (two such in a young window were the quartile).

        Parameters
        ----------
        points : list of (int, float)
            (counter, stamp s) of each read's freshest frame, oldest first.

        Returns
        -------
        list of (int, float)
            The points that agree with both neighbours.

        """
        fits = [0 < (count1 - count0) % COUNTER_MODULUS
                and ((count1 - count0) % COUNTER_MODULUS - 1) * self.frame_time <= time1 - time0
                for (count0, time0), (count1, time1) in zip(points, points[1:])]
        return [point for index, point in enumerate(points)
                if (index == 0 or fits[index - 1]) and (index == len(fits) or fits[index])]

    def _quartile(self, points: list, period: float | None) -> float | None:
        """
        Lower quartile of the slopes (s per frame) between points a baseline apart.

        Parameters
        ----------
        points : list of (int, float)
            (counter, stamp s) of each read's freshest frame, oldest first.
        period : float or None
            If given, s: each point is first moved back to no later than its successor's
            stamp less the frames between them times ``period`` (a late read undone).

        Returns
        -------
        float or None
            The quartile, s; None with fewer than three usable slopes.

        """
        if period is not None:
            moved = []
            for (count, time), (count1, time1) in zip(points, points[1:]):
                frames = (count1 - count) % COUNTER_MODULUS
                if (frames - 1) * self.frame_time <= time1 - time:   # not a corrupted counter
                    # the freshest frame of a read arrived less than a period before it
                    time = max(time - period, min(time, time1 - frames * period))
                moved.append((count, time))
            points = moved + points[-1:]
        baseline = max(1, len(points) // 4)
        slopes = []
        for (count0, time0), (count1, time1) in zip(points, points[baseline:]):
            frames = (count1 - count0) % COUNTER_MODULUS
            elapsed = time1 - time0
            if frames and elapsed > 0.0 and (frames - 1) * self.frame_time <= elapsed:
                slopes.append(elapsed / frames)
        if len(slopes) < 3:
            return None
        return sorted(slopes)[len(slopes) // 4]


def read_stamps_ns(arrival_ns: int, count: int, frame_ns: int, period_ns: int,
                   after_ns: int | None = None) -> list[int]:
    """
    Stamp the frames of one read: when each was sampled, ns, oldest first.

    The PIC reads its ADC and then sends the frame (Appendix E), so the freshest
    frame was sampled one line frame time (``frame_ns``) before the read that
    brought it. The frames before it in the same read left the PIC one firmware
    period apart: the measured ``period_ns``, at least a line frame time. A read
    after a stall of the host holds a backlog; stamps that would fall at or
    before the previous read's freshest stamp (``after_ns``) are spread evenly
    between it and this read's freshest instead, so stamps always advance.

    Parameters
    ----------
    arrival_ns : int
        When the read returned, ns.
    count : int
        Frames in the read, >= 1.
    frame_ns, period_ns : int
        One frame on the line, and the firmware's measured frame period, ns.
    after_ns : int, optional
        The previous read's freshest stamp, ns (None for the first read; the driver keeps
        it across reconnects, so its stamps advance for the node's whole life).

    Returns
    -------
    list of int, shape (count,)
        Increasing stamps, ns.

    """
    spacing = max(frame_ns, period_ns)
    freshest = arrival_ns - frame_ns
    if after_ns is not None:
        freshest = max(freshest, after_ns + count)
    stamps = [freshest - (count - 1 - index) * spacing for index in range(count)]
    if after_ns is not None and stamps[0] <= after_ns:
        span = freshest - after_ns
        stamps = [after_ns + span * (index + 1) // count for index in range(count)]
    return stamps


class _Frame:
    """A frame as the gate judges it: stamp (s), contraction (m), count, v2 or not."""

    __slots__ = ("time", "value", "count", "counted", "repeat")

    def __init__(self, time_s: float, value: float, count: int, counted: bool):
        self.time, self.value, self.count, self.counted = time_s, value, count, counted
        self.repeat = False   # its counter repeated the last accepted one's


class PlausibilityGate:
    """
    Reject a contraction that moved faster than the muscle can since the last accepted one.

    The frame has no checksum: a corrupted digit can leave a well-formed frame
    (``A2495`` read as ``A2195``: 7.5 mm off). Such a value is not what the PIC
    measured, so it must not be published. A value is accepted when

        |x - x_last| <= max_rate * elapsed + tolerance

    with ``x_last`` the last accepted value and ``elapsed`` the frames since it
    (the v2 counter) times the measured frame period (``FramePeriod``): the
    time the frames took, whatever the baud, the firmware's loop delay and
    however late the host read them. In v1 (no counter) the frames received,
    or the time between the stamps if that is longer (lost frames are unseen).
    A repeated counter counts as the next frame, and so does the frame after
    it (a counter read one low must not double the next allowance).

    The allowance grows with every frame since the last accepted value, and a
    value that jumps and then stays is the sensor's truth: after
    ``JUMP_CONFIRMATIONS`` frames in a row, none credible against the last
    accepted value but each credible against the one before, the last of them
    is accepted (counted in ``jumps``, the jump in ``last_jump``). So on a
    steady frame stream the gate never withholds more than that many frames
    less one in a row, and one corrupted frame never looks like a jump.

    With nothing accepted yet (start, a new connection) a value is withheld
    until the next frame confirms it: otherwise one corrupted first frame
    would be published as a measurement. After a gap of more than
    ``CONFIRM_AFTER_LOST`` frames in the v2 counter (frames lost, or a
    corrupted counter) the allowance has grown with the gap: the first value
    after it, if credible, is held back, and the next frame is published only
    if it is credible against both it (one frame's allowance) and the last
    accepted value (or it continues ``JUMP_CONFIRMATIONS - 1`` consistent
    frames).

    Parameters
    ----------
    max_rate : float
        Fastest credible contraction rate, m/s (well above the muscle's).
    tolerance : float
        Allowance for noise and ADC steps between two frames, m.
    frame_time : float
        One frame on the line, s: the period until it is measured, and its floor.

    """

    def __init__(self, max_rate: float, tolerance: float, frame_time: float):
        for name, value in (("max_rate", max_rate), ("tolerance", tolerance),
                            ("frame_time", frame_time)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"plausibility gate {name} must be > 0, got {value!r}")
        self.max_rate = max_rate
        self.tolerance = tolerance
        self.timing = FramePeriod(frame_time)
        self.rejected = 0        # frames not published as implausible
        self.jumps = 0           # jumps accepted as the sensor's truth
        self.last_jump = 0.0     # m, the last of them (new value - last accepted value)
        self._received = 0       # frames since the start (v1's count)
        self._last: _Frame | None = None
        self._unconfirmed: _Frame | None = None   # nothing accepted yet
        self._held: _Frame | None = None          # first after lost frames
        self._candidates: list[_Frame] = []       # a jump in the making

    @property
    def period(self) -> float:
        """Return the measured frame period, s."""
        return self.timing.period

    def jump_report(self) -> str:
        """Return one line on the last jump accepted as the sensor's truth (for a WARN)."""
        return (f"sensor jump of {self.last_jump * 1e3:+.1f} mm accepted after "
                f"{JUMP_CONFIRMATIONS} consistent frames")

    def reset(self) -> None:
        """Forget the values and the period (a new connection: two frames must agree)."""
        self.timing.reset()
        self._received = 0
        self._last = self._unconfirmed = self._held = None
        self._candidates.clear()

    def accept_read(self, times: Sequence[float], contractions: Sequence[float],
                    counters: Sequence[int | None]) -> list[bool]:
        """
        Judge the frames of one read, in order; remember the credible ones.

        Parameters
        ----------
        times : sequence of float, shape (n,)
            Each frame's stamp, s.
        contractions : sequence of float, shape (n,)
            Each frame's contraction, m.
        counters : sequence of int or None, shape (n,)
            Each frame's v2 counter (modulo ``COUNTER_MODULUS``), None in v1.

        Returns
        -------
        list of bool, shape (n,)
            True for each frame credible enough to publish.

        """
        if not times:
            return []
        counted = counters[-1] is not None
        freshest = counters[-1] if counted else self._received + len(times) - 1
        self.timing.add_read(times[-1], freshest % COUNTER_MODULUS)
        verdicts = []
        for time_s, contraction, counter in zip(times, contractions, counters):
            count = self._received if counter is None else counter
            self._received += 1
            verdicts.append(self._judge(_Frame(time_s, contraction, count, counter is not None)))
        return verdicts

    def accept(self, time_s: float, contraction: float, counter: int | None = None) -> bool:
        """Judge a frame (stamp s, contraction m, v2 counter or None) read on its own."""
        return self.accept_read((time_s,), (contraction,), (counter,))[0]

    def _frames(self, last: _Frame, frame: _Frame) -> int:
        frames = (frame.count - last.count) % COUNTER_MODULUS - last.repeat
        return max(frames, 1)   # a repeated counter: a firmware restart, or a digit misread

    def _credible(self, last: _Frame, frame: _Frame, carried: bool = False) -> bool:
        frames = self._frames(last, frame)
        if carried:
            # no accepted value to lean on (a start): the frames counted between the two must
            # also fit on the line in the time between them, so a corrupted counter cannot
            # claim a long elapsed time
            carried_frames = max(frame.time - last.time, 0.0) / self.timing.frame_time
            frames = min(frames, int(carried_frames) + START_CARRY_SLACK)
        elapsed = frames * self.timing.period
        if not frame.counted:
            elapsed = max(elapsed, frame.time - last.time)
        return abs(frame.value - last.value) <= self.max_rate * elapsed + self.tolerance

    def _judge(self, frame: _Frame) -> bool:
        last = self._last
        # a repeated counter counts as the next frame (``_frames``): it is that frame read one
        # low, or it follows one read one high, so the frame after it is one frame later
        frame.repeat = last is not None and frame.counted and frame.count == last.count
        if last is None:
            confirmed = (self._unconfirmed is not None
                         and self._credible(self._unconfirmed, frame, carried=True))
            if self._unconfirmed is not None and not confirmed:
                self.rejected += 1     # the withheld value found no confirmation: never published
            self._unconfirmed = None if confirmed else frame
            if confirmed:
                self._last = frame
            return confirmed
        if self._held is not None:
            held, self._held = self._held, None
            if self._credible(last, frame) and self._credible(held, frame):
                self._last = frame
                return True
            self.rejected += 1         # the held value found no confirmation: never published
        if not self._credible(last, frame):
            return self._jump_candidate(last, frame)
        candidates = self._candidates
        # consistent frames before it confirm it as well as the next frame would
        confirmed = (len(candidates) >= JUMP_CONFIRMATIONS - 1
                     and self._credible(candidates[-1], frame))
        candidates.clear()
        if (frame.counted and self._frames(last, frame) > CONFIRM_AFTER_LOST + 1
                and not confirmed):
            self._held = frame         # a credible value waits for the next frame to confirm it
            return False
        self._last = frame
        return True

    def _jump_candidate(self, last: _Frame, frame: _Frame) -> bool:
        candidates = self._candidates
        if candidates and not self._credible(candidates[-1], frame):
            candidates.clear()
        candidates.append(frame)
        if len(candidates) < JUMP_CONFIRMATIONS:
            self.rejected += 1
            return False
        candidates.clear()
        self.jumps += 1
        self.last_jump = frame.value - last.value
        self._last = frame
        return True


@dataclass(frozen=True)
class JointSample:
    """One measured state in SI units; ``in_reach`` is False when the angle was clipped."""

    contraction: float       # m
    contraction_rate: float  # m/s
    elbow_angle: float       # rad
    elbow_rate: float        # rad/s
    in_reach: bool = True


class SensorConverter:
    """
    Millivolts at arrival times -> JointSample.

    A contraction the geometry cannot realise (a calibration that reads past
    the arm's reach) still publishes the measured contraction; the elbow angle
    is clipped to the nearest reachable one and ``in_reach`` says so.
    """

    def __init__(self, calibration: HallCalibration, geometry: ArmGeometry,
                 rate_cutoff_hz: float):
        self.calibration = calibration
        self.geometry = geometry
        self.rate_filter = RateFilter(rate_cutoff_hz)
        g = geometry
        # contraction at full extension (theta = pi) and full flexion (theta = 0)
        self._reach = (g.rest_length - (g.a + g.b), g.rest_length - abs(g.a - g.b))

    def reset(self) -> None:
        self.rate_filter.reset()

    def convert(self, time_s: float, millivolts: int) -> JointSample:
        contraction = float(self.calibration.contraction_for_millivolts(millivolts))
        rate = self.rate_filter.update(time_s, contraction)
        low, high = self._reach
        reachable = min(max(contraction, low), high)
        angle = self.geometry.angle_for_contraction(reachable)
        moment_arm = self.geometry.moment_arm(angle)
        # at full extension or flexion the moment arm vanishes and the angle rate is undefined
        elbow_rate = float(self.geometry.angle_rate(angle, rate)) if moment_arm > 1e-9 else 0.0
        return JointSample(contraction, rate, float(angle), elbow_rate,
                           in_reach=(reachable == contraction))
