"""Inputs of the feedback/preparation split's tests (LMPC and RTI, issue 11): a held reference
preview and a noisy measurement of a predicted state."""

from __future__ import annotations

import numpy as np

from mecanum_mpc.signals import Measurement, ReferencePreview

DT = 0.01
AGGRESSIVE = (1.0, 0.2, 0.3)
"""A body-velocity step [m/s, m/s, rad/s] the friction bound limits from the start."""


def held_preview(
    k: int, horizon: int, v: tuple[float, float, float] = AGGRESSIVE
) -> ReferencePreview:
    """Rows k..k+N of a constant-velocity reference (the step's preview at sample k)."""
    return ReferencePreview(
        time_s=(k + np.arange(horizon + 1)) * DT,
        body_velocity=np.tile(v, (horizon + 1, 1)),
        body_acceleration=np.zeros((horizon + 1, 3)),
    )


def noisy(x: np.ndarray, seed: int, speed_sigma: float = 0.5) -> Measurement:
    """The paper robot's channels (φ, i) = x plus sensor-like noise (0.05 A on the currents)."""
    rng = np.random.default_rng(seed)
    return Measurement(
        motor_speeds=x[:3] + rng.normal(0.0, speed_sigma, 3),
        currents=x[3:] + rng.normal(0.0, 0.05, 3),
    )
