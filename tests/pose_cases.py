"""Cases shared by the pose-tracking closed-loop tests of both MPCs (issue 14): the loaded
plant of issue 14's goals, and a reference moved by a rigid motion of the world."""

from __future__ import annotations

import numpy as np

from mecanum_mpc.benchmark import PlantOptions
from mecanum_mpc.kinematics import body_to_world
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.reference import generate_reference
from mecanum_mpc.reference_profile import SampledReference
from mecanum_mpc.scenario import load_scenario


def loaded_case(scenario: str):
    """The paper robot's ``scenario`` at dt = 10 ms on a plant carrying 5 kg of payload and
    0.3 N·m of load per wheel: (params, reference, plant config)."""
    params = PlatformParams()
    ref = generate_reference(load_scenario(scenario), 0.01, params)
    plant = PlantOptions(payload_kg=5.0, load_torque_nm=(0.3, 0.3, 0.3)).plant_config(
        params, ref.duration_s
    )
    return params, ref, plant


def moved_reference(ref, start: np.ndarray) -> SampledReference:
    """The same body-frame reference with its world poses turned and moved to start at
    ``start`` (the rigid motion of the plane that maps the origin's pose onto it)."""
    pose = np.asarray(ref.pose, dtype=float)
    moved = np.empty_like(pose)
    moved[:, :2] = start[:2] + body_to_world(np.full(len(pose), start[2]), pose)[:, :2]
    moved[:, 2] = pose[:, 2] + start[2]
    return SampledReference(ref.dt, ref.body_velocity, ref.body_acceleration, moved)
