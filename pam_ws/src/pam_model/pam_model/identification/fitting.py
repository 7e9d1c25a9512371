"""
The fit: least squares over the windows, what the data cannot tell fixed, the estimates.

``fit`` is the entry point (the package docstring says the method); ``_Fit`` holds one
fit's state through its stages.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.optimize import least_squares

from pam_model.identification.lanes import reading_bias
from pam_model.identification.objective import Objective
from pam_model.identification.recording import (
    LATE, LATE_RECOVERY, TIMING_TOLERANCE, Recording, RecordingError, prepare,
)
from pam_model.identification.report import Estimate, IdentificationResult
from pam_model.identification.simulation import held_out_error, noise_floor, rms
from pam_model.identification.space import ParameterSpace
from pam_model.identification.uncertainty import Covariance, combinations, window_covariance
from pam_model.identification.windows import BURN_IN, SEARCH_STEP, STEP, WINDOW, cut_windows
from pam_model.muscle import BAR
from pam_model.params import ParamsError, RigParams

# 95 % half-width, in units of the reference magnitude, above which a quantity is not identifiable
THRESHOLD = 0.25
PASSES = 6  # fit, then fix what the data cannot tell and fit again, at most this often
OUTLIER = 3.0   # a window whose residual RMS is this many times the median window's is left out


def fit(
    recordings,
    base: RigParams,
    name: str = "identified",
    description: str = "",
    window: float = WINDOW,
    burn_in: float = BURN_IN,
    step: float = STEP,
    threshold: float = THRESHOLD,
    max_evaluations: int = 40,
    log=None,
    processes: int = 2,
    search_step: float = SEARCH_STEP,
) -> IdentificationResult:
    """
    Fit a full parameter set to ``recordings`` starting from ``base`` (package docstring).

    Parameters
    ----------
    recordings : Recording or list of Recording
        The runs (one per payload, say), each checked (``Recording.checked``).
    base : RigParams
        The default set: the start, what an unidentifiable quantity keeps, and the
        valve chain and Hall calibration the recordings were made with.
    window, burn_in, step : float
        s: residual window, simulated lead-in before it, RK4 step of the last pass.
    search_step : float
        s, RK4 step of the passes before it (that find what the data tell); the last
        pass, from their optimum, refines at ``step`` (none when ``search_step <= step``).
    threshold : float
        95 % half-width, in units of each quantity's reference magnitude, above which
        the data do not identify it.
    max_evaluations : int
        Bound on least_squares' function evaluations per pass.
    log : callable, optional
        Called with progress lines.
    processes : int
        1, or 2: the windows are integrated in two processes (where there are 2 cores).
    name, description : str
        The fitted set's name and description (in its params file).

    Returns
    -------
    IdentificationResult
        The fitted set, the estimates with their intervals, the errors and notes.

    Raises
    ------
    RecordingError
        For recordings the fit cannot use.

    """
    started = time.perf_counter()
    if isinstance(recordings, Recording):
        recordings = [recordings]
    recordings = [r.checked() for r in recordings]
    if not recordings:
        raise RecordingError("no recordings")
    run = _Fit(recordings, base, window, burn_in, max(step, search_step),
               log or (lambda _text: None), processes)
    try:
        run.start()
        run.passes(threshold, max_evaluations)
        if search_step > step:
            run.refine(step, max_evaluations)
        result = run.result(name, description, threshold)
    finally:
        run.objective.close()
    result.seconds = time.perf_counter() - started
    return result


class _Fit:
    """One fit's state: the space, the windows, the objective, what is free and where."""

    def __init__(self, recordings, base, window, burn_in, step, log, processes):
        self.recordings, self.base, self.log, self.processes = recordings, base, log, processes
        self.space = ParameterSpace(base)
        self.prepared = [prepare(r, base) for r in recordings]
        self.window, self.burn_in = window, burn_in
        self.windows = cut_windows(self.prepared, window, burn_in, step)
        self.kept = None  # windows kept after the outliers are left out (None: all)
        # every window the run has, before late samples and outliers are left out
        self.all_windows = cut_windows(self.prepared, window, burn_in, step, leave_out=False)
        # the ADC's mean reading error where each reading is, with the noise the run shows
        quasi_static = [p.quasi_static for p in self.prepared]
        self.bias = reading_bias(base, noise_floor(recordings, quasi_static))
        n_q = len(self.space.names)
        self.free = np.ones(n_q, bool)
        self.q = np.zeros(n_q)
        self.dropped: dict[int, str] = {}
        self.marginal_ci: dict[int, float] = {}
        self.notes: list[str] = []
        self.correlation_time = 1.0
        uncovered = _uncovered(self.space, self.prepared)
        self.space.set_covered(set(self.space.coverage) - set(uncovered))
        for key, reason in uncovered.items():
            j = self.space.index[key]
            self.free[j] = False
            self.dropped[j] = reason + "; the map there follows the default's shape"
            log(f"fit: {key} not identifiable ({self.dropped[j]})")
        # after set_covered: a helper process forks with the space as it is now
        self.objective = self._objective()
        self.evaluations = 0  # of the objectives replaced

    def _objective(self) -> Objective:
        return Objective(self.space, self.prepared, self.windows, self.bias,
                         processes=self.processes)

    def renew_objective(self) -> None:
        """Replace the objective by one over the current windows (its evaluations counted)."""
        self.evaluations += self.objective.evaluations
        self.objective.close()
        self.objective = self._objective()

    def evaluate(self) -> None:
        """Residuals and Jacobian at the current point with the current free set."""
        self.objective.set_free(self.free, self.q)
        q_free = self.q[self.free]
        self.residual = self.objective.residuals(q_free)
        self.jac = self.objective.jacobian(q_free)

    def start(self) -> None:
        """Evaluate the default set: the start and the comparison."""
        self.objective.set_free(self.free, self.q)
        residual = self.objective.residuals(self.q[self.free])
        self.training_rms_default = rms(residual)
        self.log(
            f"fit: {len(self.recordings)} recording(s), {len(self.windows.start)} windows, "
            f"{len(residual)} samples; "
            f"default set: training RMS {self.training_rms_default * 1e3:.3f} mm"
        )
        # stop when a step gains less than half a noise variance of the sum of squares: a move
        # well inside the confidence interval of even the least determined direction
        self.ftol = max(1e-7, 0.5 / len(residual))

    def least_squares(self, max_evaluations: int):
        """One least-squares pass over the free quantities from the current point."""
        space, objective, free = self.space, self.objective, self.free
        objective.set_free(free, self.q)
        # optimised as q + 1: trf's first trust radius is |x0|, ~0 at the default itself
        result = least_squares(
            lambda x: objective.residuals(x - 1.0),
            self.q[free] + 1.0,
            jac=lambda x: objective.jacobian(x - 1.0),
            bounds=(space.q_lower[free] + 1.0, space.q_upper[free] + 1.0),
            method="trf", x_scale="jac", ftol=self.ftol, xtol=1e-5, gtol=1e-8,
            max_nfev=max_evaluations,
        )
        self.q[free] = result.x - 1.0
        self.evaluate()
        return result

    def leave_out_outliers(self) -> None:
        """Drop the windows the model cannot follow (after the first pass) and re-evaluate."""
        windows = self.windows
        outliers = _outlier_windows(self.residual, windows.res_window, len(windows.start))
        if not np.any(outliers) or np.all(outliers):
            return
        self.kept = ~outliers
        self.windows = windows.subset(self.kept)
        self.renew_objective()
        self.evaluate()
        self.notes.append(f"{int(np.count_nonzero(outliers))} of {len(outliers)} windows left "
                          f"out: their residual was over {OUTLIER:g}x the median window's "
                          "(a disturbed source?)")
        self.log(f"fit: {self.notes[-1]}")

    def sigma2(self) -> float:
        """Residual variance per sample, inflated by the residuals' correlation time."""
        dof = max(len(self.residual) - int(self.free.sum()), 1)
        return float(self.residual @ self.residual) / dof * self.correlation_time

    def passes(self, threshold: float, max_evaluations: int) -> None:
        """Fit; fix what the data cannot tell at its default; fit again until all is told."""
        for attempt in range(PASSES):
            idx = np.nonzero(self.free)[0]
            result = self.least_squares(max_evaluations)
            if attempt == 0:
                self.leave_out_outliers()
            self.log(
                f"fit: pass {attempt + 1}, {len(idx)} free, "
                f"training RMS {rms(self.residual) * 1e3:.4f} mm "
                f"({result.nfev} evaluations, {result.message})"
            )
            self.correlation_time = _correlation_time(self.residual, self.windows.res_window)
            newly = _unidentifiable(self.jac, idx, self.space, self.sigma2(), threshold,
                                    self.marginal_ci)
            if not newly:
                break
            for j, reason in newly.items():
                self.dropped[j] = reason
                self.free[j] = False
                self.q[j] = 0.0  # not identifiable: the default
                self.log(f"fit: {self.space.names[j]} not identifiable ({reason}); "
                         "kept at its default")
        if self.jac.shape[1] != int(self.free.sum()):  # the last pass fixed more: once more
            self.evaluate()

    def refine(self, step: float, max_evaluations: int) -> None:
        """One more pass over the same free quantities and windows at the RK4 ``step``."""
        windows = cut_windows(self.prepared, self.window, self.burn_in, step)
        self.windows = windows.subset(self.kept) if self.kept is not None else windows
        self.renew_objective()
        result = self.least_squares(max_evaluations)
        self.correlation_time = _correlation_time(self.residual, self.windows.res_window)
        self.log(f"fit: refined at a {step * 1e3:g} ms step, training RMS "
                 f"{rms(self.residual) * 1e3:.4f} mm ({result.nfev} evaluations)")

    def estimates(self, cov: Covariance, combos: list, threshold: float) -> list:
        """
        Return one ``Estimate`` per quantity: its value, 95 % half-width and status.

        Identified only when the run determines it alone: not a member of a combination
        and its half-width at most ``threshold`` of its value (of its reference magnitude
        for a quantity measured absolutely, the static map's knots).
        """
        space, q, free = self.space, self.q, self.free
        idx = np.nonzero(free)[0]
        theta = space.theta(q)
        member = {name: c for c in combos for name in c.members}
        out = []
        for j, quantity in enumerate(space.quantities):
            common = dict(name=quantity.name, unit=quantity.unit, display=quantity.display,
                          default=float(space.default[j]), description=quantity.description)
            if not free[j]:
                value = (space.knot_value(theta, quantity.name) if quantity.name in space.coverage
                         else float(space.default[j]))
                out.append(Estimate(**common, value=value,
                                    ci=self.marginal_ci.get(j, math.inf) * space.reference[j],
                                    identifiable=False, reason=self.dropped.get(j, ""),
                                    status="fixed"))
                continue
            i = int(np.nonzero(idx == j)[0][0])
            ci = cov.quantile * math.sqrt(max(cov.matrix[i, i], 0.0)) * space.reference[j]
            value = float(theta[j])
            at_bound = bool(min(q[j] - space.q_lower[j], space.q_upper[j] - q[j]) < 1e-6)
            scale = space.reference[j] if quantity.absolute else abs(value)
            status, reason = "identified", "at a bound" if at_bound else ""
            if quantity.name in member:
                c = member[quantity.name]
                others = ", ".join(n for n in c.members if n != quantity.name)
                status = "combination"
                reason = (f"not separately identifiable: moves with {others} (the run determines "
                          f"their ratios, condition index {c.condition:.0f}); {c.split_by} "
                          "splits them")
            elif ci > threshold * scale:
                status = "imprecise"
                reason = (f"its 95 % interval is wider than {threshold:.0%} of "
                          f"{'its reference' if quantity.absolute else 'its value'}: "
                          "bounded, not determined")
            out.append(Estimate(**common, value=value, ci=ci, identifiable=status == "identified",
                                reason=reason, at_bound=at_bound, status=status))
        return out

    def correlations(self, cov: np.ndarray) -> dict:
        """(name, name) -> correlation of the free quantities with |r| >= 0.9."""
        idx = np.nonzero(self.free)[0]
        std = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        corr = cov / np.outer(std, std)
        out = {}
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                if abs(corr[a, b]) >= 0.9:
                    out[(self.space.names[idx[a]], self.space.names[idx[b]])] = float(corr[a, b])
        return out

    def result(self, name: str, description: str, threshold: float) -> IdentificationResult:
        """Return the fitted set, its estimates, errors and notes (the caller sets ``seconds``)."""
        space = self.space
        theta = space.theta(self.q)
        cov = window_covariance(self.jac, self.residual, self.windows.res_window, self.sigma2())
        payloads = len({r.payload for r in self.recordings})
        combos = combinations(self.jac, np.nonzero(self.free)[0], space, theta, cov, payloads)
        try:
            params = space.params(theta, name, description)
        except ParamsError as exc:
            raise RecordingError(f"the fitted set is not a valid parameter set: {exc}") from None
        dead = float(space.value(theta, "dead_time"))
        zero = float(space.value(theta, "sensor_zero"))
        held, held_default, held_samples = held_out_error(
            self.prepared, params, self.base, dead, zero, self.bias, self.objective.helper
        )
        return IdentificationResult(
            params=params,
            base=self.base,
            estimates=self.estimates(cov, combos, threshold),
            training_rms=rms(self.residual),
            training_rms_default=self.training_rms_default,
            held_out_rms=held,
            held_out_rms_default=held_default,
            noise_floor=noise_floor(self.recordings, [p.quasi_static for p in self.prepared]),
            samples=len(self.residual),
            held_out_samples=held_samples,
            windows=len(self.windows.start),
            evaluations=self.evaluations + self.objective.evaluations,
            seconds=0.0,
            residual_correlation_time=self.correlation_time,
            correlations=self.correlations(cov.matrix),
            notes=self.result_notes(dead),
            combinations=combos,
            interval_windows=cov.windows,
            interval_inflation=cov.inflation,
        )

    def result_notes(self, dead: float) -> list:
        """Return the report's notes: timing, windows left out, where the fitted values go."""
        notes = _timing_notes(self.prepared) + self.notes
        if len(self.windows.start) < 0.5 * len(self.all_windows.start):
            notes.append(f"only {len(self.windows.start)} of {len(self.all_windows.start)} "
                         "windows were usable: repeat the run on a quieter host (or rig) for a "
                         "better fit")
        notes += [
            f"dead time {dead * 1e3:.1f} ms is not a field of the parameter set: the tracker's "
            "`latency` parameter should be about it plus the tracker's own answer time",
            "give the fitted file to the driver too (params_file): its Hall zero includes the "
            "sensor zero",
        ]
        if len({r.payload for r in self.recordings}) == 1:
            notes.append(
                "one payload only: the muscle's force scale cannot be told from the forearm's "
                "weight; a second run with a known payload (pam identify run --payload) "
                "separates them"
            )
        return notes


