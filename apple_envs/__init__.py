"""Active-perception environments of the APPLE paper on the ap_gym protocol.

Importing this package registers every id with gymnasium (see :mod:`apple_envs.registration`); an installed copy also
registers them whenever gymnasium is imported, so ``gym.make("CircleSquare-v0")`` works without this import.
"""

from pathlib import Path

from apple_envs.core import (
    ActivePerceptionActionSpace,
    ActivePerceptionEnv,
    ActivePerceptionVectorEnv,
    BaseActivePerceptionEnv,
    SingleFromVectorEnv,
    empty_prediction_space,
    has_prediction,
    validate_action,
)
from apple_envs.losses import CrossEntropyLoss, LossFn, MSELoss, WeightedLoss, ZeroLoss
from apple_envs.registration import all_env_ids, register_envs
from apple_envs.wrappers import ActivePerceptionWrapper, SparseLabelVectorWrapper

# The one place of the version (setup.py and sb3_apple read it too), as SB3 keeps its version.txt.
__version__ = (Path(__file__).parent / "version.txt").read_text(encoding="utf-8").strip()

register_envs()

__all__ = [
    "ActivePerceptionActionSpace",
    "ActivePerceptionEnv",
    "ActivePerceptionVectorEnv",
    "ActivePerceptionWrapper",
    "BaseActivePerceptionEnv",
    "CrossEntropyLoss",
    "LossFn",
    "MSELoss",
    "SingleFromVectorEnv",
    "SparseLabelVectorWrapper",
    "WeightedLoss",
    "ZeroLoss",
    "all_env_ids",
    "empty_prediction_space",
    "has_prediction",
    "register_envs",
    "validate_action",
]
