"""
Equations of motion of the full plant: regulator + muscle + forearm.

State ``[theta, omega, pressure]``: elbow angle (rad), elbow rate (rad/s), muscle
gauge pressure (Pa). Input: the valve's pressure command ``u`` (Pa).

    x     = rest_length - sqrt(a^2 + b^2 - 2ab cos theta)     (cosine law)
    r     = a b sin(theta) / (rest_length - x)                 (moment arm, = -dx/dtheta)
    v     = -r * omega                                         (contraction rate)
    dP/dt = clip((u - P) / tau, -slew, +slew)
    I(m_p) domega/dt = g M(m_p) sin(theta) - F(P, x, v, dP/dt) r - c_joint omega

(dP/dt selects Lilly's inflation/deflation terms, see ``muscle``).

The muscle tension F flexes the elbow (reduces theta); gravity opens it. The
same ``derivatives`` serves floats (the real-time Plant) and numpy arrays (the
batch simulator, the Jacobians): pick the backend with ``xm``.
"""
from __future__ import annotations

import math

import numpy as np

from pam_model import muscle as muscle_law
from pam_model.muscle import ARRAY_MATH, FLOAT_MATH

STATE_NAMES = ("theta", "omega", "pressure")


class ArmModel:
    """
    The plant's right-hand side for one parameter set and payload.

    Parameters
    ----------
    p : RigParams
    payload : float
        Point mass at the forearm tip, kg.

    """

    def __init__(self, p, payload: float = 0.0):
        if not (isinstance(payload, (int, float)) and math.isfinite(payload) and payload >= 0.0):
            raise ValueError(f"payload must be a finite mass >= 0 kg, got {payload!r}")
        self.params = p
        self.payload = float(payload)
        g = p.geometry
        self.muscle = p.muscle
        self.a_b = g.a * g.b
        self.a2_b2 = g.a ** 2 + g.b ** 2
        self.rest_length = g.rest_length
        self.inertia = p.arm.inertia(self.payload)
        self.gravity_moment = p.arm.gravity_moment(self.payload)
        self.joint_damping = p.arm.joint_damping
        self.time_constant = p.regulator.time_constant
        self.slew_rate = p.regulator.slew_rate
        self.max_pressure = p.valve.max_pressure
        self._fast = _compile_float_derivatives(self)
        self.float_rk4_step = rk4_stepper(self._fast)   # rk4_step for floats, without its dispatch

    def clamp_command(self, command):
        """Valve command limited to [0, max_pressure], Pa; NaN/inf raise ValueError."""
        if isinstance(command, np.ndarray):
            if not np.all(np.isfinite(command)):
                raise ValueError("pressure command contains NaN or infinite values")
            return np.clip(command, 0.0, self.max_pressure)
        command = float(command)
        if not math.isfinite(command):
            raise ValueError(f"pressure command is not finite: {command!r}")
        return min(max(command, 0.0), self.max_pressure)

    def kinematics(self, theta, xm=FLOAT_MATH):
        """(contraction m, moment arm m) at elbow angle theta."""
        length = xm.sqrt(self.a2_b2 - 2.0 * self.a_b * xm.cos(theta))
        return self.rest_length - length, self.a_b * xm.sin(theta) / length

    def pressure_rate(self, pressure, command, xm=FLOAT_MATH):
        """Regulator: first-order lag toward the command, rate limited, Pa/s."""
        rate = (command - pressure) / self.time_constant
        return xm.minimum(xm.maximum(rate, -self.slew_rate), self.slew_rate)

    def derivatives(self, theta, omega, pressure, command, xm=FLOAT_MATH):
        """(dtheta/dt, domega/dt, dP/dt) for an already clamped command (floats or arrays)."""
        if xm is FLOAT_MATH:
            return self._fast(theta, omega, pressure, command)
        return self.reference_derivatives(theta, omega, pressure, command, xm)

    def reference_derivatives(self, theta, omega, pressure, command, xm=FLOAT_MATH):
        """Evaluate the equations as written, through ``muscle.tension`` (any backend)."""
        x, r = self.kinematics(theta, xm)
        v = -r * omega
        pressure_rate = self.pressure_rate(pressure, command, xm)
        w = muscle_law.inflation_weight(self.muscle, pressure_rate, xm)
        force = muscle_law.tension(self.muscle, pressure, x, v, w, xm)
        torque = self.gravity_moment * xm.sin(theta) - force * r - self.joint_damping * omega
        return omega, torque / self.inertia, pressure_rate

    def derivative_vector(self, state, command):
        """Evaluate the derivatives with numpy (integrators, Jacobians): state (3,) or (3, n)."""
        state = np.asarray(state, dtype=float)
        d = self.derivatives(state[0], state[1], state[2], command, ARRAY_MATH)
        return np.array([np.broadcast_to(v, np.shape(state[0])) for v in d], dtype=float)


def rk4_step(model: ArmModel, theta, omega, pressure, command_start, command_end, dt,
             xm=FLOAT_MATH):
    """
    Take one classical RK4 step; the command is linear from start to end over the step.

    Floats go through the model's compiled stepper (``ArmModel.float_rk4_step``);
    other backends through ``model.derivatives`` with ``xm``.
    """
    if xm is FLOAT_MATH:
        return model.float_rk4_step(theta, omega, pressure, command_start, command_end, dt)
    step = rk4_stepper(lambda t, w, p, u: model.derivatives(t, w, p, u, xm))
    return step(theta, omega, pressure, command_start, command_end, dt)


