"""
Fit the rig model to a recorded run: a parameter set, its uncertainty, what data cannot tell.

Input: one or more ``Recording`` objects (the commanded pressure setpoints and the
measured contraction, as ``pam identify fit`` reads them from ``/muscle/pressure_setpoint``
and ``/joint_states``; any run works, the excitation of ``pam_model.excitation`` is
designed for it). Output: ``IdentificationResult`` with a validated ``RigParams``
in the layout ``params.load_params`` reads, and per fitted quantity its value, a
95 % confidence interval and whether the data identify it.

What is fitted (every one, whatever the rig; none is assumed to be the one that differs):

==========================  =========================================================
``free_contraction_*``      x_free(P) at 1/3, 2/3 and 3/3 of max_pressure (the static map's
                            unloaded contraction; ``muscle.free_contraction_cm``: the default map
                            times a correction polynomial through the knots' factors)
``compliance_*``            s(P) at 1/2 and 2/2 of max_pressure (``muscle.compliance_cm_per_N``,
                            the same way)
``hysteresis_gain``         scale of Lilly's inflation/deflation stiffness difference about its
                            mean (``muscle.stiffness_inflation``/``_deflation``; 1 = Lilly,
                            negative = the other orientation)
``force_gain``              ``muscle.force_gain``
``damping_gain``            ``muscle.damping_gain`` (Lilly's B)
``joint_damping``           ``arm.joint_damping``
``gravity_moment``          g m_f d_c, N m (``arm.forearm_mass`` and ``com_distance``)
``forearm_inertia``         ``arm.forearm_inertia``
``time_constant``           ``regulator.time_constant``
``slew_rate``               ``regulator.slew_rate``
``dead_time``               setpoint receipt -> valve, s (not a field of the set: the tracker's
                            ``latency`` is where it goes)
``sensor_zero``             measured minus true contraction, m (written into
                            ``hall.coefficients[0]``, so a driver with the fitted set reads true)
==========================  =========================================================

Not fitted (measured with a ruler or a calibration, and confounded with the above):
geometry, the valve chain, the Hall gain, the braid's stretch compliance, Lilly's mean
stiffness and the blend width.

Method: output error. The training part of each recording is cut into windows of
``window`` s; each window is simulated from the state measured ``burn_in`` s before it
(contraction and its slope; the regulator's pressure from the command), so an error
made early does not run through the whole record, and the measured contraction is
predicted as ``x_sim + sensor_zero`` plus the ADC's mean reading error there with the
run's noise (the ADC floors twice, see ``lanes.reading_bias``).
All windows, and the finite-difference perturbations of every parameter, are
integrated at once, vectorised over lanes (``lanes.LaneModel``: ``ArmModel``'s own
equations with array parameters, RK4 at ``step`` s). ``scipy.optimize.least_squares``
(trust-region reflective, bounds) minimises the residuals in normalised
coordinates ``q = (theta - default) / reference``.

Identifiability: a knot whose pressure neighbourhood the run never holds is not
fitted; the map there keeps the default's shape, scaled through the knots that are
(pinning it to the default's value would bend the map inside the data and push the
error into other parameters). While the least determined direction (smallest singular
value of J, covariance ``s^2 (J^T J)^-1`` in q) has a 95 % half-width above ``threshold``
(0.25 of the parameter's reference magnitude), the lowest-priority parameter taking part
in it is fixed at its default (status ``fixed``); then the rest is re-fitted, and a last
pass refines at ``step`` (2.5 ms) what the passes at ``search_step`` (5 ms) found.

Uncertainty (``uncertainty``): the 95 % intervals are the sandwich over windows (the
residuals of a window share its start's error), and a parameter is ``identified`` only
when the run determines it alone: not a member of a combination the run cannot split
(a Belsley dependency of the Jacobian's columns whose members are known to worse than 2 %:
with one payload, the muscle's force scale against the forearm's weight, inertia and
damping; reported with the ratios it does determine and the run that splits it) and
with a half-width within ``threshold`` of its value (else ``imprecise``).

Errors: ``training_rms``, the windows' residual RMS; ``held_out_rms``, the fitted set
simulated with ``pam_model.simulate`` over the held-out part (from rest ``settle`` s
before it) against the measured contraction; both also for the default set, and a
noise floor estimated from the quasi-static samples (second differences).

from __future__ import annotations

import dataclasses

Rooms: ``recording`` (a run as arrays, the applied command, the run prepared),
``space`` (the fitted quantities and the set they make), ``lanes`` (the plant over
lanes), ``windows`` (the training windows), ``objective`` (residuals and Jacobian),
``fitting`` (``fit``: the least squares and what is fixed), ``uncertainty`` (intervals,
combinations), ``simulation`` (free runs, held-out
error), ``report`` (the result, its table and files).
"""

from pam_model.identification.fitting import THRESHOLD, fit
from pam_model.identification.lanes import adc_bias, regulator_step
from pam_model.identification.objective import Objective
from pam_model.identification.recording import (
    Recording, RecordingError, Timeline, applied_pressure, applied_timeline, late_samples,
    on_sample_clock, prepare, quantise_command,
)
from pam_model.identification.report import (
    Estimate, IdentificationResult, params_yaml, report_dict, report_table,
)
from pam_model.identification.simulation import (
    SimulatedRun, noise_floor, simulate_recording, simulated_recording,
)
from pam_model.identification.space import ParameterSpace
from pam_model.identification.windows import BURN_IN, STEP, WINDOW, cut_windows

__all__ = [
    "BURN_IN", "STEP", "THRESHOLD", "WINDOW", "Estimate", "IdentificationResult", "Objective",
    "ParameterSpace", "Recording", "RecordingError", "SimulatedRun", "Timeline", "adc_bias",
    "applied_pressure", "applied_timeline", "cut_windows", "fit", "late_samples", "noise_floor",
    "on_sample_clock", "params_yaml", "prepare", "quantise_command", "regulator_step",
    "report_dict", "report_table", "simulate_recording", "simulated_recording",
]
