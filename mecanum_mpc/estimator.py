"""State and load-torque estimation: an extended Kalman filter on the 6-state model augmented
with the three load torques M_w of eq. (21) as random-walk disturbance states.

The augmented state is z = (ω_1..3, i_1..3, M_w1..3) [rad/s, A, N·m]; the measurement is what
the robot has: encoder speeds and currents, y = (ω, i) + noise. Each sample the filter

1. predicts with the model linearised at the current estimate and discretised exactly (zero-order
   hold of the voltage actually held over the last period, affine term included), and
2. corrects with the new measurement.

A constant unknown load torque, and the steady part of an unknown payload or friction, then
appear in M̂_w, which an MPC uses as its disturbance input so that it settles without offset.
The load torques are observable through the speeds: at the wheel they act like the drive torque,
so a mismatch between the currents (torque produced) and the acceleration they should cause is
attributed to M_w.

Lost samples. A channel marked lost in the :class:`~mecanum_mpc.signals.Measurement` is skipped:
the correction uses only the rows of the channels that arrived (a wholly lost sample leaves the
prediction as it is, with its grown covariance), so a dropout neither stops the filter nor
pulls the estimate towards a NaN.

Any n. For a platform of n >= 4 wheels the model state is x = (ν, i) (size 3 + n) and the
sample's channels are (φ, i) = T·x, T = diag(K, I): the correction uses the rows of T of the
channels that arrived. The loads: the body feels the per-wheel load torques only through

    Q_w = A·M_w,   A = Kᵀ·diag(1/n_g)   (shape 3 × n; [N, N, N·m]),

the generalised load on (v_x, v_y, ω) (the motor torques act through Kᵀ and a load enters
each motor as M_w/n_g, eq. 19). The n − 3 combinations of M_w in the null space of A move
nothing: the contact forces carry them (the wheels pushing against each other), and no body
motion or current reveals them. So the filter estimates the observable part: its disturbance
states are Q_w (3 random walks), and the per-wheel loads it reports are the minimum-norm ones
that produce it, M̂_w = Aᵀ·(A·Aᵀ)⁻¹·Q̂_w (:attr:`StateEstimate.load_torque`; zero in the
unobservable directions). Any per-wheel load with the same Q_w moves the robot identically,
so a controller that takes M̂_w predicts the same motion. Its noise model carries over: a
per-wheel walk σ gives A·Aᵀ·σ² on Q_w, a motor-speed process noise σ gives K⁺·K⁺ᵀ·σ² on ν.
For three wheels A is invertible and this is the per-wheel estimate above, computed as
before.

Slip. A slipping wheel's contact force is capped at μ·N, and the rest of its torque spins it
up: the filter, whose model assumes rolling, would read that as a load torque (it did: ±16 N·m
within three steps on a slippery floor). :meth:`LoadTorqueEstimator.set_slipping` marks the
wheels a traction estimator (:mod:`mecanum_mpc.traction`) found slipping; until it is called
again the filter **freezes** their load torques: their Kalman gain rows are zeroed (the
correction leaves them as they are; the Joseph update keeps P consistent for any gain) and
their random walk adds no covariance. The state channels are still corrected. For n >= 4 the
loads are the three generalised ones, each fed by every wheel, so a slip on any wheel freezes
all three. With no wheel marked (the default) the filter is exactly as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.casadi_lock import builds_casadi
from mecanum_mpc.linear import Linearizer, discretize_zoh
from mecanum_mpc.model import Coordinates, PlatformModel
from mecanum_mpc.signals import Measurement

N_AUGMENTED = 9
"""Size of the paper robot's augmented state (ω, i, M_w); n_states + 3 in general."""


