"""The envelope's voltage maps are the model's inverse dynamics, not a second derivation.

``EnvelopeMatrices`` evaluates u = A_v·v̇ + V·v + G·ω·(−v_y, v_x) as matrices (fast, for the
LP and the profile checks). The voltages must be those of
:attr:`PlatformModel.inverse_dynamics` at every (v, v̇): an identity checked here on random
motions, for the paper's robot and for the presets."""

from __future__ import annotations

import numpy as np
import pytest

from mecanum_mpc.envelope_matrices import EnvelopeMatrices
from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform_file import resolve_platform


@pytest.mark.parametrize("name", ["paper", "kubela2008", "omni3", "mecanum4"])
def test_envelope_voltages_are_the_models_inverse_dynamics(name):
    platform = PlatformParams() if name == "paper" else resolve_platform(name)
    model = PlatformModel(platform)
    mats = EnvelopeMatrices.of(platform)
    rng = np.random.default_rng(12)
    for _ in range(20):
        v = rng.uniform(-1.0, 1.0, 3) * np.array([1.0, 1.0, 3.0])
        a = rng.uniform(-2.0, 2.0, 3) * np.array([1.0, 1.0, 5.0])
        expected = np.array(model.inverse_dynamics(v, a, np.zeros(model.n_wheels))[2]).ravel()
        turning = v[2] * np.array([-v[1], v[0]])
        u = mats.acceleration_voltage @ a + mats.velocity_voltage @ v
        u = u + mats.gyroscopic_voltage @ turning
        np.testing.assert_allclose(u, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
