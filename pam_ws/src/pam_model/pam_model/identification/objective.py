"""The fit's objective: every window's residuals and their Jacobian from one integration."""

from __future__ import annotations

import multiprocessing
import os
import signal
import weakref

import numpy as np

from pam_model.identification.lanes import LaneModel, ReadingBias, regulator_step
from pam_model.identification.recording import Prepared
from pam_model.identification.space import ParameterSpace
from pam_model.identification.windows import Windows
from pam_model.muscle import ARRAY_MATH
from pam_model.params import RigParams

MIN_SPLIT_WINDOWS = 4  # windows per process below which one process integrates them all


class Helper:
    """A forked process that integrates one half of the windows (``Objective._predict``)."""

    def __init__(self, objective):
        context = multiprocessing.get_context("fork")
        self._conn, child = context.Pipe()
        # forked: the objective is inherited, not pickled
        self._process = context.Process(
            target=_serve, args=(child, objective, self._conn), daemon=True,
            name="identification"
        )
        self._process.start()
        child.close()
        weakref.finalize(self, Helper._end, self._conn, self._process)

    @staticmethod
    def available() -> bool:
        """Return True where a second process can help: fork exists and 2 cores are ours."""
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:
            cores = os.cpu_count() or 1
        return cores >= 2 and "fork" in multiprocessing.get_all_start_methods()

    def send(self, work) -> None:
        """Send q columns (an array) to integrate, or (function, arguments) to call."""
        try:
            self._conn.send(work)
        except (OSError, EOFError):
            pass  # receive() answers None

    def receive(self):
        """Return the helper's answer, or None when it is gone (the caller does its part)."""
        try:
            answer = self._conn.recv()
        except (OSError, EOFError):
            return None
        if isinstance(answer, BaseException):
            raise answer
        return answer

    def close(self) -> None:
        self._end(self._conn, self._process)

    @staticmethod
    def _end(conn, process) -> None:
        if conn.closed:
            return
        try:
            conn.send(None)
        except (OSError, EOFError):
            pass
        process.join(timeout=5.0)
        if process.is_alive():
            process.kill()
            process.join()
        conn.close()


