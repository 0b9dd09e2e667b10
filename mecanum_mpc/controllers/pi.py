"""Per-wheel PI speed control with inverse-kinematics feed-forward: the baseline.

What most Mecanum robots run: the reference body velocity is turned into motor-speed set
points by inverse kinematics (eq. 3), each wheel's speed is closed by its own PI loop, and a
feed-forward supplies the steady-state voltage (eqs. 18–19 at rest, via
:meth:`mecanum_mpc.model.PlatformModel.steady_state`). The output saturates at ±U_max, with
back-calculation anti-windup. It knows nothing of friction: an aggressive reference makes the
wheels slip, which the closed-loop metrics show.

Tuning (:meth:`PITuning.from_model`). With the current at its quasi-steady value (the
electrical pole, ≈ −5450 1/s, is far faster than any loop here) the drives obey
J·φ̇ = (k_m/R_A)·(u − φ/k_n) − b·φ. Its modes have poles p_j = f/λ_j(J), f = k_m/(R_A·k_n) + b:
8.1 1/s twice (translation) and 28 1/s (rotation), each with the DC gain
g₀ = k_m/(k_m/k_n + b·R_A) ≈ k_n. The same PI on every wheel acts on every mode alike:
T_i = 1/p_slow puts the PI zero on the slow pole, and K_p makes the crossover of the FASTEST
mode (the one with the most gain above its pole, L = K_p·g₀·p_fast·(1 + p_slow/s)/(s + p_fast))
equal to the chosen ω_c. The default ω_c = 80 rad/s (ω_c·dt = 0.8 at dt = 10 ms) leaves
that mode a phase margin of about 80° including the hold's half-sample lag ω_c·dt/2 (23°),
the first-order mode costing only 71° at crossover; the translational modes then cross over at
K_p·g₀·p_slow ≈ 24 rad/s, and the feed-forward supplies the rest. (Lower ω_c is gentler on
noise, higher tracks more tightly: on ``figure_eight`` the RMS v_x error is 6.4, 3.8 and
3.3 mm/s at ω_c = 40, 80 and 95 rad/s.) The anti-windup tracking time is T_t = T_i.

Redundant platforms (n >= 4): the allocation. The n wheel speeds of a rolling platform are
not independent: φ = K·ν lies in the 3-dimensional range of K, and the n − 3 combinations
Zᵀ·φ (Z = :attr:`~mecanum_mpc.model.PlatformModel.internal_torques`, the orthonormal basis
of the null space of Kᵀ) are fixed at zero by the rolling constraints. A per-wheel PI on the
raw error e = K·ν_ref − φ_meas integrates Zᵀ·e as well. That component is not controllable
(no torque changes it), so whatever puts it there (a mis-calibrated encoder, a wheel radius
off by a percent, a slipping wheel, noise) winds the integrators up without bound, and their
output Zᵀ·u commands exactly the torques that push the wheels against each other.

The PI here therefore closes its loops on the rigid-motion part of the error only:

    e_r = P·e,  P = K·K⁺ = I − Z·Zᵀ   (orthogonal projector onto range K),

which is the wheel-speed image of the least-squares body-velocity error: e_r = K·(ν_ref − ν̂),
ν̂ = K⁺·φ_meas (:func:`~mecanum_mpc.kinematics.forward_kinematics`). Equivalently the loops
run on the body velocity and allocate through K; the wheel-speed form keeps the per-wheel
gains of the tuning below. The integrators are driven by P·(K_i·e_r + K_t·(u_sat − u_raw)),
so they never acquire an internal component (Zᵀ·z = 0 at every step, to rounding). The PI's
voltage correction c = K_p·e_r + z acts on the torques through the quasi-steady motor gain
G = diag(k_m/R_A); it is allocated as Π·c with Π = G⁻¹·P·G, so that its torque G·Π·c = P·G·c
has no internal component even with different motors per wheel (Π = P for identical motors).
The feed-forward is the model's :attr:`~mecanum_mpc.model.PlatformModel.inverse_dynamics`,
the minimum-norm (no internal) torques. So on a rolling platform with identical motors the
commanded torques are internal-free: Zᵀ·τ = 0. What is left: saturation clips each wheel on
its own, which can put an internal component into the applied voltages while saturated (the
anti-windup term is projected, so the integrators do not wind up on it); and with different
motors the speed-dependent terms b·φ and G·φ/k_n of the actual speeds deviate from the
feed-forward's by internal amounts proportional to the tracking error only.
(:class:`PIAllocation.PER_WHEEL` keeps the naive per-wheel loops, for comparison.) For the
paper's three wheels P = I: both allocations are the per-wheel PI, and the code path is the
one it always was.

Tuning for any n. With quasi-steady currents the body obeys M_ν·ν̇ = Kᵀ·(G·u − F·K·ν),
F = diag(k_m/(R_A·k_n) + b), so the drive modes have poles eig(M_ν⁻¹·Kᵀ·F·K) (for n = 3 and
one motor type this is f/λ_j(J) above: J = K⁻ᵀ·M_ν·K⁻¹); the same rule places the PI zero
on the slowest and the crossover of the fastest, with each wheel's own DC gain g₀,i.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.controllers.base import ControlResult, SolverStatus
from mecanum_mpc.controllers.supervision import MeasurementSupervisor, supervised
from mecanum_mpc.controllers.supervision_settings import SupervisionSettings
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.motor import MotorConstants
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform
from mecanum_mpc.signals import Measurement, ReferencePreview

FloatArray = NDArray[np.float64]
DEFAULT_BANDWIDTH_RAD_S = 80.0


class PIAllocation(enum.Enum):
    """What the PI loops act on (module docstring); the same for three wheels."""

    RIGID_MOTION = "rigid_motion"  # error projected onto range K: no internal torques
    PER_WHEEL = "per_wheel"  # raw per-wheel error: fights through the rolling constraints


def _positive_gains(name: str, value: object) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.broadcast_to(arr, (3,))
    if arr.ndim != 1 or arr.shape[0] < 3 or not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise ValueError(
            f"{name} must be a finite value >= 0, or one per wheel (n >= 3), got {value!r}"
        )
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class PITuning:
    """Gains of the per-wheel PI loops.

    Attributes
    ----------
    proportional_gain_v_per_rad_s : K_p per wheel [V/(rad/s)]: a scalar (every wheel), or one
        per wheel; equal gains apply to a platform of any n
    integral_gain_v_per_rad : K_i = K_p/T_i per wheel [V/rad], as K_p
    anti_windup_gain_per_s : back-calculation gain 1/T_t [1/s]: the integrator is driven by
        (u_saturated − u_unsaturated)/T_t as well as by K_i·e
    sample_time_s : control period dt [s]
    feed_forward : add the steady-state voltage of the reference velocity
    allocation : what the loops act on for n >= 4 (module docstring); no effect for n = 3
    """

    proportional_gain_v_per_rad_s: tuple[float, ...]
    integral_gain_v_per_rad: tuple[float, ...]
    anti_windup_gain_per_s: float
    sample_time_s: float = 0.01
    feed_forward: bool = True
    allocation: PIAllocation = PIAllocation.RIGID_MOTION

    def __post_init__(self) -> None:
        for name in ("proportional_gain_v_per_rad_s", "integral_gain_v_per_rad"):
            object.__setattr__(self, name, _positive_gains(name, getattr(self, name)))
        for name in ("anti_windup_gain_per_s", "sample_time_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.sample_time_s == 0.0:
            raise ValueError("sample_time_s must be > 0 s")
        if self.anti_windup_gain_per_s * self.sample_time_s >= 2.0:
            # The discrete back-calculation loop z ← z·(1 − K_t·dt) would oscillate or diverge.
            raise ValueError(
                "anti_windup_gain_per_s·sample_time_s must be < 2, got "
                f"{self.anti_windup_gain_per_s * self.sample_time_s!r}"
            )
        if not isinstance(self.allocation, PIAllocation):
            raise ValueError(f"allocation must be a PIAllocation, got {self.allocation!r}")

    def gains_for(self, n_wheels: int) -> tuple[FloatArray, FloatArray]:
        """(K_p, K_i), shape (n,) each, for a platform of ``n_wheels`` wheels.

        Raises ``ValueError`` when the tuning has a different number of unequal gains.
        """
        out = []
        for name in ("proportional_gain_v_per_rad_s", "integral_gain_v_per_rad"):
            gains = np.array(getattr(self, name))
            if gains.shape[0] != n_wheels:
                if not np.all(gains == gains[0]):
                    raise ValueError(
                        f"PITuning.{name} has {gains.shape[0]} different gains for a "
                        f"platform of {n_wheels} wheels"
                    )
                gains = np.full(n_wheels, gains[0])
            out.append(gains)
        return out[0], out[1]

    @classmethod
    def from_model(
        cls,
        params: PlatformParams | Platform,
        *,
        sample_time_s: float = 0.01,
        bandwidth_rad_s: float | None = None,
    ) -> PITuning:
        """Pole-cancelling PI from the drives' slowest mechanical pole (module docstring).

        Parameters
        ----------
        params : the controller's (nominal) parameters: the paper's, or any platform
        sample_time_s : control period [s]
        bandwidth_rad_s : crossover frequency ω_c of the fastest mode's speed loop [rad/s];
            ω_c·dt must stay below 1 (beyond it the hold's phase lag eats the margin).
            Default min(80 rad/s, 0.8/dt).
        """
        if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
            raise ValueError(f"sample_time_s must be > 0 s, got {sample_time_s!r}")
        if bandwidth_rad_s is None:
            bandwidth_rad_s = min(DEFAULT_BANDWIDTH_RAD_S, 0.8 / sample_time_s)
        if not (math.isfinite(bandwidth_rad_s) and bandwidth_rad_s > 0.0):
            raise ValueError(f"bandwidth_rad_s must be > 0, got {bandwidth_rad_s!r}")
        if bandwidth_rad_s * sample_time_s >= 1.0:
            product = bandwidth_rad_s * sample_time_s
            raise ValueError(f"bandwidth_rad_s·sample_time_s must be < 1, got {product!r}")
        poles = mechanical_poles(params)
        slow, fast = float(poles.min()), float(poles.max())
        c = MotorConstants.of(params)
        km, kn, r = c.torque_constant_nm_per_a, c.speed_constant_rad_per_vs, c.resistance_ohm
        dc_gain = np.atleast_1d(km / (km / kn + c.damping_nms * r))
        w = 1j * bandwidth_rad_s
        kp = abs(w + fast) / (dc_gain * fast * abs(1.0 + slow / w))
        ki = kp * slow
        if kp.shape[0] == 1:  # one motor (the paper's): one gain for its three wheels
            kp, ki = np.repeat(kp, 3), np.repeat(ki, 3)
        return cls(
            proportional_gain_v_per_rad_s=tuple(kp),
            integral_gain_v_per_rad=tuple(ki),
            anti_windup_gain_per_s=slow,
            sample_time_s=sample_time_s,
        )


def mechanical_poles(params: PlatformParams | Platform) -> FloatArray:
    """|p_j| of the drive modes with quasi-steady currents, shape (3,) [1/s], ascending.

    eig(M_ν⁻¹·Kᵀ·F·K), F = diag(k_m/(R_A·k_n) + b) (module docstring); for the paper's
    :class:`PlatformParams` the same as eig(J⁻¹·f) on the motor speeds, computed that way.
    """
    model = PlatformModel(params, gyroscopic=False)
    if isinstance(params, PlatformParams):
        friction = (
            params.torque_constant_nm_per_a
            / (params.resistance_ohm * params.speed_constant_rad_per_vs)
            + params.damping_nms
        )
        poles = np.linalg.eigvals(np.linalg.solve(model.inertia_matrix, friction * np.eye(3)))
        return np.sort(poles.real)
    c = model.motor_constants
    f = np.broadcast_to(
        c.torque_constant_nm_per_a / (c.resistance_ohm * c.speed_constant_rad_per_vs)
        + c.damping_nms,
        (model.n_wheels,),
    )
    K = model.speed_matrix
    body_inertia = model.inertia_matrix
    if model.n_wheels == 3:  # the state is φ: M_ν = Kᵀ·M_φ·K
        body_inertia = K.T @ body_inertia @ K
    poles = np.linalg.eigvals(np.linalg.solve(body_inertia, K.T @ (f[:, None] * K)))
    return np.sort(poles.real)


def slowest_mechanical_pole(params: PlatformParams | Platform) -> float:
    """|p| of the slowest drive mode with quasi-steady currents [1/s] (≈ 8.1 for Tab. 2)."""
    return float(mechanical_poles(params)[0])


class PIController:
    """Per-wheel PI speed loops with feed-forward and anti-windup (the Controller protocol).

    Parameters
    ----------
    params : the controller's model parameters (nominal; the plant may differ): the paper's
        :class:`PlatformParams` or any :class:`Platform` of n wheels
    tuning : gains; default :meth:`PITuning.from_model` of ``params``
    supervision : lost samples and sensor faults (:mod:`~mecanum_mpc.controllers.supervision`)

    Attributes
    ----------
    sample_time_s : dt [s]
    horizon : 1 — the error uses preview row 0 (now), the feed-forward row 1 (the velocity
        the coming period should reach)
    n_wheels : n
    name : "pi"
    """

    name = "pi"

    @builds_casadi
    def __init__(
        self,
        params: PlatformParams | Platform,
        tuning: PITuning | None = None,
        supervision: SupervisionSettings | None = None,
    ) -> None:
        self.params = params
        self.tuning = PITuning.from_model(params) if tuning is None else tuning
        self.sample_time_s = self.tuning.sample_time_s
        self.horizon = 1
        self._model = PlatformModel(params)
        n = self.n_wheels = self._model.n_wheels
        self._law = (
            _build_law(self._model, self.tuning)
            if isinstance(params, PlatformParams)
            else _build_law_any(self._model, self.tuning)
        )
        # Preallocated buffers of the compiled law: one call per step, no conversions.
        self._in = np.zeros(3 * n + 6)  # φ (n), i (n), v_now (3), v_ahead (3), integral (n)
        self._out = np.zeros(3 * n)  # voltages (n), integral_next (n), effort (n)
        self._buffer, self._eval = self._law.buffer()
        self._buffer.set_arg(0, memoryview(self._in))
        self._buffer.set_res(0, memoryview(self._out))
        self.supervisor = MeasurementSupervisor(self._model, self.sample_time_s, supervision)
        self.reset()

    def reset(self) -> None:
        """Empty the integrators."""
        self._integral = np.zeros(self.n_wheels)
        self.supervisor.reset()

    @property
    def integral(self) -> FloatArray:
        """The integrator states z, shape (n,) [V]."""
        return self._integral.copy()

    @supervised
    def step(
        self, time_s: float, measurement: Measurement, preview: ReferencePreview
    ) -> ControlResult:
        """Voltages for the coming period, shape (n,) [V], always within ±U_max (behind the
        measurement supervisor)."""
        start = time.perf_counter()
        if not isinstance(measurement, Measurement) or not isinstance(preview, ReferencePreview):
            raise ValueError("step needs a Measurement and a ReferencePreview")
        n = self.n_wheels
        self._in[0 : 2 * n] = measurement.state
        self._in[2 * n : 2 * n + 3] = preview.body_velocity[0]
        self._in[2 * n + 3 : 2 * n + 6] = preview.body_velocity[min(1, preview.horizon)]
        self._in[2 * n + 6 :] = self._integral
        self._eval()
        voltages = self._out[0:n].copy()
        self._integral = self._out[n : 2 * n].copy()
        effort = self._out[2 * n :].reshape(1, n).copy()
        elapsed = time.perf_counter() - start
        return ControlResult(
            voltages=voltages,
            status=SolverStatus.SOLVED,
            solve_time_s=elapsed,
            step_time_s=elapsed,
            iterations=0,
            predicted_inputs=voltages.reshape(1, n),
            predicted_friction_effort=effort,
        )


def _build_law(model: PlatformModel, tuning: PITuning) -> ca.Function:
    """The paper robot's PI step as one compiled CasADi Function of a packed (15,) input.

    Feed-forward: the steady-state voltage of the velocity ``v_ahead`` — φ = K·v (eq. 3),
    k_m·i = b·φ + K⁻ᵀ·c(v) (eq. 19 at rest), u = R_A·i + φ/k_n (eq. 18 at rest): the model's
    :attr:`~mecanum_mpc.model.PlatformModel.inverse_dynamics` at zero acceleration, as
    :meth:`PlatformModel.steady_state` computes it (a test checks they agree).
    """
    prm = model.params
    packed = ca.SX.sym("in", 15)
    x, v_now, v_ahead, integral = packed[0:6], packed[6:9], packed[9:12], packed[12:15]
    K = ca.DM(model.speed_matrix)
    if tuning.feed_forward:
        feed_forward = model.inverse_dynamics(v_ahead, ca.SX.zeros(3), ca.SX.zeros(3))[2]
    else:
        feed_forward = ca.SX.zeros(3)
    error = K @ v_now - x[0:3]
    kp_arr, ki_arr = tuning.gains_for(3)
    kp, ki = ca.DM(kp_arr), ca.DM(ki_arr)
    raw = feed_forward + kp * error + integral
    u_max = prm.supply_voltage_v
    voltages = ca.fmin(ca.fmax(raw, -u_max), u_max)
    integral_next = integral + tuning.sample_time_s * (
        ki * error + tuning.anti_windup_gain_per_s * (voltages - raw)
    )
    effort = model.friction_effort_quasi_steady(x, voltages, ca.SX.zeros(3))
    return ca.Function("pi_law", [packed], [ca.vertcat(voltages, integral_next, effort)])


def _build_law_any(model: PlatformModel, tuning: PITuning) -> ca.Function:
    """The PI step for any platform, packed input (3n + 6,) (module docstring: allocation).

    Feed-forward: the model's inverse dynamics at ``v_ahead`` and zero acceleration
    (minimum-norm torques); error projected onto range K (``RIGID_MOTION``).
    """
    n = model.n_wheels
    packed = ca.SX.sym("in", 3 * n + 6)
    phi, current = packed[0:n], packed[n : 2 * n]
    v_now, v_ahead = packed[2 * n : 2 * n + 3], packed[2 * n + 3 : 2 * n + 6]
    integral = packed[2 * n + 6 :]
    K = model.speed_matrix
    K_pinv = np.linalg.pinv(K)
    if tuning.feed_forward:
        feed_forward = model.inverse_dynamics(v_ahead, ca.SX.zeros(3), ca.SX.zeros(n))[2]
    else:
        feed_forward = ca.SX.zeros(n)
    error = ca.DM(K) @ v_now - phi
    kp_arr, ki_arr = tuning.gains_for(n)
    kp, ki = ca.DM(kp_arr), ca.DM(ki_arr)
    c = model.motor_constants
    if tuning.allocation is PIAllocation.RIGID_MOTION:
        projector = K @ K_pinv  # P = K·K⁺ = I − Z·Zᵀ
        gain = np.broadcast_to(c.torque_constant_nm_per_a / c.resistance_ohm, (n,))
        allocate = ca.DM(projector * gain[None, :] / gain[:, None])  # Π = G⁻¹·P·G
        project = ca.DM(projector)
    else:
        allocate = project = ca.DM.eye(n)
    error = project @ error
    raw = feed_forward + allocate @ (kp * error + integral)
    u_max = model.supply_voltage_v
    voltages = ca.fmin(ca.fmax(raw, -u_max), u_max)
    integral_next = integral + tuning.sample_time_s * (
        project @ (ki * error + tuning.anti_windup_gain_per_s * (voltages - raw))
    )
    if model.n_wheels == 3:  # the state is φ itself
        state = ca.vertcat(phi, current)
    else:
        state = ca.vertcat(ca.DM(K_pinv) @ phi, current)
    effort = model.friction_effort_quasi_steady(state, voltages, ca.SX.zeros(n))
    return ca.Function("pi_law", [packed], [ca.vertcat(voltages, integral_next, effort)])
