"""mecanum_mpc: model-predictive control of the three-wheel Mecanum platform of Kubela,
Pochylý and Knoflíček (Engineering Mechanics 2008)."""

from mecanum_mpc.model import PlatformModel
from mecanum_mpc.params import PlatformParams

__all__ = ["PlatformModel", "PlatformParams"]
__version__ = "0.1.0"
