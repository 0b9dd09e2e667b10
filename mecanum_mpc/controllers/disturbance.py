"""The MPCs' disturbance input: load torques M_w at the wheels (eq. 21), held over the horizon.

Both MPCs take a load-torque triple through ``set_load_torque`` (an offset-free wrapper feeds
them the estimate of :class:`~mecanum_mpc.estimator.LoadTorqueEstimator`) and predict with it
wherever the load-free prediction has w = 0: the dynamics, the friction efforts, the
feed-forward voltages and steady state of the cost, and the braking fallback.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def validate_load_torque(value: ArrayLike, n_wheels: int = 3) -> NDArray[np.float64]:
    """A load-torque vector as a fresh float array, shape (n,)  [N·m] (n = ``n_wheels``).

    Raises
    ------
    ValueError : ``value`` is not n finite numbers
    """
    what = "3 finite numbers" if n_wheels == 3 else f"{n_wheels} finite numbers (one per wheel)"
    try:
        w = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"load_torque_nm must be {what} [N·m], got {value!r}") from None
    if w.shape != (n_wheels,) or not np.all(np.isfinite(w)):
        raise ValueError(f"load_torque_nm must be {what} [N·m], got {value!r}")
    return w