@dataclass(frozen=True)
class EstimatorTuning:
    """Noise model of the Kalman filter (standard deviations, SI units).

    Attributes
    ----------
    speed_noise_std_rad_s : encoder speed noise  [rad/s]
    current_noise_std_a : current-sensor noise  [A]
    speed_process_std : unmodelled speed change per sample  [rad/s]
    current_process_std : unmodelled current change per sample  [A]
    load_torque_walk_std : random-walk step of each load torque per sample  [N·m]; larger
        tracks changing loads faster and passes more noise into M̂_w
    initial_load_torque_std : prior uncertainty of M_w  [N·m]
    """

    speed_noise_std_rad_s: float = 0.5
    current_noise_std_a: float = 0.05
    speed_process_std: float = 0.2
    current_process_std: float = 0.2
    load_torque_walk_std: float = 0.01
    initial_load_torque_std: float = 1.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"EstimatorTuning.{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class StateEstimate:
    """Filter output after a measurement update.

    Shapes for the paper's robot; for n wheels replace 6 by 3 + n (state) or 2n (channels)
    and 9 by 6 + n.

    Attributes
    ----------
    state : x̂ = (ω, i), shape (6,)  [rad/s, A]: the model state ((ν, i) for n >= 4)
    load_torque : M̂_w, shape (3,)  [N·m]: per wheel (minimum-norm for n >= 4, module docstring)
    covariance : shape (9, 9), of (ω, i, M_w) (of (ν, i, Q_w) for n >= 4)
    innovation : y − ŷ before the update, shape (6,)  [rad/s, A]; NaN for a lost channel
    generalised_load : Q̂_w = A·M̂_w, shape (3,) [N, N, N·m]: the observable load (n >= 4; for
        n = 3 the same map of the per-wheel estimate)
    channels : the estimated channels (φ̂, î), shape (2n,) [rad/s, A]
    """

    state: NDArray[np.float64]
    load_torque: NDArray[np.float64]
    covariance: NDArray[np.float64]
    innovation: NDArray[np.float64]
    generalised_load: NDArray[np.float64] | None = None
    channels: NDArray[np.float64] | None = None

    @property
    def measurement(self) -> Measurement:
        """The estimate in the shape of a measurement, for a controller that wants one."""
        y = self.state if self.channels is None else self.channels
        n = y.shape[0] // 2
        return Measurement(motor_speeds=y[:n], currents=y[n:])


