"""Wrappers that change the protocol of an active-perception env without copying the env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from apple_envs.core import ActivePerceptionVectorEnv, VectorProtocolSpaces
from apple_envs.losses import WeightedLoss


class SparseLabelVectorWrapper(VectorProtocolSpaces, gym.vector.VectorWrapper):
    """The ``-sparse`` variant of a task: the loss weight ``w_t`` is 0 except at the last step of an episode.

    As in ap_gym, the target becomes ``{"target": <label>, "weight": w_t}`` and the loss a :class:`WeightedLoss`, so
    ``reward == base_reward - w_t * loss`` and an algorithm that stores targets recomputes sparse rewards unchanged.
    The metrics still describe every step's prediction.

    :param env: A batched active-perception env.
    """

    def __init__(self, env: ActivePerceptionVectorEnv):
        super().__init__(env)
        self.single_prediction_target_space = gym.spaces.Dict(
            {
                "target": env.single_prediction_target_space,
                "weight": gym.spaces.Box(0.0, 1.0, shape=(), dtype=np.float32),
            }
        )
        self.prediction_target_space = batch_space(self.single_prediction_target_space, env.num_envs)
        self.loss_fn = WeightedLoss(env.loss_fn)

    def step(self, action: dict[str, Any]) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict]:
        observation, _, terminated, truncated, info = self.env.step(action)
        weight = (terminated | truncated).astype(np.float32)
        prediction_info = info["prediction"]
        info["prediction"] = {
            "target": {"target": prediction_info["target"], "weight": weight},
            "loss": prediction_info["loss"] * weight,
            "metrics": prediction_info["metrics"],
        }
        reward = info["base_reward"] - info["prediction"]["loss"]
        return observation, reward, terminated, truncated, info
