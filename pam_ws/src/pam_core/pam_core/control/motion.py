"""
What the tracker aims at, as a function of its time: a plan of motions.

A :class:`Motion` is one stretch of desired contraction with its feedforward
(and learned input, if it learns): a hold, a periodic reference, a trajectory,
or the blend that leads from one into another. A :class:`Plan` is the motions
in the order they take over, each from its ``start`` (tracker time, s): the
motion active at ``t`` is the last one started by then. Plans are immutable;
a change (a live parameter set, a trajectory, a restart) is a new plan that
keeps what runs until the change's start and puts the new motions after it,
so a plan built off the sample path can be swapped in at any sample before
that start without a jump.

A blend (:func:`blend_motions`) is tabulated: from the running plan's desired
state at its start it crossfades into the target with the minimum-jerk weight
(``references.crossfade``: continuous in position, rate and acceleration), its
feedforward inverted along the blend (or crossfaded, for modes that are not an
inversion), and the target's learned input faded in with it. It runs
``references.LEAD_IN_TAIL`` s past its ramp and hands over to the target half
way through that tail, where both agree.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .feedforward import GRID_STEP, FeedforwardTable, make_feedforward
from .references import LEAD_IN_TAIL, Hold, Reference, Tabulated, crossfade, minimum_jerk

KINDS = ("hold", "reference", "trajectory", "blend", "hold_here")


@dataclass(frozen=True, eq=False)
class Blend:
    """How a blend motion fades the learned input: from ``source`` (a Plan) into ``target``."""

    source: "Plan"
    target: "Motion"
    start: float
    ramp: float

    def weight(self, t: float) -> float:
        """Minimum-jerk weight of the target at tracker time t, 0..1."""
        u = (t - self.start) / self.ramp
        if u <= 0.0:
            return 0.0
        if u >= 1.0:
            return 1.0
        return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


class Motion:
    """
    One stretch of what the tracker aims at.

    Parameters
    ----------
    start : float
        Tracker time from which it is the active motion, s.
    reference : Reference
        Desired contraction on the motion's own time axis (``t - origin``).
    feedforward : FeedforwardTable
        Command along it, on the same time axis, Pa.
    origin : float, optional
        Tracker time of the motion's t = 0, s (default ``start``).
    ilc : HarmonicIlc, optional
        The learned input of this motion (on its own time axis).
    kind : str
        One of ``KINDS``; 'hold_here' is a placeholder the tracker replaces by a
        hold of the contraction it measures at its (re)start.
    blend : Blend, optional
        For a blend: how its learned input fades from the running plan into the target.
    goal : object, optional
        The trajectory this motion executes (the supervisor's bookkeeping).
    end : float
        Tracker time at which a trajectory's last point is due, s (inf otherwise).
    window : float, optional
        A trajectory's learning window from its start, s: its learned input applies
        (tapered in and out) and its errors are recorded over it, and the iteration
        ends with it. Without it the learning is periodic (``ilc.period``).

    """

    __slots__ = ("start", "reference", "feedforward", "origin", "ilc", "kind", "blend", "goal",
                 "end", "window", "_iteration")

    def __init__(self, start: float, reference: Reference, feedforward: FeedforwardTable,
                 origin: float | None = None, ilc=None, kind: str = "reference",
                 blend: Blend | None = None, goal=None, end: float = math.inf,
                 window: float | None = None):
        if kind not in KINDS:
            raise ValueError(f"motion kind must be one of {', '.join(KINDS)}, got {kind!r}")
        self.start = float(start)
        self.reference = reference
        self.feedforward = feedforward
        self.origin = self.start if origin is None else float(origin)
        self.ilc = ilc
        self.kind = kind
        self.blend = blend
        self.goal = goal
        self.end = end
        self.window = window
        self._iteration = "waiting"      # a windowed learning: waiting -> recording -> closed

    def __repr__(self) -> str:
        return f"Motion({self.kind}, start={self.start:.4f}, {type(self.reference).__name__})"

    def state(self, t: float) -> tuple[float, float, float]:
        """Desired (x m, xdot m/s, xddot m/s^2) at tracker time t."""
        x, v, a = self.reference.sample(t - self.origin)
        return float(x), float(v), float(a)

    def sample(self, t):
        """Desired (x, xdot, xddot) arrays at tracker times ``t`` (array)."""
        return self.reference.sample(np.asarray(t, dtype=float) - self.origin)

    def feedforward_at(self, t: float) -> float:
        """Feedforward command at tracker time t, Pa."""
        return self.feedforward(t - self.origin)

    def feedforward_many(self, t) -> np.ndarray:
        return self.feedforward.many(np.asarray(t, dtype=float) - self.origin)

    def learned(self, t: float) -> float:
        """Learned input at tracker time t, Pa."""
        if self.blend is not None:
            w = self.blend.weight(t)
            return (1.0 - w) * self.blend.source.learned(t) + w * self.blend.target.learned(t)
        if self.ilc is None:
            return 0.0
        tau = t - self.origin
        if self.window is None:
            return self.ilc.correction(tau)
        if not 0.0 <= tau < self.window:
            return 0.0
        return window_taper(tau / self.window) * self.ilc.correction(tau)

    def record(self, t: float, error: float) -> None:
        """Give the motion's learning one error sample (m) at tracker time t."""
        if self.ilc is None or self.blend is not None:
            return
        tau = t - self.origin
        if self.window is None:
            self.ilc.record(tau, error)
        elif self._iteration != "closed":
            if tau >= self.window:          # the execution is over: learn from it
                self.ilc.close_period()
                self._iteration = "closed"
            elif tau >= 0.0:
                if self._iteration == "waiting":    # nothing of another execution mixes in
                    self.ilc.interrupt()
                    self._iteration = "recording"
                self.ilc.record(tau, error)

    def extent(self) -> tuple[float, float]:
        """(min, max) desired contraction of the motion, m."""
        return self.reference.extent()


TAPER = 0.1   # share of a learning window at each end over which the learned input fades


def window_taper(u: float) -> float:
    """Return the learned input's weight at ``u`` (0..1) of its window: 1 but near the ends."""
    edge = min(u, 1.0 - u) / TAPER
    if edge >= 1.0:
        return 1.0
    if edge <= 0.0:
        return 0.0
    return edge * edge * edge * (10.0 - 15.0 * edge + 6.0 * edge * edge)


class Plan:
    """
    Motions in the order they take over (see the module docstring).

    Parameters
    ----------
    motions : sequence of Motion
        Sorted by ``start``; the first one also answers times before its start.

    """

    __slots__ = ("motions",)

    def __init__(self, motions):
        motions = tuple(motions)
        if not motions:
            raise ValueError("a plan needs at least one motion")
        if any(b.start < a.start for a, b in zip(motions, motions[1:])):
            raise ValueError("a plan's motions must be in the order they start")
        self.motions = motions

    def __repr__(self) -> str:
        return f"Plan{self.motions!r}"

    def at(self, t: float) -> Motion:
        """Return the motion active at tracker time t."""
        motions = self.motions
        for i in range(len(motions) - 1, 0, -1):
            if t >= motions[i].start:
                return motions[i]
        return motions[0]

    @property
    def last(self) -> Motion:
        return self.motions[-1]

    def state(self, t: float) -> tuple[float, float, float]:
        return self.at(t).state(t)

    def learned(self, t: float) -> float:
        return self.at(t).learned(t)

    def _pieces(self, t: np.ndarray):
        """(motion, index mask) for each motion active somewhere in ``t``."""
        starts = np.array([m.start for m in self.motions])
        which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
        return [(m, which == i) for i, m in enumerate(self.motions) if np.any(which == i)]

    def sample(self, t):
        """Desired (x, xdot, xddot) arrays at tracker times ``t``."""
        t = np.asarray(t, dtype=float)
        out = [np.empty_like(t) for _ in range(3)]
        for motion, mask in self._pieces(t):
            for target, values in zip(out, motion.sample(t[mask])):
                target[mask] = values
        return tuple(out)

    def feedforward_many(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.empty_like(t)
        for motion, mask in self._pieces(t):
            out[mask] = motion.feedforward_many(t[mask])
        return out

    def until(self, t: float) -> tuple[Motion, ...]:
        """Return the motions that run before tracker time t (they start before it)."""
        kept = tuple(m for m in self.motions if m.start < t)
        return kept or self.motions[:1]

    def dropped_from(self, t: float) -> tuple[Motion, ...]:
        """Return the motions a change at tracker time t replaces (they start at or after it)."""
        return tuple(m for m in self.motions[1:] if m.start >= t)

    def then(self, t: float, *motions: Motion) -> "Plan":
        """Return this plan until tracker time t, then ``motions``."""
        return Plan(self.until(t) + motions)


def hold_motion(params, position: float, start: float, mode: str, max_pressure: float,
                goal=None) -> Motion:
    """
    Return a motion holding ``position`` (m) at rest from tracker time ``start``.

    Parameters
    ----------
    params : RigParams
        The controller's model (for the holding command).
    position : float
        Contraction, m.
    start : float
        Tracker time, s.
    mode : str
        Feedforward mode (``FEEDFORWARD_MODES``; 'thesis' cannot hold).
    max_pressure : float
        Pa.
    goal : object, optional
        The trajectory whose end this hold is (bookkeeping).

    """
    hold = Hold(period=None, position=float(position))
    return Motion(start, hold, make_feedforward(mode, params, hold, max_pressure), kind="hold",
                  goal=goal)


def blend_motions(source: Plan, target: Motion, start: float, ramp: float, params, mode: str,
                  max_pressure: float, feedforward: str = "invert") -> tuple[Motion, Motion]:
    """
    Return (blend, target from its hand-over): from ``source`` into ``target`` at ``start``.

    Parameters
    ----------
    source : Plan
        What runs now (the blend starts from its desired state at ``start``).
    target : Motion
        What to blend into (on tracker time; its own ``start`` is ignored).
    start : float
        Tracker time the blend begins, s.
    ramp : float
        Blend duration, s (> 0).
    params : RigParams
        The controller's model.
    mode : str
        Feedforward mode of the target.
    max_pressure : float
        Pa.
    feedforward : {'invert', 'crossfade', 'target'}
        The blend's feedforward: the mode's inversion along the blend (``nonlinear``),
        the source's and target's tables crossfaded (a change of mode), or the target's
        own table (a mode that is not an inversion, e.g. after a restart).

    """
    if not (math.isfinite(ramp) and ramp > 0.0):
        raise ValueError(f"blend ramp must be > 0 s, got {ramp!r}")
    span = ramp + LEAD_IN_TAIL
    tau = np.arange(int(math.ceil(span / GRID_STEP)) + 1) * GRID_STEP
    t = start + tau
    x, v, a = crossfade(source.sample(t), target.sample(t), ramp)(tau)
    reference = Tabulated.of(GRID_STEP, x, v, a)
    if feedforward == "invert":
        table = make_feedforward(mode, params, reference, max_pressure)
    else:
        ff_target = target.feedforward_many(t)
        if feedforward == "crossfade":
            b = minimum_jerk(tau / ramp, ramp)[0]
            ff_target = source.feedforward_many(t) + b * (ff_target - source.feedforward_many(t))
        elif feedforward != "target":
            raise ValueError(f"blend feedforward must be invert, crossfade or target, "
                             f"got {feedforward!r}")
        table = FeedforwardTable(tau, np.clip(ff_target, 0.0, max_pressure), None)
    blend = Motion(start, reference, table, kind="blend",
                   blend=Blend(source, target, start, ramp), goal=target.goal)
    handover = Motion(start + ramp + 0.5 * LEAD_IN_TAIL, target.reference, target.feedforward,
                      origin=target.origin, ilc=target.ilc, kind=target.kind, goal=target.goal,
                      end=target.end)
    return blend, handover
