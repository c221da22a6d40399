"""The tactile tasks of the paper: TactileMNIST, TactileMNISTVolume, Toolbox (a simulated GelSight Mini on 3D objects)
and MHSB (a Myrmex pressure array on the HAM blocks)."""

from apple_envs.tactile.mhsb import MHSBVectorEnv
from apple_envs.tactile.objects import DigitStyle, ObjectSet
from apple_envs.tactile.sensor import GelSightMini, PressureArray
from apple_envs.tactile.tactile_env import TactilePerceptionVectorEnv
from apple_envs.tactile.tactile_mnist import TactileMNISTVectorEnv, TactileMNISTVolumeVectorEnv
from apple_envs.tactile.toolbox import ToolboxVectorEnv

__all__ = [
    "DigitStyle",
    "GelSightMini",
    "MHSBVectorEnv",
    "ObjectSet",
    "PressureArray",
    "TactileMNISTVectorEnv",
    "TactileMNISTVolumeVectorEnv",
    "TactilePerceptionVectorEnv",
    "ToolboxVectorEnv",
]