def _timing_notes(prepared: list) -> list:
    """Say how the command's timing was taken, and how much of it was left out."""
    notes = []
    for prep in prepared:
        tl, rec = prep.timeline, prep.rec
        unsure_s = float(np.sum(np.diff(tl.unsure, axis=1))) if len(tl.unsure) else 0.0
        left_out = float(np.mean(tl.disturbed(rec.t))) if len(tl.unsure) else 0.0
        name = f"{rec.name}: " if len(prepared) > 1 else ""
        if tl.observations:
            text = (f"{name}the command is the valve's applied one ({tl.observations} reports of "
                    f"valve/current_command) with the setpoints' timing where they agree")
            if tl.off_timing:
                text += (f"; {tl.off_timing} reports disagreed with the setpoints' timing by over "
                         f"{TIMING_TOLERANCE * 1e3:g} ms (a starved consumer)")
        else:
            late = int(np.count_nonzero(rec.late))
            text = f"{name}the command is the setpoints (no valve/current_command recorded)"
            if late:
                text += (f"; {late} samples arrived more than {LATE * 1e3:g} ms later than usual "
                         "(a starved source), so the setpoints' timing around them is unsure")
        if left_out:
            text += (f"; {len(tl.unsure)} unsure stretches ({unsure_s:.2f} s) and the "
                     f"{LATE_RECOVERY:g} s after each, {100 * left_out:.0f} % of the samples, are "
                     "left out of the fit and of the held-out error")
        notes.append(text)
    return notes


