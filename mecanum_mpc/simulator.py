"""The full plant: 6 + 2n states, wheel slip, pose, motor driver, disturbances and sensor noise.

More faithful than the controllers' 6-state model (:mod:`mecanum_mpc.model`), so that model
mismatch is real and a violated friction constraint has consequences.

Any platform of n >= 3 wheels (:class:`~mecanum_mpc.platform.Platform`); the paper's robot
(``PlatformParams``, n = 3) keeps its scalar expressions and its numbers bit-for-bit.

State (6 + 2n; 12 for the paper's robot): motor speeds φ (n) [rad/s], armature currents i (n)
[A], body velocity
u* = (v_x, v_y, ω_R) [m/s, m/s, rad/s] — a state of its own, no longer tied to the wheel speeds
once a wheel slips — and the world pose (X, Y, θ) [m, m, rad].

Wheel–ground contact. The slip velocity along roller axis r_i is s_i = E_i·u* − (R cos α/n)·φ_i
(E from :func:`mecanum_mpc.kinematics.contact_matrix`): the contact point's velocity along r_i
minus what the turning wheel carries. The contact force on the body acts along r_i (a free roller
transmits nothing across it) and follows the regularised Coulomb law

    F_i = −μ_i·N_i·tanh(s_i/s0),     N_i = m_R·g/3 (eq. 33) for the paper's robot,

bounded by μ_i·N_i. True normal loads and floors (issue 13): with a CG height h > 0 the loads
come from the load transfer at the inertial acceleration (:mod:`mecanum_mpc.load_transfer`),
and with a :class:`~mecanum_mpc.floor.FloorMap` (``PlantConfig.floor``) μ_i is the floor's under
wheel i's world contact point. Both are evaluated inside the compiled integrator at the start
of every substep and held over it; the loads–forces loop is solved jointly in closed form there
(:mod:`mecanum_mpc._plant_contact`). h = 0 and no floor map reproduce the constant μ·m·g/n.

Equations of motion, built from the model's blocks (for n wheels, E is n × 3):

    M_b·u̇* + c(u*) = Eᵀ·F                     (body, rotating frame)
    J_u·φ̇ = k_m·i − b·φ − M_w/n − (R cos α/n)·F  (each drive, eq. 19 with the contact torque)
    L_A·i̇ = u_n − R_A·i − φ/k_n               (eq. 18)
    (Ẋ, Ẏ) = Rot(θ)·(v_x, v_y),  θ̇ = ω_R.

Choice of s0 (default 1 mm/s). While a wheel rolls, |F| < μN and the law gives a slip of
s0·atanh(|u_m|): 0.55 mm/s at a friction effort of 0.5, 1.5 mm/s at 0.9, i.e. ≲ 0.15 % of a
1 m/s motion, so in gentle motion the body follows the 6-state model (its s0 → 0 limit) that
closely. Smaller s0 only stiffens the contact (the rolling slip mode sits at
−μN/(s0·m_eff) ≈ −7·10⁴ 1/s with m_eff = J_u·(n/(R cos α))² ≈ 0.75 kg) without changing
anything a controller could see.

Driver. Commanded voltages are clipped to ±U_max (every clip is reported); an optional current
limiter lowers the voltage so that the quasi-steady current (u − φ/k_n)/R_A stays within
±I_max (using the speed at the start of each integrator substep).

Faults (:attr:`PlantConfig.faults`, :mod:`mecanum_mpc.faults`): lost samples (dropout, burst),
a stuck encoder, a lost current sensor, a dead driver (0 V). A lost sample comes back as a
:class:`~mecanum_mpc.signals.Measurement` with the channel marked invalid, never as an error.

Integration: see :class:`mecanum_mpc._plant_integrator.IntegratorSettings` — a graded fixed
grid of L-stable SDIRK2 substeps, one compiled CasADi call per control interval, with peaks of
the friction effort and slip taken over every stage point (the current answers a voltage step
in < 1 ms, so the effort peaks between samples).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from mecanum_mpc import _plant_integrator as integ
from mecanum_mpc._plant_integrator import IntegratorSettings
from mecanum_mpc._plant_interval import OutputLayout, build_interval_function
from mecanum_mpc.faults import FaultInjector
from mecanum_mpc.floor import FloorMap
from mecanum_mpc.imu import IMUSensor
from mecanum_mpc.localisation import LocalisationSensor
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.plant_config import PlantConfig
from mecanum_mpc.plant_state import DEFAULT_SLIP_VELOCITY_SCALE_M_S, PlantState
from mecanum_mpc.platform import Platform
from mecanum_mpc.signals import IMUReading, Measurement

__all__ = [
    "DEFAULT_SLIP_VELOCITY_SCALE_M_S",
    "IntegratorSettings",
    "PlantConfig",
    "PlantState",
    "Simulator",
    "StepReport",
]

FloatArray = NDArray[np.float64]
_REPORT_KEYS = (
    "state",
    "energy",
    "residual",
    "limited",
    "effort_end",
    "effort_peak",
    "demanded_end",
    "demanded_peak",
    "slip_end",
    "slip_peak",
    "load_end",
    "mu_end",
)


@dataclass(frozen=True, eq=False)
class StepReport:
    """What happened in the plant over one control interval [t, t + dt].

    Peaks are maxima of the absolute value over every stage point of every integrator substep
    in (t, t + dt] (a grid that starts at 25 µs after the voltage change; see
    IntegratorSettings), so they capture the between-sample peak. All arrays shape (n,).

    Attributes
    ----------
    time_s, dt_s : start and length of the interval [s]
    commanded_voltages : the controller's command this step [V]
    applied_voltages : what the driver applied over the interval, after the optional delay,
        the ±U_max clip and a dead driver's 0 V [V] (before the current limiter, which acts
        within the interval)
    clipped : per wheel, True where the applied command exceeded ±U_max and was clipped
    current_limited : per wheel, True where the current limiter lowered the voltage
    friction_effort_end : F_i/(μN_i) at t + dt, signed [-]; |·| < 1 always (the contact
        force is bounded); ≈ ±1 means the wheel slips
    friction_effort_peak : max |F_i/(μN_i)| over the interval [-]
    demanded_friction_effort_end : the rigid model's friction effort at the true (φ, i),
        i.e. the traction the drive torques would need if the wheels rolled (eq. 35) [-]; for
        n >= 4 the model's contact forces from each wheel's torque balance at the body
        velocity K⁺·φ; relative to the floor's true μ under each wheel
    demanded_friction_effort_peak : its max |·| over the interval [-]; > 1 means the
        command asked for more traction than the floor gives
    slip_velocity_end : s_i at t + dt [m/s]
    slip_velocity_peak : max |s_i| over the interval [m/s]
    electrical_energy_j : ∫ u·i dt, energy drawn from the supply (negative when braking) [J]
    copper_loss_j : ∫ R_A·|i|² dt [J]
    damping_loss_j : ∫ b·|φ|² dt [J]
    friction_dissipation_j : ∫ μN·Σ s_i·tanh(s_i/s0) dt >= 0, lost in wheel slip [J]
    load_work_j : ∫ (M_w/n)·φ dt, work done against the load torques [J]
    solver_residual_m_s : largest residual of the friction equation at any stage [m/s]
    normal_loads_end_n : the true normal loads N_i at t + dt [N] (load transfer)
    friction_coefficient_end : the floor's μ_i under each wheel at t + dt [-]
    """

    time_s: float
    dt_s: float
    commanded_voltages: FloatArray
    applied_voltages: FloatArray
    clipped: NDArray[np.bool_]
    current_limited: NDArray[np.bool_]
    friction_effort_end: FloatArray
    friction_effort_peak: FloatArray
    demanded_friction_effort_end: FloatArray
    demanded_friction_effort_peak: FloatArray
    slip_velocity_end: FloatArray
    slip_velocity_peak: FloatArray
    electrical_energy_j: float
    copper_loss_j: float
    damping_loss_j: float
    friction_dissipation_j: float
    load_work_j: float
    solver_residual_m_s: float
    normal_loads_end_n: FloatArray
    friction_coefficient_end: FloatArray


class _IntervalRunner:
    """One compiled interval function for a fixed dt, called through preallocated buffers."""

    def __init__(self, function: ca.Function, substeps: FloatArray, n: int) -> None:
        self.function = function
        self._y = np.zeros(integ.plant_state_size(n))
        self._u = np.zeros(n)
        self._w = np.zeros(n)
        self._h = np.ascontiguousarray(substeps, dtype=float)
        self._out = np.zeros(OutputLayout(n)["size"])
        self._buffer, self._eval = function.buffer()
        for k, arr in enumerate((self._y, self._u, self._w, self._h)):
            self._buffer.set_arg(k, memoryview(arr))
        self._buffer.set_res(0, memoryview(self._out))

    def __call__(self, y: FloatArray, u: FloatArray, w: FloatArray) -> FloatArray:
        self._y[:] = y
        self._u[:] = u
        self._w[:] = w
        self._eval()
        return self._out.copy()


_Geometry = PlatformParams | Platform


@lru_cache(maxsize=32)
def _equations(
    params: _Geometry, law: integ.ContactLaw, floor: FloorMap | None
) -> integ.PlantEquations:
    return integ.PlantEquations(params, law, floor)


@lru_cache(maxsize=32)
def _substep(
    params: _Geometry, law: integ.ContactLaw, floor: FloorMap | None, settings: IntegratorSettings
) -> ca.Function:
    # Cached across Simulator instances: the JIT compile (~0.5 s) is the costly part.
    return _equations(params, law, floor).build_substep(settings)


class Simulator:
    """The plant: ``reset(state)``, then ``step(voltages, dt)`` -> what the robot measures.

    Parameters
    ----------
    config : plant description (true parameters, contact law, driver, disturbances).

    Attributes
    ----------
    config : the plant description
    ode : CasADi Function (y (6 + 2n), u (n), w (n)) -> ẏ, the plant ODE (for reference
        solutions; the simulator itself integrates the same equations in eliminated form)
    n_wheels : n
    """

    def __init__(self, config: PlantConfig | None = None) -> None:
        self.config = PlantConfig() if config is None else config
        if not isinstance(self.config, PlantConfig):
            raise ValueError(f"config must be a PlantConfig, got {type(config).__name__}")
        cfg = self.config
        self._law = integ.ContactLaw(cfg.slip_velocity_scale_m_s, cfg.current_limit_a)
        self._eqs = _equations(cfg.params, self._law, cfg.floor)
        self._substep = _substep(cfg.params, self._law, cfg.floor, cfg.integrator)
        self._runners: dict[float, _IntervalRunner] = {}
        self._load = np.asarray(cfg.load_torque_nm, dtype=float)
        self._u_max = cfg.params.supply_voltage_v
        self.n_wheels = n = cfg.n_wheels
        self._layout = {k: OutputLayout(n)[k] for k in _REPORT_KEYS}
        self.ode: ca.Function = self._eqs.ode
        self.reset()

    # Interface -----------------------------------------------------------------------------
    def reset(self, initial_state: PlantState | None = None) -> Measurement:
        """Start again at ``initial_state`` (default at rest), time 0, empty history."""
        n = self.n_wheels
        if initial_state is None:
            initial_state = PlantState.at_rest(n_wheels=n)
        if not isinstance(initial_state, PlantState):
            raise ValueError(
                f"initial_state must be a PlantState, got {type(initial_state).__name__}"
            )
        if initial_state.n_wheels != n:
            raise ValueError(
                f"initial_state has {initial_state.n_wheels} wheels, the plant has {n}"
            )
        self._y = initial_state.as_vector()
        self._state = initial_state
        self._time = 0.0
        self._history: list[StepReport] = []
        self._pending = np.zeros(n)
        self._rng = np.random.default_rng(self.config.seed)
        self._faults = FaultInjector(self.config.faults, self.config.seed, n)
        fixes = self.config.localisation
        self._fixes = None if fixes is None else LocalisationSensor(fixes, self.config.seed)
        imu = self.config.imu
        self._imu = None if imu is None else IMUSensor(imu, self.config.seed)
        self._applied = np.zeros(n)
        return self._measure()

    def step(self, voltages: NDArray, dt: float) -> Measurement:
        """Hold ``voltages`` [V], shape (n,), for ``dt`` [s]; return the measurement at t + dt.

        Raises ValueError (state, time and history unchanged) for a wrong shape, a NaN or
        infinite voltage, or a non-positive or non-finite ``dt``.
        """
        command = np.array(voltages, dtype=float)
        if command.shape != (self.n_wheels,):
            raise ValueError(
                f"voltages must have shape ({self.n_wheels},), one per wheel, got {command.shape}"
            )
        if not np.isfinite(command).all():
            raise ValueError(f"voltages must be finite, got {command.tolist()}")
        if isinstance(dt, bool) or not isinstance(dt, int | float | np.floating):
            raise ValueError(f"dt must be a number of seconds, got {dt!r}")
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a positive finite time in s, got {dt!r}")

        if self.config.actuation_delay_steps:
            target, self._pending = self._pending, command
        else:
            target = command
        clipped = np.minimum(np.maximum(target, -self._u_max), self._u_max)
        applied = self._faults.actuate(self._time, clipped)
        out = self._runner(dt)(self._y, applied, self._load)
        lay = self._layout
        y_new = out[lay["state"]]
        if not np.isfinite(y_new).all():
            # Cannot happen for finite inputs with the L-stable scheme; never hide it.
            raise FloatingPointError(f"plant integration produced {y_new.tolist()}")
        energy = out[lay["energy"]]
        report = StepReport(
            time_s=self._time,
            dt_s=dt,
            commanded_voltages=command,
            applied_voltages=applied,
            clipped=clipped != target,
            current_limited=out[lay["limited"]] > 0.5,
            friction_effort_end=out[lay["effort_end"]],
            friction_effort_peak=out[lay["effort_peak"]],
            demanded_friction_effort_end=out[lay["demanded_end"]],
            demanded_friction_effort_peak=out[lay["demanded_peak"]],
            slip_velocity_end=out[lay["slip_end"]],
            slip_velocity_peak=out[lay["slip_peak"]],
            electrical_energy_j=float(energy[0]),
            copper_loss_j=float(energy[1]),
            damping_loss_j=float(energy[2]),
            friction_dissipation_j=float(energy[3]),
            load_work_j=float(energy[4]),
            solver_residual_m_s=float(out[lay["residual"]]),
            normal_loads_end_n=out[lay["load_end"]],
            friction_coefficient_end=out[lay["mu_end"]],
        )
        self._y = y_new
        self._state = None
        self._applied = applied
        self._time += dt
        self._history.append(report)
        return self._measure()

    @property
    def state(self) -> PlantState:
        """The true state now."""
        if self._state is None:
            self._state = PlantState.from_vector(self._y, self.n_wheels)
        return self._state

    @property
    def state_vector(self) -> FloatArray:
        """The true state now as (φ, i, u*, pose), shape (6 + 2n,) (a copy)."""
        return self._y.copy()

    @property
    def time_s(self) -> float:
        """Simulated time since ``reset`` [s]."""
        return self._time

    @property
    def last_step(self) -> StepReport | None:
        """Report of the most recent ``step`` (None right after ``reset``)."""
        return self._history[-1] if self._history else None

    @property
    def history(self) -> tuple[StepReport, ...]:
        """Reports of every step since ``reset``, oldest first."""
        return tuple(self._history)

    @property
    def params(self) -> PlatformParams | Platform:
        """The true platform parameters (as given to the config)."""
        return self.config.params

    @property
    def platform(self) -> Platform:
        """The true platform as a :class:`Platform`."""
        return self.config.platform

    @property
    def model(self) -> PlatformModel:
        """The rigid model of the true platform (the one the demanded effort uses)."""
        return self._eqs.model

    def holding_voltages(self, state: PlantState | None = None) -> FloatArray:
        """Voltages R_A·i + φ/k_n that keep the currents of ``state`` (default: now) steady
        (the model's :attr:`~mecanum_mpc.model.PlatformModel.holding_voltage`, eq. 18)."""
        s = self.state if state is None else state
        return np.array(self.model.holding_voltage(s.motor_speeds, s.currents)).ravel()

    def substeps(self, dt: float) -> FloatArray:
        """The integrator's substep lengths for a control interval ``dt`` [s]."""
        return self.config.integrator.substeps(dt)

    # Internals ------------------------------------------------------------------------------
    def _runner(self, dt: float) -> _IntervalRunner:
        runner = self._runners.get(dt)
        if runner is None:
            h = self.config.integrator.substeps(dt)
            function = build_interval_function(self._eqs, self._substep, h.size)
            runner = _IntervalRunner(function, h, self.n_wheels)
            self._runners[dt] = runner
        return runner

    def _measure(self) -> Measurement:
        cfg, n = self.config, self.n_wheels
        speeds = self._y[0:n].copy()
        currents = self._y[n : 2 * n].copy()
        if cfg.speed_noise_std_rad_s > 0.0:
            speeds += self._rng.normal(0.0, cfg.speed_noise_std_rad_s, n)
        if cfg.speed_quantum_rad_s > 0.0:
            speeds = cfg.speed_quantum_rad_s * np.round(speeds / cfg.speed_quantum_rad_s)
        if cfg.current_noise_std_a > 0.0:
            currents += self._rng.normal(0.0, cfg.current_noise_std_a, n)
        measurement = self._faults.measure(self._time, speeds, currents)
        if self._imu is not None:
            measurement = dataclasses.replace(measurement, imu=self._imu_reading())
        if self._fixes is not None:
            fix = self._fixes.read(self._time, self._y[2 * n + 3 : 2 * n + 6])
            if fix is not None:
                measurement = dataclasses.replace(measurement, pose=fix)
        return measurement

    def _imu_reading(self) -> IMUReading:
        """The IMU's sample now: the true ν and ν̇ (the plant ODE at the state reached)."""
        if not self._imu.due(self._time):
            return self._imu.hold()
        n = self.n_wheels
        y_dot = np.array(self.ode(self._y, self._applied, self._load)).ravel()
        velocity = self._y[2 * n : 2 * n + 3]
        return self._imu.sample(self._time, velocity, y_dot[2 * n : 2 * n + 3])
