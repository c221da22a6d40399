"""Synthetic envs for tests and speed benchmarks (like SB3's ``common.envs``), not tasks of the paper."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from apple_envs.core import ActivePerceptionVectorEnv
from apple_envs.losses import CrossEntropyLoss


class RandomImageVectorEnv(ActivePerceptionVectorEnv):
    """Random uint8 images with TactileMNIST's observation layout; the label is unrelated to them.

    It exercises the vision-encoder path of an algorithm (shapes, dtypes, speed) without any task to learn.

    ## Action Space
    ``Dict(action=Box(-1, 1, (2,)), prediction=Box(-inf, inf, (num_classes,)))``.

    ## Observation Space
    ``Dict(sensor_img=Box(0, 255, image_shape, uint8), sensor_pos=Box(-1, 1, (3,)), time_step=Box(-1, 1, ()))``;
    image and position are uniformly random at every step.

    ## Rewards
    ``-1e-3 * ||action||^2`` minus the normalized cross-entropy of the prediction.

    ## Starting State
    A uniformly random label.

    ## Episode End
    Terminates after ``step_limit`` steps.

    :param num_envs: Number of batched sub-envs.
    :param image_shape: ``(H, W, C)`` of the images.
    :param num_classes: Number of labels.
    :param step_limit: Episode length.
    :param render_mode: Only ``None``.
    """

    metadata = {**ActivePerceptionVectorEnv.metadata, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        image_shape: tuple[int, int, int] = (32, 32, 3),
        num_classes: int = 10,
        step_limit: int = 16,
        render_mode: str | None = None,
    ):
        observation_space = gym.spaces.Dict(
            {
                "sensor_img": gym.spaces.Box(0, 255, image_shape, np.uint8),
                "sensor_pos": gym.spaces.Box(-1.0, 1.0, (3,), np.float32),
                "time_step": gym.spaces.Box(-1.0, 1.0, (), np.float32),
            }
        )
        super().__init__(
            num_envs,
            observation_space,
            gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
            gym.spaces.Box(-np.inf, np.inf, (num_classes,), np.float32),
            gym.spaces.Discrete(num_classes),
            CrossEntropyLoss(num_classes),
            render_mode,
        )
        self.image_shape, self.num_classes, self.step_limit = image_shape, num_classes, step_limit
        self.time_steps = np.zeros(num_envs, dtype=np.int64)
        self.labels = np.zeros(num_envs, dtype=np.int64)

    def _reset_envs(self, mask: np.ndarray) -> None:
        self.time_steps[mask] = 0
        self.labels[mask] = [self.env_rngs[i].integers(self.num_classes) for i in np.flatnonzero(mask)]

    def _advance(
        self, inner_action: np.ndarray, prediction: Any, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.time_steps += active
        terminated = active & (self.time_steps >= self.step_limit)
        return -1e-3 * np.sum(inner_action**2, axis=-1), terminated, np.zeros(self.num_envs, dtype=bool)

    def _observe(self) -> dict[str, np.ndarray]:
        return {
            "sensor_img": np.stack([rng.integers(0, 256, self.image_shape, dtype=np.uint8) for rng in self.env_rngs]),
            "sensor_pos": np.stack([rng.uniform(-1, 1, 3) for rng in self.env_rngs]).astype(np.float32),
            "time_step": (2.0 * self.time_steps / self.step_limit - 1.0).astype(np.float32),
        }

    def _prediction_target(self) -> np.ndarray:
        return self.labels.copy()
