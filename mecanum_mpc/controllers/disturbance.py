"""The MPCs' disturbance and traction inputs: load torques M_w at the wheels (eq. 21) and the
friction coefficient assumed under each wheel, both held over the horizon.

Both MPCs take the load torques through ``set_load_torque`` (an offset-free wrapper feeds
them the estimate of :class:`~mecanum_mpc.estimator.LoadTorqueEstimator`) and predict with it
wherever the load-free prediction has w = 0: the dynamics, the friction efforts, the
feed-forward voltages and steady state of the cost, and the braking fallback. A controller that
implements ``set_traction`` (the linearised MPC) takes the μ it assumes under each wheel (a
traction estimator's bound) and keeps every wheel's friction force within it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def validate_load_torque(value: ArrayLike, n_wheels: int = 3) -> NDArray[np.float64]:
    """A load-torque vector as a fresh float array, shape (n_wheels,)  [N·m].

    Raises
    ------
    ValueError : ``value`` is not ``n_wheels`` finite numbers
    """
    message = f"load_torque_nm must be {n_wheels} finite numbers [N·m], got {value!r}"
    try:
        w = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if w.shape != (n_wheels,) or not np.all(np.isfinite(w)):
        raise ValueError(message)
    return w


def validate_traction(value: ArrayLike, n_wheels: int) -> NDArray[np.float64]:
    """Friction coefficients μ_i assumed under the wheels, fresh float array, shape (n_wheels,).

    Raises
    ------
    ValueError : ``value`` is not ``n_wheels`` finite numbers > 0
    """
    message = f"traction mu must be {n_wheels} finite numbers > 0 (one per wheel), got {value!r}"
    try:
        mu = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if mu.shape != (n_wheels,) or not np.all(np.isfinite(mu)) or not np.all(mu > 0.0):
        raise ValueError(message)
    return mu
