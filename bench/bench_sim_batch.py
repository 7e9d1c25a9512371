"""pam_model.simulate against python-control on the same nonlinear model and grid.

Row ``sim_batch_speedup_vs_python_control``: ``simulate`` (fixed-step RK4, float
math) and ``control.input_output_response`` (scipy RK45) run the
same right-hand side (``ArmModel.derivatives``) under the same linearly
interpolated command on the same 1 ms grid; both are scored against a
tight-tolerance ``solve_ivp`` (DOP853, rtol 1e-10) reference. Row
``sim_batch_sweep_speedup_vs_loop``: ``simulate_batch`` over a +-20 % sweep of
``scaled`` parameter sets against calling ``simulate`` once per set.
"""
from __future__ import annotations

import time

import control
import numpy as np
from scipy.integrate import solve_ivp

from pam_model import statics
from pam_model.dynamics import ArmModel
from pam_model.muscle import ARRAY_MATH
from pam_model.params import load_params, scaled
from pam_model.simulate import simulate, simulate_batch

COMMAND = "make bench BENCH_ARGS=sim_batch"
DT = 1.0e-3


def test_command(t):
    """Smooth two-tone command inside the operating range, 2.4..4.5 bar (the 1-3 cm reference's
    pressures), peak rate ~9 bar/s: below the 20 bar/s slew limit, so the RHS stays smooth.
    (With slew-limited steps the clip's kinks cost fixed-step RK4 at 1 ms ~7e-6 m of error,
    where the adaptive peer at rtol 1e-8 stays at 1e-8 m; measured 2026-12-12, see README.)"""
    return 3.45e5 - 0.8e5 * np.cos(2 * np.pi * t) + 0.25e5 * np.sin(2 * np.pi * 2.7 * t)


def initial_state(p, u0):
    x0 = statics.equilibrium_contraction(p, u0)
    return np.array([float(p.geometry.angle_for_contraction(x0)), 0.0, u0])


def reference(model, t, u, x0):
    f = model.derivatives

    def rhs(time_s, s):
        return f(s[0], s[1], s[2], float(np.interp(time_s, t, u)))

    sol = solve_ivp(rhs, (t[0], t[-1]), x0, method="DOP853", t_eval=t, rtol=1e-10,
                    atol=[1e-12, 1e-10, 1e-4], max_step=DT)
    if not sol.success:
        raise RuntimeError(f"reference solve_ivp failed: {sol.message}")
    return model.kinematics(sol.y[0], ARRAY_MATH)[0]


def python_control_run(model, t, u, x0, rtol=None):
    f = model.derivatives

    def update(time_s, s, v, params):
        return np.array(f(s[0], s[1], s[2], v[0]))

    def output(time_s, s, v, params):
        return np.array([model.kinematics(s[0])[0]])

    system = control.nlsys(update, output, states=3, inputs=1, outputs=1, name="pam_plant")
    kwargs = {} if rtol is None else {"solve_ivp_kwargs": {"rtol": rtol, "atol": [rtol * 1e-3, rtol * 1e-2, rtol * 10]}}
    response = control.input_output_response(system, t, u, x0, **kwargs)
    return np.asarray(response.outputs).ravel()


def best_of(fn, repeats):
    best, value = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - start)
    return best, value


PEER_RTOLS = (None, 1e-6, 1e-8)       # None = python-control's defaults (RK45, rtol 1e-3)
OUR_STEPS = (5e-3, 4e-3, 3e-3, 2e-3)  # s: RK4 steps with dense output on the 1 ms grid, tried longest first


def bench_vs_python_control(duration: float, repeats: int) -> dict:
    """Headline: the peer at its most accurate setting tried against our longest RK4 step
    (dense output on the grid) that is at least as accurate; 1 ms (= Plant) if none is."""
    p = load_params()
    model = ArmModel(p)
    t = np.arange(0.0, duration + DT / 2, DT)
    u = test_command(t)
    x0 = initial_state(p, u[0])
    ref = reference(model, t, u, x0)

    def error(x):
        return float(np.max(np.abs(x - ref)))

    peers = []
    for rtol in PEER_RTOLS:
        peer_s, peer = best_of(lambda: python_control_run(model, t, u, x0, rtol), repeats)
        peers.append((rtol, peer_s, error(peer)))
    best_rtol, peer_s, peer_err = min(peers, key=lambda row: (row[2], row[1]))

    def ours_at(step):
        return simulate(p, t, u, interpolation="linear", max_substep=step).contraction

    fine_s, fine = best_of(lambda: ours_at(DT), repeats)
    step = next((s_ for s_ in OUR_STEPS if error(ours_at(s_)) <= peer_err), DT)
    ours_s, ours = best_of(lambda: ours_at(step), repeats) if step != DT else (fine_s, fine)
    ours_err = error(ours)
    peer_text = "; ".join(f"rtol {'1e-3 (default)' if r is None else f'{r:g}'}: {s_:.3f} s, err {e:.1e} m"
                          for r, s_, e in peers)
    return {"name": "sim_batch_speedup_vs_python_control", "value": duration / ours_s,
            "unit": "sim s / wall s", "peer": f"control.input_output_response (RK45, rtol {best_rtol:g})",
            "peer_value": duration / peer_s, "ratio": peer_s / ours_s, "command": COMMAND, "target": ">= 10 (ratio)",
            "notes": (f"{duration:g} s of rig_default (smooth 1 Hz + 2.7 Hz command, 2.4..4.5 bar), 1 ms grid, "
                      f"same RHS, linear command interpolation, best of {repeats}; error = max |contraction - "
                      f"DOP853 rtol 1e-10 reference|. python-control: {peer_text}. Ours: RK4 "
                      f"{step * 1e3:g} ms + Hermite dense output (longest step tried with error <= the peer's best): "
                      f"{ours_s:.3f} s, err {ours_err:.1e} m; at 1 ms (= Plant) {fine_s:.3f} s, err {error(fine):.1e} m."
                      f" Ratio = peer's most accurate setting / ours.")}


def bench_sweep(duration: float, n_sets: int) -> dict:
    p = load_params()
    t = np.arange(0.0, duration + DT / 2, DT)
    u = test_command(t)
    sets = [scaled(p, f) for f in np.linspace(0.8, 1.2, n_sets)]
    batch_s, batch = best_of(lambda: simulate_batch(sets, t, u), 1)
    loop_s, loop = best_of(lambda: [simulate(q, t, u).contraction for q in sets], 1)
    diff = float(np.max(np.abs(batch.contraction - np.array(loop))))
    return {"name": "sim_batch_sweep_speedup_vs_loop", "value": n_sets * duration / batch_s,
            "unit": "sim s / wall s", "peer": "simulate() once per set", "peer_value": n_sets * duration / loop_s,
            "ratio": loop_s / batch_s, "command": COMMAND,
            "notes": (f"{n_sets} sets scaled(rig_default, 0.8..1.2), {duration:g} s each, 1 ms grid: batch "
                      f"{batch_s:.2f} s, loop {loop_s:.2f} s; max difference {diff:.1e} m")}


def run(quick: bool) -> list[dict]:
    if quick:
        return [bench_vs_python_control(2.0, 3), bench_sweep(1.0, 100)]
    return [bench_vs_python_control(10.0, 3), bench_sweep(4.0, 200)]
