"""Free-run simulation of a recording with a parameter set (the held-out error, the plots)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pam_model.identification.lanes import ReadingBias, reading_bias
from pam_model.identification.recording import Prepared, Recording, prepare, quantise_command
from pam_model.params import RigParams
from pam_model.simulate import simulate

HELD_OUT_SETTLE = 2.0  # s simulated from rest before the held-out part


def rms(values: np.ndarray) -> float:
    """Return the root mean square of ``values`` (nan for none)."""
    return float(np.sqrt(np.mean(values**2))) if len(values) else float("nan")


@dataclass
class SimulatedRun:
    """A free-run simulation of a recording's samples in [start, end) (s, m, Pa)."""

    t: np.ndarray
    predicted: np.ndarray  # the simulated measurement: x + sensor_zero + ADC's bias
    measured: np.ndarray
    pressure: np.ndarray  # simulated muscle pressure at the sample times
    command: np.ndarray  # quantised, delayed command in force at the sample times
    usable: np.ndarray  # bool: not in or just after an unsure stretch of the command

    @property
    def rms(self) -> float:
        """Return the RMS error (m) over the usable samples."""
        return rms((self.predicted - self.measured)[self.usable])


def simulate_recording(
    p: RigParams,
    rec: Recording,
    start: float,
    end: float,
    dead_time: float = 0.0,
    sensor_zero: float = 0.0,
    base: RigParams | None = None,
    settle: float = HELD_OUT_SETTLE,
) -> SimulatedRun:
    """
    Free-run simulation of ``rec`` with ``p`` over [start, end) s, from rest ``settle`` s ahead.

    The recorded setpoints are quantised to taps with ``base``'s valve chain (the one
    the recording was made with; default ``p``'s) and delayed by ``dead_time`` s; the
    prediction adds ``sensor_zero`` and the ADC's mean reading error (``reading_bias`` of
    ``base`` with the recording's noise).
    """
    base = base or p
    prep = prepare(rec.checked(), base)
    bias = reading_bias(base, noise_floor([prep.rec], [prep.quasi_static]))
    return _simulate_prepared(p, prep, dead_time, sensor_zero, bias, start, end, settle)


def _simulate_prepared(
    p, prep: Prepared, dead_time, sensor_zero, bias, start, end, settle=HELD_OUT_SETTLE
) -> SimulatedRun:
    rec = prep.rec
    rows = np.nonzero((rec.t >= start) & (rec.t < end))[0]
    if len(rows) == 0:
        empty = np.empty(0)
        return SimulatedRun(empty, empty, empty, empty, empty, np.empty(0, bool))
    t_begin = rec.t[rows[0]] - settle
    t_end = rec.t[rows[-1]] + 1e-3
    # grid: 2 ms plus every command change (after the dead time): the zero-order hold is exact
    events = prep.event_t[:-1] + dead_time
    events = events[(events > t_begin) & (events < t_end)]
    grid = np.unique(np.concatenate([np.arange(t_begin, t_end, 2e-3), events, [t_end]]))
    grid = grid[np.concatenate([[True], np.diff(grid) > 1e-7])]
    command = prep.command_at(grid - dead_time + 1e-9)
    result = simulate(
        p, grid - grid[0], command, initial_pressure=float(command[0]), max_substep=2e-3
    )
    times = rec.t[rows]
    read = np.interp(times, grid, result.contraction) + sensor_zero
    bias = bias if isinstance(bias, ReadingBias) else ReadingBias.constant(bias)
    predicted = read + bias(read)
    return SimulatedRun(
        times,
        predicted,
        rec.contraction[rows],
        np.interp(times, grid, result.pressure),
        prep.command_at(times - dead_time),
        ~prep.timeline.disturbed(times),
    )


def held_out_error(prepared, params, base, dead, zero, bias, helper=None):
    """Return (RMS fitted, RMS default, samples) over the held-out parts (default by helper)."""
    errors, errors_default = [], []
    for prep in prepared:
        start, end = prep.rec.held_out
        default_args = (base, prep, 0.0, 0.0, bias, start, end)
        if helper is not None:
            helper.send((_simulate_prepared, default_args))
        fitted = _simulate_prepared(params, prep, dead, zero, bias, start, end)
        default = helper.receive() if helper is not None else None
        if default is None:
            default = _simulate_prepared(*default_args)
        clean = fitted.usable
        errors.append((fitted.predicted - fitted.measured)[clean])
        errors_default.append((default.predicted - default.measured)[clean])
    e, e0 = np.concatenate(errors), np.concatenate(errors_default)
    return rms(e), rms(e0), len(e)


def noise_floor(recordings, quasi_static) -> float:
    """
    Measurement noise std, m, from second differences of the quasi-static samples.

    For white noise of std sigma, ``x[k+1] - 2 x[k] + x[k-1]`` has variance ``6 sigma^2``;
    on quasi-static samples the signal adds almost nothing to it.
    """
    parts = []
    for rec, quasi in zip(recordings, quasi_static):
        x = rec.contraction
        d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
        keep = quasi[1:-1] & quasi[2:] & quasi[:-2]
        parts.append(d2[keep])
    d2 = np.concatenate(parts) if parts else np.empty(0)
    return float(np.sqrt(np.mean(d2**2) / 6.0)) if len(d2) > 10 else float("nan")


def simulated_recording(true: RigParams, plan, base: RigParams, dead_time: float,
                        noise_std: float, seed: int, payload: float = 0.0):
    """
    Return a ``Recording`` of ``plan`` made on a rig ``true`` as the rig makes one, and its run.

    The plan's setpoints, tap-quantised, delayed by ``dead_time`` s, through
    ``pam_model.simulate`` at 1 kHz with ``noise_std`` V of Hall noise and the ADC (seed
    ``seed``), sampled at 500 Hz and converted with ``base``'s Hall zero (as a driver
    with ``base`` reads it). For tests and the coverage benchmark: no DDS.

    Parameters
    ----------
    true : RigParams
        The rig simulated.
    plan : pam_model.excitation.ExcitationPlan
        The schedule (its segments name the held-out part).
    base : RigParams
        The set whose Hall zero converts the readings.
    dead_time : float
        s from a setpoint's receipt to the valve.
    noise_std : float
        V, the Hall sensor's noise.
    seed : int
        Of the noise.
    payload : float
        kg at the tip.

    Returns
    -------
    (Recording, pam_model.simulate result)

    """
    t = np.arange(0.0, plan.duration, 1e-3)
    quantised = quantise_command(true, plan.pressure)
    index = np.floor((t - dead_time) * plan.rate + 1e-9).astype(int)
    command = np.where(index >= 0, quantised[np.clip(index, 0, len(quantised) - 1)], 0.0)
    run = simulate(
        true, t, command, initial_pressure=0.0, payload=payload, noise_std=noise_std, seed=seed
    )
    # the driver converts the millivolts with the base set's calibration: a different zero shows
    offset = base.hall.coefficients[0] - true.hall.coefficients[0]
    segments = tuple((s.name, s.kind, s.start, s.end) for s in plan.segments)
    rec = Recording(
        command_t=plan.t,
        command=plan.pressure,
        t=t[::2],
        contraction=run.measured_contraction[::2] + offset,
        payload=payload,
        held_out=plan.held_out if segments else None,
        segments=segments,
        name="simulated",
    )
    return rec, run
