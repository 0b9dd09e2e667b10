"""The MPCs' disturbance input: load torques M_w at the wheels (eq. 21), held over the horizon.

Both MPCs take a load-torque triple through ``set_load_torque`` (an offset-free wrapper feeds
them the estimate of :class:`~mecanum_mpc.estimator.LoadTorqueEstimator`) and predict with it
wherever the load-free prediction has w = 0: the dynamics, the friction efforts, the
feed-forward voltages and steady state of the cost, and the braking fallback.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def validate_load_torque(value: ArrayLike) -> NDArray[np.float64]:
    """A load-torque triple as a fresh float array, shape (3,)  [N·m].

    Raises
    ------
    ValueError : ``value`` is not 3 finite numbers
    """
    try:
        w = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"load_torque_nm must be 3 finite numbers [N·m], got {value!r}") from None
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise ValueError(f"load_torque_nm must be 3 finite numbers [N·m], got {value!r}")
    return w
