"""The robot's world pose from wheel odometry and late localisation fixes: an EKF with a buffer.

State p = (X, Y, θ) [m, m, rad], covariance P (3 × 3).

Prediction (odometry). At each control instant the body velocity comes from the measured wheel
speeds through the model's kinematics, ν = K⁺·φ (:func:`mecanum_mpc.kinematics.speed_matrix`;
the inverse for three wheels, least squares over the wheels read for n >= 4; with fewer than
three usable wheels the last velocity is held, with :attr:`PoseEstimatorConfig.lost_velocity_std`
more uncertainty). With an IMU (``Measurement.imu``, when the robot has one and
:attr:`~PoseEstimatorConfig.use_imu`), the gyroscope's yaw rate replaces the wheels' ω. Over an
interval [t_{k−1}, t_k] of length h the pose moves by one exact step of the planar kinematics
(:func:`~mecanum_mpc.kinematics.planar_pose_step`) at the mean of the two instants' velocities,
and

    P ← F·P·Fᵀ + G·Σ_ν·Gᵀ,   F = ∂p⁺/∂p,  G = ∂p⁺/∂ν (first order in ω·h),

    Σ_ν = K⁺·σ_φ²·K⁺ᵀ  +  diag(r·ν)²·(1 s)/h,

the first term the encoders' white noise per sample, the second a random walk of the odometry
(slip, wheel radius) whose position error after T seconds at speed |v| has standard deviation
r·|v|·√(T·1 s), independent of the sample time.

Correction (fixes). A fix z (:class:`~mecanum_mpc.signals.PoseMeasurement`) describes the pose at
its own time stamp s, older than now by the sensor's latency. The filter keeps the last
:attr:`~PoseEstimatorConfig.history_s` seconds of its instants (pose, covariance, and the
velocity that led to each); it goes back to s (splitting an interval if s falls inside one),
applies the update there,

    S = P + R,  K = P·S⁻¹,  p ← p + K·(z − p),  P ← (I − K)·P   (the heading innovation wrapped),

and propagates again through the stored odometry to now. The result is exactly the filter that
had the fix at time s. R is the fix's stated noise unless the configuration gives one. A fix
whose Mahalanobis distance (z − p)ᵀ·S⁻¹·(z − p) exceeds :attr:`~PoseEstimatorConfig.gate` is
rejected as an outlier. With ``latency_compensation`` False the filter applies every fix as if
it described the pose now (the delay ignored): a baseline to measure the buffer against.

Implementation. The per-step path works on Python floats, not 3 × 3 arrays (whose construction
and small products cost more than the arithmetic): a pose is a tuple (X, Y, θ), a covariance
the tuple of its upper triangle (P_xx, P_xy, P_xθ, P_yy, P_yθ, P_θθ); arrays are made only for
the :class:`PoseEstimate` handed out. The buffer's instants are updated in place by a replay.
"""

from __future__ import annotations

import enum
import math
import operator
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mecanum_mpc.kinematics import speed_matrix
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform
from mecanum_mpc.pose_algebra import (
    UPPER,
    BodyStep,
    Sym3,
    Vec3,
    advance,
    body_step,
    full,
    inverse_sym,
    product,
    quadratic,
    sym_upper,
)
from mecanum_mpc.signals import Measurement, PoseMeasurement

__all__ = ["FixOutcome", "PoseEstimate", "PoseEstimator", "PoseEstimatorConfig"]

FloatArray = NDArray[np.float64]
CHI2_3DOF_999 = 16.266
"""The 99.9 % quantile of χ² with 3 degrees of freedom: the default outlier gate."""
_EPS_S = 1e-9


