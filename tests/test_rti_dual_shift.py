"""The RTI's dual warm start: the shift by one stage as one gather (rti.RealTimeIteration)
must equal the block-wise shift of the transcription, on every platform."""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.controllers.registry import ControllerKind, ControllerOptions, make_controller
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform


@pytest.mark.parametrize("platform", ["paper", "mecanum4"])
def test_gathered_dual_shift_equals_the_blockwise_one(platform):
    params = PlatformParams() if platform == "paper" else resolve_platform(platform)
    rti = make_controller(ControllerKind.NMPC_RTI, params, ControllerOptions(horizon=8))._rti
    assert rti._dual_source is not None  # the shift is a pure selection: the fast path is on
    rng = np.random.default_rng(7)
    for _ in range(3):
        y = rng.standard_normal(rti.qp_size[1])
        np.testing.assert_array_equal(rti.shift_duals(y), rti._shift_duals_by_blocks(y))
    # A shift moves multipliers between stages: it is not the identity.
    y = rng.standard_normal(rti.qp_size[1])
    assert not np.array_equal(rti.shift_duals(y), y)