def _serve(conn, objective, parent_end=None) -> None:
    """Answer work (``Helper.send``) until None: the helper's loop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the fitting process's to handle
    if parent_end is not None:
        # the fork copied the fitting process's end too: closed here, so that a fitting
        # process killed outright gives this loop an EOF (not an orphan waiting for work)
        parent_end.close()
    while True:
        try:
            q_columns = conn.recv()
        except (OSError, EOFError):
            return
        if q_columns is None:
            return
        try:
            if isinstance(q_columns, tuple):  # (function, arguments): any other work
                answer = q_columns[0](*q_columns[1])
            else:
                answer = objective._predict(q_columns)
        except Exception as exc:  # noqa: BLE001 - raised again in the fitting process
            answer = exc
        conn.send(answer)


class Objective:
    """
    Residuals and their finite-difference Jacobian from one lane-vectorised integration.

    With ``processes`` 2 the windows are split in halves, one integrated by a forked
    helper process (``Helper``) while this one integrates the other; ``close`` ends it.
    """

    def __init__(
        self,
        space: ParameterSpace,
        prepared: list[Prepared],
        windows: Windows,
        bias,
        fd_step: float = 1e-3,
        processes: int = 1,
    ):
        self.space = space
        self.prepared = prepared
        self.w = windows
        # the ADC's mean reading error (a ``ReadingBias``; a float: that constant)
        self.bias = bias if isinstance(bias, ReadingBias) else ReadingBias.constant(bias)
        self.fd_step = fd_step
        self.evaluations = 0
        self.free = np.ones(len(space.names), bool)
        self.q_fixed = np.zeros(len(space.names))
        self._cache = None  # (q_free, residual, jacobian)
        self._regulator = [space.index[k] for k in ("time_constant", "slew_rate", "dead_time")]
        self._helper = None
        self._local = self
        count = len(windows.start)
        if processes > 1 and count >= 2 * MIN_SPLIT_WINDOWS and Helper.available():
            first = np.arange(count) < count // 2
            self._helper = Helper(Objective(space, prepared, windows.subset(first), bias))
            self._local = Objective(space, prepared, windows.subset(~first), bias)

    @property
    def helper(self):
        """Return the helper process (``Helper``) or None."""
        return self._helper

    def close(self) -> None:
        """End the helper process, if any."""
        if self._helper is not None:
            self._helper.close()
            self._helper = None
            self._local = self

    def set_free(self, free: np.ndarray, q_fixed: np.ndarray) -> None:
        free, q_fixed = np.asarray(free, bool), np.asarray(q_fixed, float)
        if not (np.array_equal(free, self.free) and np.array_equal(q_fixed, self.q_fixed)):
            self._cache = None
        self.free = free.copy()
        self.q_fixed = q_fixed.copy()

    def full_q(self, q_free: np.ndarray) -> np.ndarray:
        q = self.q_fixed.copy()
        q[self.free] = q_free
        return q

    def residuals(self, q_free: np.ndarray) -> np.ndarray:
        """Return the residual of every sample, m, at the free coordinates ``q_free``."""
        return self._evaluate(np.asarray(q_free, float))[0]

    def jacobian(self, q_free: np.ndarray) -> np.ndarray:
        """Return d residuals / d q_free (forward differences)."""
        return self._evaluate(np.asarray(q_free, float))[1]

    def _evaluate(self, q_free: np.ndarray):
        # the Jacobian's columns with the residuals: trf asks for it at nearly every point it
        # evaluates, and one integration of all columns costs less than two of fewer
        if self._cache is not None and np.array_equal(self._cache[0], q_free):
            return self._cache[1], self._cache[2]
        q = self.full_q(q_free)
        space = self.space
        free_idx = np.nonzero(self.free)[0]
        sim_cols = [j for j in free_idx if space.simulated[j]]
        # columns: the nominal point, then a forward (at the upper bound: backward) step each
        deltas = []
        columns = [q]
        for j in sim_cols:
            d = self.fd_step if q[j] + self.fd_step <= space.q_upper[j] else -self.fd_step
            qj = q.copy()
            qj[j] += d
            columns.append(qj)
            deltas.append(d)
        y = self._predict_split(np.array(columns))  # (n_columns, n_res)
        zero = space.value(space.theta(q), "sensor_zero")
        read = y + zero  # the true reading of each column; the ADC's bias depends on it
        predicted = read + self.bias(read)
        residual = predicted[0] - self.w.res_measured
        jac = np.empty((len(residual), len(free_idx)))
        col = 1
        for i, j in enumerate(free_idx):
            if space.simulated[j]:
                jac[:, i] = (predicted[col] - predicted[0]) / deltas[col - 1]
                col += 1
            else:  # sensor zero: adds to the prediction
                jac[:, i] = space.reference[j] * (1.0 + self.bias.slope(read[0]))
        self.evaluations += 1
        self._cache = (q_free.copy(), residual, jac)
        return residual, jac

    def _predict_split(self, q_columns: np.ndarray) -> np.ndarray:
        """Return ``_predict`` over every window, the first half by the helper if there is one."""
        if self._helper is None:
            return self._predict(q_columns)
        self._helper.send(q_columns)
        mine = self._local._predict(q_columns)
        theirs = self._helper.receive()
        if theirs is None:  # the helper is gone: its half here
            self._helper = None
            theirs = Objective(
                self.space, self.prepared, self.w.subset(np.arange(len(self.w.start))
                                                         < len(self.w.start) // 2), self.bias
            )._predict(q_columns)
        return np.concatenate([theirs, mine], axis=1)

    def _predict(self, q_columns: np.ndarray) -> np.ndarray:
        """
        Return the simulated contraction at every residual's time per column of q.

        Parameters
        ----------
        q_columns : array (n_columns, n_q)
            Normalised coordinates, one set per column (the point and its perturbations).

        Returns
        -------
        array (n_columns, n_res)

        """
        space, w = self.space, self.w
        n_cols, n_win = len(q_columns), len(w.start)
        theta_cols = space.theta(q_columns)  # (n_cols, n_q)
        lanes = n_win * n_cols
        theta = np.repeat(theta_cols[None, :, :], n_win, axis=0).reshape(lanes, -1)  # window-major
        payloads = np.repeat(w.payload, n_cols)
        model = LaneModel(space, theta, payloads)
        geometry = space.base.geometry
        zero = space.value(theta_cols[0], "sensor_zero")
        # initial state: measured contraction (less the sensor zero and the ADC bias) and slope
        x0 = np.repeat(w.x0, n_cols)
        x0 = np.clip(x0 - zero - self.bias(x0), *_contraction_range(space.base))
        theta0 = np.asarray(geometry.angle_for_contraction(x0), float)
        omega0 = np.asarray(geometry.angle_rate(theta0, np.repeat(w.v0, n_cols)), float)
        # the pressure depends on the regulator's quantities only: once per distinct set of them
        regulator = theta_cols[:, self._regulator]
        distinct, which = np.unique(regulator, axis=0, return_inverse=True)
        n_reg = len(distinct)
        pressure, pressure_rate = self._pressures(
            np.repeat(w.start, n_reg),
            np.repeat(w.recording, n_reg),
            np.tile(distinct[:, 0], n_win),
            np.tile(distinct[:, 1], n_win),
            np.tile(distinct[:, 2], n_win),
        )
        spread = (np.arange(n_win)[:, None] * n_reg + np.ravel(which)[None, :]).ravel()
        h, n = w.step, w.steps
        f = model.arm_derivatives
        th, om = theta0, omega0
        thetas = np.empty((n + 1, lanes))
        thetas[0] = th
        # (2n + 1, lanes) each, at once
        terms = model.pressure_terms(pressure[:, spread], pressure_rate[:, spread])
        with np.errstate(all="ignore"):
            for k in range(n):  # RK4 on the arm, the pressure terms given at the stage times
                t0 = tuple(a[2 * k] for a in terms)
                t1 = tuple(a[2 * k + 1] for a in terms)
                t2 = tuple(a[2 * k + 2] for a in terms)
                k1t, k1w = f(th, om, t0)
                k2t, k2w = f(th + 0.5 * h * k1t, om + 0.5 * h * k1w, t1)
                k3t, k3w = f(th + 0.5 * h * k2t, om + 0.5 * h * k2w, t1)
                k4t, k4w = f(th + h * k3t, om + h * k3w, t2)
                th = th + h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
                om = om + h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
                thetas[k + 1] = th
            x = model.kinematics(thetas, ARRAY_MATH)[0]
        x = np.where(np.isfinite(x), x, 1.0)  # a diverged lane: a huge residual, never NaN
        lane = w.res_window[None, :] * n_cols + np.arange(n_cols)[:, None]
        k, frac = w.res_k[None, :], w.res_frac[None, :]
        return x[k, lane] * (1.0 - frac) + x[k + 1, lane] * frac

    def _pressures(self, starts, recording_of, tau, slew, dead):
        """
        Muscle pressure and its rate at every half step of every lane: (2 n + 1, lanes) each.

        The regulator is integrated exactly (``regulator_step``) through the zero-order-held,
        delayed command: in each half step the command in force at its start, then from the
        first setpoint change inside it the mean of the rest (exact for one change per half step).
        """
        w = self.w
        half = 0.5 * w.step
        times = starts[None, :] + half * np.arange(2 * w.steps + 1)[:, None] - dead[None, :]
        at_start = np.empty_like(times)
        first_change = np.empty_like(times)
        integral = np.empty_like(times)
        for r, prep in enumerate(self.prepared):
            cols = recording_of == r
            if not np.any(cols):
                continue
            tr = times[:, cols]
            at_start[:, cols] = prep.command_at(tr)
            j = np.searchsorted(prep.event_t, tr, side="right")
            first_change[:, cols] = prep.event_t[np.minimum(j, len(prep.event_t) - 1)]
            integral[:, cols] = prep.command_integral(tr)
        p_max = self.space.base.valve.max_pressure
        change = np.minimum(first_change[:-1], times[1:])  # (2n, lanes)
        before = change - times[:-1]
        rest = times[1:] - change
        with np.errstate(invalid="ignore", divide="ignore"):
            rest_mean = np.where(
                rest > 1e-12,
                (integral[1:] - (integral[:-1] + at_start[:-1] * before))
                / np.maximum(rest, 1e-12),
                at_start[:-1],
            )
        rest_mean = np.clip(rest_mean, 0.0, p_max)
        start_pressure = self._initial_pressure(starts, recording_of, tau, dead)
        pressure = np.empty_like(times)
        pressure[0] = start_pressure
        p = start_pressure
        for i in range(2 * w.steps):
            p = regulator_step(p, at_start[i], before[i], tau, slew)
            p = regulator_step(p, rest_mean[i], rest[i], tau, slew)
            pressure[i + 1] = p
        rate = np.clip((at_start - pressure) / tau, -slew, slew)
        return pressure, rate

    def _initial_pressure(self, starts, recording_of, tau, dead) -> np.ndarray:
        """
        Return the regulator pressure (Pa) at each lane's start.

        The command through the linear lag; the burn-in absorbs the rest.
        """
        ages = np.arange(0.0, 0.6, 2e-3)
        out = np.empty(len(starts))
        for r, prep in enumerate(self.prepared):
            cols = np.nonzero(recording_of == r)[0]
            if len(cols) == 0:
                continue
            u = prep.command_at(
                starts[cols, None] - dead[cols, None] - ages[None, :]
            )  # (lanes, ages)
            weights = np.exp(-ages[None, :] / tau[cols, None])
            out[cols] = np.sum(weights * u, axis=1) / np.sum(weights, axis=1)
        return out


def _contraction_range(p: RigParams) -> tuple[float, float]:
    g = p.geometry
    return g.rest_length - (g.a + g.b) + 1e-6, g.rest_length - abs(g.a - g.b) - 1e-6