def _outlier_windows(residual: np.ndarray, window_of: np.ndarray, count: int) -> np.ndarray:
    """
    Return True for the windows whose residual RMS is over ``OUTLIER`` x the median window's.

    Data the model cannot follow (a source that applied setpoints late, a glitch), not
    information about parameters.
    """
    sums = np.bincount(window_of, weights=residual ** 2, minlength=count)
    counts = np.maximum(np.bincount(window_of, minlength=count), 1)
    rms = np.sqrt(sums / counts)
    return rms > OUTLIER * np.median(rms)


def _uncovered(space: ParameterSpace, prepared: list) -> dict:
    """Static-map knots whose pressure neighbourhood the training data never hold."""
    pressures = []
    for prep in prepared:
        rec = prep.rec
        train = (rec.t < rec.held_out[0]) | (rec.t >= rec.held_out[1])
        pressures.append(prep.command_at(rec.t[train]))
    pressures = np.concatenate(pressures)
    needed = max(50, int(0.01 * len(pressures)))
    out = {}
    for name, (low, high) in space.coverage.items():
        count = int(np.count_nonzero((pressures >= low - 1.0) & (pressures <= high + 1.0)))
        if count < needed:
            out[name] = (
                f"the run spends {count} samples at {low / BAR:.2g}-{high / BAR:.2g} bar, "
                f"fewer than {needed}"
            )
    return out