def _nonnegative(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"PoseEstimatorConfig.{name} must be a finite number, got {value!r}")
    if value < 0.0:
        raise ValueError(f"PoseEstimatorConfig.{name} must be >= 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class PoseEstimatorConfig:
    """Noise model and policy of :class:`PoseEstimator` (SI units).

    Attributes
    ----------
    speed_noise_std_rad_s : σ_φ, white noise of each measured motor speed [rad/s]
    relative_drift_std : r, the odometry's random-walk error relative to speed [1/√s]
        (module docstring): 0.005 = 5 mm of position uncertainty per √s at 1 m/s. The
        default is a compromise: the simulated robot's rolling wheels drift some ten times
        less (r ≈ 3·10⁻⁴, where the filter is consistent), a slipping wheel far more (which
        no r describes: the gate and ``max_rejections`` handle it);
        ``benchmarks/bench_pose_estimator.py`` measures the result
    yaw_rate_noise_std_rad_s : the gyroscope's yaw-rate error, bias included [rad/s]
    lost_velocity_std : extra σ of each velocity component while the wheels cannot give it
        [m/s, rad/s]
    initial_position_std_m, initial_heading_std_rad : σ of the pose given to ``reset``
    fix_position_std_m, fix_heading_std_rad : the fixes' noise [m], [rad]; None (default) =
        what each fix states (``PoseMeasurement.position_std_m``, ``heading_std_rad``)
    latency_compensation : apply each fix at its time stamp (True) or as if it were now
    history_s : how far back the buffer reaches [s]; an older fix is refused (``TOO_OLD``)
    gate : Mahalanobis-distance² above which a fix is rejected, None = accept every fix
    max_rejections : after this many fixes in a row rejected, the next one is applied all
        the same, with the covariance first widened by the squared innovation (a slip, not a
        run of outliers, is then the likely cause: without this the filter would refuse every
        fix once its odometry had slipped far enough)
    use_imu : take ω from ``Measurement.imu`` when a sample has one
    """

    speed_noise_std_rad_s: float = 0.3
    relative_drift_std: float = 0.005
    yaw_rate_noise_std_rad_s: float = 0.01
    lost_velocity_std: float = 0.2
    initial_position_std_m: float = 0.0
    initial_heading_std_rad: float = 0.0
    fix_position_std_m: float | None = None
    fix_heading_std_rad: float | None = None
    latency_compensation: bool = True
    history_s: float = 0.5
    gate: float | None = CHI2_3DOF_999
    max_rejections: int = 3
    use_imu: bool = True

    def __post_init__(self) -> None:
        for name in (
            "speed_noise_std_rad_s",
            "relative_drift_std",
            "yaw_rate_noise_std_rad_s",
            "lost_velocity_std",
            "initial_position_std_m",
            "initial_heading_std_rad",
            "history_s",
        ):
            _nonnegative(name, getattr(self, name))
        for name in ("fix_position_std_m", "fix_heading_std_rad"):
            if getattr(self, name) is not None:
                _nonnegative(name, getattr(self, name))
        if self.gate is not None and _nonnegative("gate", self.gate) == 0.0:
            raise ValueError("PoseEstimatorConfig.gate must be > 0 (or None for no gate)")
        rejections = self.max_rejections
        if isinstance(rejections, bool) or not isinstance(rejections, int) or rejections < 0:
            raise ValueError(
                f"PoseEstimatorConfig.max_rejections must be an integer >= 0, got {rejections!r}"
            )
        for name in ("latency_compensation", "use_imu"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"PoseEstimatorConfig.{name} must be a bool")


class FixOutcome(enum.Enum):
    """What became of the fix a measurement carried."""

    NONE = "none"  # no fix arrived
    APPLIED = "applied"
    LOST = "lost"  # the sensor marked it lost
    REJECTED = "rejected"  # outside the gate
    TOO_OLD = "too_old"  # older than the buffer


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """The estimator's output at a control instant.

    Attributes
    ----------
    time_s : the instant [s]
    pose : shape (3,)  [m, m, rad]  estimated (X, Y, θ), θ continuous (not wrapped)
    covariance : shape (3, 3)  its covariance [m², m·rad, rad²]
    body_velocity : shape (3,)  [m/s, m/s, rad/s]  the odometry's ν at this instant
    fix : what became of this instant's fix
    """

    time_s: float
    pose: FloatArray
    covariance: FloatArray
    body_velocity: FloatArray
    fix: FixOutcome


def _estimate(
    time_s: float, pose: FloatArray, cov: FloatArray, velocity: FloatArray, fix: FixOutcome
) -> PoseEstimate:
    """A :class:`PoseEstimate` of these fields, made without the frozen dataclass's
    ``__init__`` (its five ``object.__setattr__`` calls cost more, per step, than the rest of
    the record; the fields are the same)."""
    out = object.__new__(PoseEstimate)
    out.__dict__.update(time_s=time_s, pose=pose, covariance=cov, body_velocity=velocity, fix=fix)
    return out


class _Instant:
    """One instant of the buffer: its time, pose and covariance, and the ν (with Σ_ν) over the
    interval of length h that ends here, with that interval's body-frame step (None for
    h = 0: no motion)."""

    __slots__ = ("cov", "h", "pose", "step", "time_s", "velocity", "velocity_cov")

    def __init__(
        self,
        time_s: float,
        pose: Vec3,
        cov: Sym3,
        velocity: Vec3,
        velocity_cov: Sym3,
        h: float,
        step: BodyStep | None,
    ) -> None:
        self.time_s = time_s
        self.pose = pose
        self.cov = cov
        self.velocity = velocity
        self.velocity_cov = velocity_cov
        self.h = h
        self.step = step


class PoseEstimator:
    """Wheel odometry fused with delayed localisation fixes (module docstring), for any n.

    Parameters
    ----------
    platform : the controller's model of the robot: the paper's ``PlatformParams`` or any
        ``Platform`` (its kinematics K)
    config : noise model and policy

    Use: ``reset(pose)``, then ``update(t, measurement)`` at every control instant.
    """

    def __init__(
        self, platform: PlatformParams | Platform, config: PoseEstimatorConfig | None = None
    ) -> None:
        self.config = PoseEstimatorConfig() if config is None else config
        if not isinstance(self.config, PoseEstimatorConfig):
            raise ValueError(f"config must be a PoseEstimatorConfig, got {config!r}")
        if not isinstance(platform, PlatformParams | Platform):
            raise ValueError(f"platform must be a PlatformParams or a Platform, got {platform!r}")
        cfg = self.config
        self._K = speed_matrix(platform)
        self.n_wheels = self._K.shape[0]
        self._K_pinv = np.linalg.pinv(self._K)
        self._pinv_rows = [tuple(row) for row in self._K_pinv.tolist()]
        sigma = cfg.speed_noise_std_rad_s
        self._speed_cov = sym_upper(sigma**2 * self._K_pinv @ self._K_pinv.T)
        lost = cfg.lost_velocity_std**2
        a, b, d, e, f, g = self._speed_cov
        self._lost_cov = (a + lost, b, d, e + lost, f, g + lost)
        self._yaw_var = cfg.yaw_rate_noise_std_rad_s**2
        self._drift = cfg.relative_drift_std
        self.reset()

    def reset(
        self, pose: NDArray | None = None, covariance: NDArray | None = None, time_s: float = 0.0
    ) -> None:
        """Start at ``pose`` (default the origin) with ``covariance`` (default from the
        configuration's initial σ; its symmetric part is used); the first ``update`` is taken
        to be at ``time_s``."""
        cfg = self.config
        p = np.zeros(3) if pose is None else np.array(pose, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"pose must be 3 finite numbers (X, Y, θ), got {p!r}")
        if covariance is None:
            cov = np.diag([cfg.initial_position_std_m**2] * 2 + [cfg.initial_heading_std_rad**2])
        else:
            cov = np.array(covariance, dtype=float)
            if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
                raise ValueError(f"covariance must be a finite 3 × 3 matrix, got {cov!r}")
        self._start = (float(time_s), tuple(p.tolist()), sym_upper(cov))
        self._buffer: deque[_Instant] = deque()
        self._own: tuple[Vec3, Sym3] | None = None  # the last instant's ν, Σ_ν
        self.fixes_applied = 0
        self.fixes_rejected = 0
        self._rejected_in_row = 0

    @property
    def pose(self) -> FloatArray:
        """The estimate now, shape (3,) [m, m, rad] (the reset pose before any update)."""
        return np.array(self._buffer[-1].pose if self._buffer else self._start[1])

    @property
    def covariance(self) -> FloatArray:
        """Its covariance now, shape (3, 3)."""
        return full(self._buffer[-1].cov if self._buffer else self._start[2])

    def update(self, time_s: float, measurement: Measurement) -> PoseEstimate:
        """Propagate to ``time_s`` [s] with this sample's odometry, then apply its fix, if any.

        Raises ValueError for a sample of another number of wheels or a time before the last.
        """
        if not isinstance(measurement, Measurement) or measurement.n_wheels != self.n_wheels:
            raise ValueError(
                f"measurement must be a Measurement of {self.n_wheels} wheels, got {measurement!r}"
            )
        time_s = float(time_s)
        velocity, velocity_cov = self._odometry(measurement)
        buf = self._buffer
        if not buf:
            t0, p0, c0 = self._start
            if not math.isclose(time_s, t0, abs_tol=_EPS_S):
                raise ValueError(f"the first update must be at the reset time {t0} s, got {time_s}")
            buf.append(_Instant(t0, p0, c0, velocity, velocity_cov, 0.0, None))
        else:
            last = buf[-1]
            h = time_s - last.time_s
            if h < -_EPS_S:
                raise ValueError(f"time_s {time_s} s is before the last update {last.time_s} s")
            h = max(h, 0.0)
            (pv0, pv1, pv2), pc = self._own  # type: ignore[misc]
            mean = (0.5 * (pv0 + velocity[0]), 0.5 * (pv1 + velocity[1]), 0.5 * (pv2 + velocity[2]))
            c0, c1, c2, c3, c4, c5 = velocity_cov
            mean_cov = (
                0.5 * (pc[0] + c0),
                0.5 * (pc[1] + c1),
                0.5 * (pc[2] + c2),
                0.5 * (pc[3] + c3),
                0.5 * (pc[4] + c4),
                0.5 * (pc[5] + c5),
            )
            step = body_step(mean, mean_cov, h, self._drift) if h > 0.0 else None  # type: ignore[arg-type]
            pose, cov = (
                (last.pose, last.cov) if step is None else advance(last.pose, last.cov, step)
            )
            buf.append(_Instant(time_s, pose, cov, mean, mean_cov, h, step))  # type: ignore[arg-type]
        self._own = (velocity, velocity_cov)
        self._trim(time_s)
        outcome = self._correct(measurement.pose, time_s)
        now = buf[-1]
        return _estimate(now.time_s, np.array(now.pose), full(now.cov), np.array(velocity), outcome)

    # Odometry ---------------------------------------------------------------------------
    def _odometry(self, measurement: Measurement) -> tuple[Vec3, Sym3]:
        n = self.n_wheels
        read = measurement.valid[:n]
        speeds = measurement.motor_speeds
        if all(read.tolist()):  # K⁺·φ in floats (a 3 × n product costs less than its array)
            phi = speeds.tolist()
            velocity = [sum(map(operator.mul, row, phi)) for row in self._pinv_rows]
            cov = self._speed_cov
        elif read.sum() >= 3 and np.linalg.matrix_rank(self._K[read]) == 3:
            pinv = np.linalg.pinv(self._K[read])
            velocity = (pinv @ speeds[read]).tolist()
            cov = sym_upper(self.config.speed_noise_std_rad_s**2 * pinv @ pinv.T)
        else:
            velocity = [0.0, 0.0, 0.0] if self._own is None else list(self._own[0])
            cov = self._lost_cov
        imu = getattr(measurement, "imu", None)  # Measurement.imu, where the robot has one
        if self.config.use_imu and imu is not None:
            velocity[2] = float(imu.yaw_rate_rad_s)
            cov = (cov[0], cov[1], 0.0, cov[3], 0.0, self._yaw_var)
        return (velocity[0], velocity[1], velocity[2]), cov

    def _propagate(
        self, pose: Vec3, cov: Sym3, v: Vec3, v_cov: Sym3, h: float
    ) -> tuple[Vec3, Sym3]:
        """One odometry interval of length ``h`` [s] at ν ``v`` (module docstring)."""
        if h <= 0.0:
            return pose, cov
        return advance(pose, cov, body_step(v, v_cov, h, self._drift))

    # Fixes ------------------------------------------------------------------------------
    def _correct(self, fix: PoseMeasurement | None, now: float) -> FixOutcome:
        if fix is None:
            return FixOutcome.NONE
        if not fix.valid:
            return FixOutcome.LOST
        stamp = min(fix.time_s, now) if self.config.latency_compensation else now
        buf = self._buffer
        if stamp < buf[0].time_s - _EPS_S:
            self.fixes_rejected += 1
            return FixOutcome.TOO_OLD
        i = len(buf) - 1  # the last instant at or before the stamp (fixes are recent)
        while buf[i].time_s > stamp + _EPS_S:
            i -= 1
        base = buf[i]
        split = stamp - base.time_s > _EPS_S and i + 1 < len(buf)
        if split:  # the stamp falls inside interval i+1: go forward to it at that velocity
            nxt = buf[i + 1]
            pose, cov = self._propagate(
                base.pose, base.cov, nxt.velocity, nxt.velocity_cov, stamp - base.time_s
            )
        else:
            pose, cov = base.pose, base.cov
        updated = self._update(pose, cov, fix)
        if updated is None:
            self.fixes_rejected += 1
            return FixOutcome.REJECTED
        pose, cov = updated
        self.fixes_applied += 1
        if split:
            nxt = buf[i + 1]
            nxt.pose, nxt.cov = self._propagate(
                pose, cov, nxt.velocity, nxt.velocity_cov, nxt.time_s - stamp
            )
            start = i + 2
        else:
            base.pose, base.cov = pose, cov
            start = i + 1
        prev = buf[start - 1]
        for j in range(start, len(buf)):  # the stored odometry, again, from the fix to now
            e = buf[j]
            e.pose, e.cov = (
                (prev.pose, prev.cov) if e.step is None else advance(prev.pose, prev.cov, e.step)
            )
            prev = e
        return FixOutcome.APPLIED

    def _update(self, pose: Vec3, cov: Sym3, fix: PoseMeasurement) -> tuple[Vec3, Sym3] | None:
        """The Kalman update at the fix (module docstring; the Joseph form of the covariance),
        None if the gate rejects it."""
        cfg = self.config
        sp = fix.position_std_m if cfg.fix_position_std_m is None else cfg.fix_position_std_m
        sh = fix.heading_std_rad if cfg.fix_heading_std_rad is None else cfg.fix_heading_std_rad
        rp, rh = sp * sp, sh * sh
        zx, zy, zt = fix.pose.tolist()
        d = (zx - pose[0], zy - pose[1], math.remainder(zt - pose[2], math.tau))
        a, b, c, e, f, g = cov
        S_inv = inverse_sym(a + rp, b, c, e + rp, f, g + rh)
        if cfg.gate is not None and quadratic(S_inv, d) > cfg.gate:
            if self._rejected_in_row < cfg.max_rejections:
                self._rejected_in_row += 1
                return None
            # Taken after a run of rejections: the odometry is the suspect, so the observed
            # discrepancy becomes uncertainty first and the fix is followed.
            a, e, g = a + d[0] ** 2, e + d[1] ** 2, g + d[2] ** 2
            S_inv = inverse_sym(a + rp, b, c, e + rp, f, g + rh)
        self._rejected_in_row = 0
        P = (a, b, c, b, e, f, c, f, g)
        k = product(P, S_inv)  # the gain P·S⁻¹, row-major
        i_k = (1.0 - k[0], -k[1], -k[2], -k[3], 1.0 - k[4], -k[5], -k[6], -k[7], 1.0 - k[8])
        ikp = product(i_k, P)
        new_cov = tuple(
            # ((I − K)·P·(I − K)ᵀ + K·R·Kᵀ)_ij, R = diag(r_p, r_p, r_h)
            ikp[3 * i] * i_k[3 * j]
            + ikp[3 * i + 1] * i_k[3 * j + 1]
            + ikp[3 * i + 2] * i_k[3 * j + 2]
            + (k[3 * i] * k[3 * j] + k[3 * i + 1] * k[3 * j + 1]) * rp
            + k[3 * i + 2] * k[3 * j + 2] * rh
            for i, j in UPPER
        )
        new_pose = (
            pose[0] + k[0] * d[0] + k[1] * d[1] + k[2] * d[2],
            pose[1] + k[3] * d[0] + k[4] * d[1] + k[5] * d[2],
            pose[2] + k[6] * d[0] + k[7] * d[1] + k[8] * d[2],
        )
        return new_pose, new_cov  # type: ignore[return-value]

    def _trim(self, now: float) -> None:
        while len(self._buffer) > 1 and self._buffer[1].time_s < now - self.config.history_s:
            self._buffer.popleft()