class LoadTorqueEstimator:
    """Extended Kalman filter for (ω, i, M_w) from encoder speeds and currents.

    Parameters
    ----------
    model : the controller's model (its parameters are what the filter believes)
    sample_time_s : period between measurements  [s]
    tuning : noise model
    """

    @builds_casadi
    def __init__(
        self,
        model: PlatformModel,
        sample_time_s: float,
        tuning: EstimatorTuning | None = None,
    ) -> None:
        if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
            raise ValueError(f"sample_time_s must be > 0, got {sample_time_s!r}")
        self.model = model
        self.sample_time_s = float(sample_time_s)
        self.tuning = tuning or EstimatorTuning()
        self._linearizer = Linearizer(model)
        t = self.tuning
        n = self.n_wheels = model.n_wheels
        self._nx = model.n_states
        self._nz = self._nx + 3
        gear = np.broadcast_to(model.motor_constants.gear_ratio, (n,))
        self._gen = model.speed_matrix.T / gear[None, :]  # A = Kᵀ·diag(1/n_g), (3, n)
        if model.coordinates is Coordinates.MOTOR_SPEEDS:
            self._T = self._load_map = None  # the paper's filter, unchanged
            speed_cov = np.eye(3)
            load_cov = np.eye(3)
        else:
            K = model.speed_matrix
            k_pinv = np.linalg.pinv(K)
            self._T = np.block([[K, np.zeros((n, n))], [np.zeros((n, 3)), np.eye(n)]])
            # M_w = Aᵀ·(A·Aᵀ)⁻¹·Q_w: the minimum-norm per-wheel loads of a generalised load.
            self._load_map = self._gen.T @ np.linalg.inv(self._gen @ self._gen.T)
            speed_cov = k_pinv @ k_pinv.T
            load_cov = self._gen @ self._gen.T
        self._speed_cov, self._load_cov = speed_cov, load_cov
        self._Q = _block_diag(
            t.speed_process_std**2 * speed_cov,
            t.current_process_std**2 * np.eye(n),
            t.load_torque_walk_std**2 * load_cov,
        )
        self._R = np.diag([t.speed_noise_std_rad_s**2] * n + [t.current_noise_std_a**2] * n)
        self._frozen = np.zeros(self._nz - self._nx, dtype=bool)
        self.reset()

    def reset(self, state: NDArray | None = None, load_torque: NDArray | None = None) -> None:
        """Restart. ``state`` and ``load_torque`` are the prior at the instant of the first
        measurement (default: the first measurement itself, and zero load torque)."""
        nx, n = self._nx, self.n_wheels
        x = np.zeros(nx) if state is None else np.asarray(state, dtype=float)
        d = np.zeros(n) if load_torque is None else np.asarray(load_torque, dtype=float)
        if x.shape != (nx,) or d.shape != (n,):
            raise ValueError(
                f"reset needs state ({nx},) and load_torque ({n},), got {x.shape}, {d.shape}"
            )
        if self._load_map is not None:
            d = self._gen @ d  # only the generalised load is observable (module docstring)
        self._z = np.r_[x, d]
        t = self.tuning
        self._P = _block_diag(
            t.speed_noise_std_rad_s**2 * self._speed_cov,
            t.current_noise_std_a**2 * np.eye(n),
            t.initial_load_torque_std**2 * self._load_cov,
        )
        self._prior_state = state is not None
        self._started = False

    def set_slipping(self, slipping: NDArray | None) -> None:
        """Freeze the load torques of the wheels marked True (shape (n,)), from the next update
        on, until called again; None or all False unfreezes (module docstring, "Slip")."""
        n = self.n_wheels
        mask = np.zeros(n, dtype=bool) if slipping is None else np.asarray(slipping, dtype=bool)
        if mask.shape != (n,):
            raise ValueError(f"slipping must have shape ({n},), got {mask.shape}")
        if self._load_map is None:
            self._frozen = mask.copy()
        else:
            self._frozen = np.full(3, bool(mask.any()))

    @property
    def frozen_loads(self) -> NDArray[np.bool_]:
        """Which disturbance states are frozen now (shape (3,) for n >= 4, else (n,))."""
        return self._frozen.copy()

    @property
    def estimate(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Current (x̂ (3 + n,), M̂_w (n,)): the model state and the per-wheel loads."""
        return self._z[: self._nx].copy(), self._loads(self._z[self._nx :])

    def _loads(self, d: NDArray) -> NDArray[np.float64]:
        return d.copy() if self._load_map is None else self._load_map @ d

    def _channels(self, x: NDArray) -> NDArray[np.float64]:
        return x if self._T is None else self._T @ x

    def update(self, measurement: Measurement, held_voltages: NDArray) -> StateEstimate:
        """Predict over the last period under ``held_voltages``, then correct with ``measurement``.

        Parameters
        ----------
        measurement : the new sample; its lost channels are skipped (module docstring)
        held_voltages : shape (n,)  [V], the voltages applied over the period that just ended

        The first call after ``reset()`` does not predict: it corrects the prior (or, without
        one, takes the measured channels as the state) with the measurement.
        """
        n, nx = self.n_wheels, self._nx
        u = np.asarray(held_voltages, dtype=float)
        if u.shape != (n,) or not np.all(np.isfinite(u)):
            raise ValueError(f"held_voltages must be {n} finite numbers, got {held_voltages!r}")
        if not isinstance(measurement, Measurement) or measurement.n_wheels != n:
            raise ValueError(
                f"measurement must be a Measurement of {n} wheels, got {measurement!r}"
            )
        y, seen = measurement.state, measurement.valid
        if self._started:
            self._predict(u)
        else:
            # The prior describes the instant of the first measurement: nothing to predict.
            if not self._prior_state:
                self._take_first(y, seen)
            self._started = True
        innovation = np.where(seen, y - self._channels(self._z[:nx]), np.nan)
        if seen.any():
            self._correct(np.flatnonzero(seen), innovation)
        x = self._z[:nx].copy()
        loads = self._loads(self._z[nx:])
        return StateEstimate(
            state=x,
            load_torque=loads,
            covariance=self._P.copy(),
            innovation=innovation,
            generalised_load=self._gen @ loads,
            channels=None if self._T is None else self._T @ x,
        )

    def peek_update(self, measurement: Measurement, held_voltages: NDArray) -> StateEstimate:
        """What :meth:`update` would return now, leaving the filter as it was.

        For a controller that prepares its next solve before the sample arrives (an
        offset-free wrapper's ``prepare``): the estimate, and so the load handed on, is the
        one the real update computes from the same sample, to the bit.
        """
        kept = self._z.copy(), self._P.copy(), self._started
        try:
            return self.update(measurement, held_voltages)
        finally:
            self._z, self._P, self._started = kept

    def _take_first(self, y: NDArray, seen: NDArray[np.bool_]) -> None:
        """Without a prior, the first sample's channels are the state (speeds by least
        squares for n >= 4, from the speeds that arrived when they still fix ν)."""
        n, nx = self.n_wheels, self._nx
        if self._T is None:
            self._z[:nx] = np.where(seen, y, self._z[:nx])
            return
        self._z[3:nx] = np.where(seen[n:], y[n:], self._z[3:nx])
        K = self.model.speed_matrix[seen[:n]]
        if np.linalg.matrix_rank(K) == 3:
            self._z[:3] = np.linalg.lstsq(K, y[:n][seen[:n]], rcond=None)[0]

    def _correct(self, rows: NDArray[np.intp], innovation: NDArray) -> None:
        """Kalman correction with the measured channels ``rows`` (H selects them)."""
        R = self._R[np.ix_(rows, rows)]
        if self._T is None:
            S = self._P[np.ix_(rows, rows)] + R
            K = self._freeze(np.linalg.solve(S, self._P[rows, :]).T)
            self._z = self._z + K @ innovation[rows]
            I_KH = np.eye(self._nz)
            I_KH[:, rows] -= K
        else:  # H = the rows of [T, 0]
            H = np.zeros((rows.shape[0], self._nz))
            H[:, : self._nx] = self._T[rows]
            PH = self._P @ H.T
            K = self._freeze(np.linalg.solve(H @ PH + R, PH.T).T)
            self._z = self._z + K @ innovation[rows]
            I_KH = np.eye(self._nz) - K @ H
        # Joseph form keeps P symmetric positive semi-definite.
        self._P = I_KH @ self._P @ I_KH.T + K @ R @ K.T

    def _freeze(self, gain: NDArray) -> NDArray:
        """``gain`` with the rows of frozen loads zeroed (a slipping wheel: no correction)."""
        if self._frozen.any():
            gain[self._nx + np.flatnonzero(self._frozen), :] = 0.0
        return gain

    def _predict(self, u: NDArray) -> None:
        nx = self._nx
        x, d = self._z[:nx], self._z[nx:]
        w = self._loads(d)
        lin = discretize_zoh(self._linearizer(x, u, w), self.sample_time_s)
        bwd = lin.Bwd if self._load_map is None else lin.Bwd @ self._load_map
        F = np.eye(self._nz)
        F[:nx, :nx] = lin.Ad
        F[:nx, nx:] = bwd
        self._z = np.r_[lin.Ad @ x + lin.Bd @ u + lin.Bwd @ w + lin.cd, d]
        Q = self._Q
        if self._frozen.any():
            Q = Q.copy()
            frozen = self._nx + np.flatnonzero(self._frozen)
            Q[frozen, :] = 0.0
            Q[:, frozen] = 0.0
        self._P = F @ self._P @ F.T + Q


def _block_diag(*blocks: NDArray) -> NDArray[np.float64]:
    size = sum(b.shape[0] for b in blocks)
    out = np.zeros((size, size))
    k = 0
    for b in blocks:
        out[k : k + b.shape[0], k : k + b.shape[0]] = b
        k += b.shape[0]
    return out
