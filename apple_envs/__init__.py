"""Active-perception environments of the APPLE paper on the ap_gym protocol.

Importing this package registers every id with gymnasium (see :mod:`apple_envs.registration`); an installed copy also
registers them whenever gymnasium is imported, so ``gym.make("CircleSquare-v0")`` works without this import.
"""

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

__version__ = "0.1.0"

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