def rk4_stepper(derivatives):
    """
    Make the classical RK4 step for ``derivatives(theta, omega, pressure, command)``.

    Returns ``step(theta, omega, pressure, command_start, command_end, dt)`` ->
    the state after ``dt``, the command linear from start to end over the step.
    Bound to one derivative function, so a float step costs four plain calls
    (the 1 kHz hot path of ``Plant``).
    """
    def step(theta, omega, pressure, command_start, command_end, dt):
        command_mid = 0.5 * (command_start + command_end)
        k1t, k1w, k1p = derivatives(theta, omega, pressure, command_start)
        h = 0.5 * dt
        k2t, k2w, k2p = derivatives(theta + h * k1t, omega + h * k1w, pressure + h * k1p,
                                    command_mid)
        k3t, k3w, k3p = derivatives(theta + h * k2t, omega + h * k2w, pressure + h * k2p,
                                    command_mid)
        k4t, k4w, k4p = derivatives(theta + dt * k3t, omega + dt * k3w, pressure + dt * k3p,
                                    command_end)
        s = dt / 6.0
        return (theta + s * (k1t + 2.0 * k2t + 2.0 * k3t + k4t),
                omega + s * (k1w + 2.0 * k2w + 2.0 * k3w + k4w),
                pressure + s * (k1p + 2.0 * k2p + 2.0 * k3p + k4p))
    return step


def _compile_float_derivatives(model: ArmModel):
    """
    ``reference_derivatives`` for floats, inlined into one closure (the 1 kHz hot path).

    Same equations, constants bound once: far fewer Python calls per evaluation.
    ``tests/unit/test_model_plant.py`` checks it against the reference to 1e-9.
    """
    m = model.muscle
    sqrt, sin, cos = math.sqrt, math.sin, math.cos
    tanh, exp, log1p = math.tanh, math.exp, math.log1p
    a2_b2, two_ab, a_b, rest = model.a2_b2, 2.0 * model.a_b, model.a_b, model.rest_length
    g_moment, inertia, c_joint = model.gravity_moment, model.inertia, model.joint_damping
    tau, slew = model.time_constant, model.slew_rate
    xf = _polynomial([c * muscle_law.CM for c in m.free_contraction_cm])   # m, of P in bar
    cs = _polynomial([c * muscle_law.CM for c in m.compliance_cm_per_N])   # m/N, of P in bar
    c0, k_braid = m.stretch_compliance, 1.0 / m.stretch_compliance
    w_stretch, w_slack = muscle_law.STRETCH_SMOOTHING, m.slack_force
    ki, kd = _polynomial(m.stiffness_inflation), _polynomial(m.stiffness_deflation)
    bi, bd = _polynomial(m.damping_inflation), _polynomial(m.damping_deflation)
    gain, b_gain, rate_blend = m.force_gain, m.damping_gain, m.blend_pressure_rate
    stroke, k_stop, c_stop = m.stroke, m.stop_stiffness, m.stop_damping
    ramp_len = muscle_law.STOP_RAMP
    inv_bar, inv_cm = 1.0 / muscle_law.BAR, 1.0 / muscle_law.CM

    def derivatives(theta, omega, pressure, command):
        cos_t = cos(theta)
        sin_t = sin(theta)
        length = sqrt(a2_b2 - two_ab * cos_t)
        x = rest - length
        r = a_b * sin_t / length
        v = -r * omega
        # static map with braid stiffening and slack (muscle.static_force)
        p_bar = pressure * inv_bar
        c = c0 + cs(p_bar)
        raw = (xf(p_bar) - x) / c
        z = -x
        raw += (k_braid - 1.0 / c) * ((z if z > 0.0 else 0.0)
                                      + w_stretch * log1p(exp(-abs(z) / w_stretch)))
        f_static = (raw if raw > 0.0 else 0.0) + w_slack * log1p(exp(-abs(raw) / w_slack))
        # Lilly passive terms (muscle.passive_force) and the active force
        x_cm = x * inv_cm
        v_cm = abs(v) * inv_cm
        k_i = ki(x_cm)
        k_d = kd(x_cm)
        rate = (command - pressure) / tau   # regulator (ArmModel.pressure_rate)
        if rate > slew:
            rate = slew
        elif rate < -slew:
            rate = -slew
        w = 0.5 * (1.0 + tanh(rate / rate_blend))
        force = (gain * (f_static + 0.5 * (k_i + k_d) * x)
                 - (w * k_i + (1.0 - w) * k_d) * x
                 - b_gain * (w * bi(v_cm) + (1.0 - w) * bd(v_cm)) * v)
        # end stops (muscle.stop_force)
        over = x - stroke
        if over > 0.0:
            force -= k_stop * over + c_stop * min(over / ramp_len, 1.0) * v
        elif x < 0.0:
            force -= c_stop * min(-x / ramp_len, 1.0) * v
        torque = g_moment * sin_t - force * r - c_joint * omega
        return omega, torque / inertia, rate

    return derivatives


def _polynomial(coefficients):
    """Make a float function of the polynomial (lowest power first), unrolled up to degree 4."""
    c = [float(v) for v in coefficients] or [0.0]
    if len(c) > 5:
        reversed_c = c[::-1]

        def horner(value):
            out = 0.0
            for k in reversed_c:
                out = out * value + k
            return out
        return horner
    c0, c1, c2, c3, c4 = c + [0.0] * (5 - len(c))
    if c3 == 0.0 and c4 == 0.0:
        return lambda v: c0 + v * (c1 + v * c2)
    return lambda v: c0 + v * (c1 + v * (c2 + v * (c3 + v * c4)))
