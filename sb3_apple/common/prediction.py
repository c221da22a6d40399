"""How an env's prediction targets are laid out, and the prediction loss recomputed from stored targets."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from apple_envs import CrossEntropyLoss, MSELoss, has_prediction
from sb3_apple.common.utils import space_shape


class TargetLayout:
    """The prediction target of one step, split into a core target array and a loss weight ``w_t``.

    Dense envs have ``w_t = 1``. Sparse-label envs (ours and ap_gym's) have targets ``{"target": t, "weight": w}``
    and a loss that takes that dict, so the weight is stored and handed back to the env's own ``loss_fn``.

    :param prediction_space: The env's single prediction space.
    :param prediction_target_space: The env's single prediction target space.
    :param loss_fn: The env's loss (numpy and torch paths).
    """

    def __init__(self, prediction_space: gym.Space, prediction_target_space: gym.Space, loss_fn: Any):
        self.loss_fn = loss_fn
        self.has_prediction = has_prediction(prediction_space)
        self.prediction_shape = space_shape(prediction_space) if self.has_prediction else (0,)
        self.prediction_dim = int(np.prod(self.prediction_shape))
        self.weighted = (
            isinstance(prediction_target_space, gym.spaces.Dict)
            and set(prediction_target_space.spaces) == {"target", "weight"}
        )
        core = prediction_target_space
        if isinstance(prediction_target_space, gym.spaces.Dict) and self.weighted:
            core = prediction_target_space["target"]
        self.is_discrete = isinstance(core, gym.spaces.Discrete)
        if not self.has_prediction:
            self.target_shape: tuple[int, ...] = (0,)
        else:
            self.target_shape = () if self.is_discrete else space_shape(core)
        self.target_dtype = torch.int64 if self.is_discrete else torch.float32

    def fallback_metrics(self, prediction: np.ndarray, target: np.ndarray) -> dict[str, np.ndarray]:
        """Metrics for envs that report none (ap_gym leaves them to its log wrappers): accuracy and the probability of
        the true label for classification, the Euclidean error for regression."""
        if not self.has_prediction:
            return {}
        prediction = np.asarray(prediction).reshape((len(target), *self.prediction_shape))
        metric_loss = CrossEntropyLoss(self.prediction_shape[-1]) if self.is_discrete else MSELoss()
        return metric_loss.numpy_loss_and_metrics(prediction, target, (len(target),))[1]

    def split(self, batched_target: Any, num_envs: int) -> tuple[np.ndarray, np.ndarray]:
        """A batched target from ``info["prediction"]["target"]`` -> ``(core (n, *target_shape), weight (n,))``."""
        if not self.has_prediction:
            return np.zeros((num_envs, 0), np.float32), np.ones(num_envs, np.float32)
        if self.weighted:
            core, weight = batched_target["target"], batched_target["weight"]
        else:
            core, weight = batched_target, np.ones(num_envs, np.float32)
        core = np.asarray(core).reshape((num_envs, *self.target_shape))
        return core, np.asarray(weight, dtype=np.float32).reshape(num_envs)

    def torch_loss(self, prediction: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """The env's loss ``w_t * loss(prediction, target)`` per step, for batch shape ``weight.shape``."""
        batch_shape = tuple(weight.shape)
        if not self.has_prediction:
            return torch.zeros(batch_shape, device=weight.device)
        prediction = prediction.reshape(batch_shape + self.prediction_shape)
        if self.weighted:
            return self.loss_fn.torch(prediction, {"target": target, "weight": weight}, batch_shape)
        return self.loss_fn.torch(prediction, target, batch_shape)