def _correlation_time(residual: np.ndarray, window_of: np.ndarray, max_lag: int = 200) -> float:
    """Integrated autocorrelation time of the residuals (samples, >= 1), within windows."""
    r = residual - residual.mean()
    var = float(r @ r)
    if var <= 0.0:
        return 1.0
    total = 1.0
    for lag in range(1, max_lag):
        same = window_of[lag:] == window_of[:-lag]
        rho = float(r[lag:][same] @ r[:-lag][same]) / var
        if rho < 0.05:
            break
        total += 2.0 * rho
    return total


def _unidentifiable(
    jac, idx, space: ParameterSpace, sigma2: float, threshold: float, marginal_ci: dict
) -> dict:
    """Quantities to fix at their defaults: the lowest priority in each undetermined direction."""
    out: dict[int, str] = {}
    active = list(range(len(idx)))
    norms = np.linalg.norm(jac, axis=0)
    # marginal half-widths with everything free, for the report
    cov_all = sigma2 * np.linalg.pinv(jac.T @ jac)
    for i, j in enumerate(idx):
        marginal_ci.setdefault(int(j), 1.96 * math.sqrt(max(cov_all[i, i], 0.0)))
    while active:
        sub = jac[:, active]
        _, s, vt = np.linalg.svd(sub, full_matrices=False)
        half_width = 1.96 * math.sqrt(sigma2) / s[-1] if s[-1] > 0 else math.inf
        if half_width <= threshold:
            break
        v = np.abs(vt[-1])
        members = [a for a, weight in zip(active, v) if weight >= 0.3 * v.max()]
        pick = min(members, key=lambda a: (space.quantities[idx[a]].priority, -v[active.index(a)]))
        j = int(idx[pick])
        others = [space.names[idx[a]] for a in members if a != pick]
        alone = 1.96 * math.sqrt(sigma2) / norms[pick] if norms[pick] > 0.0 else math.inf
        if alone > threshold or not others:
            reason = "the data do not excite it"
        else:
            reason = "cannot be told from " + ", ".join(others)
        out[j] = reason + f" (95 % half-width {half_width:.2g} of its reference in that direction)"
        marginal_ci[j] = max(marginal_ci.get(j, 0.0), half_width)
        active.remove(pick)
    return out
