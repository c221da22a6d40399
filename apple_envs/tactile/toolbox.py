"""Toolbox: find a wrench on a plate by touch and estimate its pose."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from apple_envs.losses import PoseLoss
from apple_envs.tactile import objects as obj
from apple_envs.tactile.tactile_env import TactilePerceptionVectorEnv


class ToolboxVectorEnv(TactilePerceptionVectorEnv):
    """Toolbox: find a 24 cm wrench on a 30x30 cm plate by touch and estimate its pose, in 64 steps.

    ## Action Space
    ``Dict(action=Box(-1, 1, (3,)), prediction=Box(-inf, inf, (4,)))``: the sensor's move (as TactileMNIST's) and the
    pose estimate ``(x / 0.15, y / 0.15, cos yaw, sin yaw)`` of the wrench (the centre of its footprint, on the handle).

    ## Observation Space
    ``Dict(sensor_img=Box(0, 255, (32, 32, 3), uint8), sensor_pos=Box(-1, 1, (3,)), time_step=Box(-1, 1, ()))``.

    ## Rewards
    ``-1e-3 * mean(action^2)`` minus the mean squared error of the pose encoding. Metrics: ``linear_error`` (cm) and
    ``angular_error`` (degrees).

    ## Starting State
    The wrench at a uniformly random yaw and a uniformly random position where it stays 1 cm inside the plate; the
    sensor at a uniformly random position.

    ## Episode End
    Terminates after 64 steps. The target follows the wrench as it shifts with the touches.

    :param num_envs: Number of batched sub-envs.
    :param kwargs: The sensor and noise parameters of :class:`TactilePerceptionVectorEnv`.
    """

    def __init__(
        self,
        num_envs: int,
        plate_size: tuple[float, float] = (0.30, 0.30),
        step_limit: int = 64,
        initial_yaw: float = np.pi,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        objects = obj.cached_object_set(
            f"wrench|{obj.WRENCH_LENGTH}|2", lambda: obj.mesh_object_set([obj.wrench_mesh()], np.zeros(1, dtype=np.int64))
        )
        self.position_scale = plate_size[0] / 2
        super().__init__(
            num_envs,
            objects,
            gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
            gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
            PoseLoss(self.position_scale),
            plate_size=plate_size,
            step_limit=step_limit,
            initial_yaw=initial_yaw,
            render_mode=render_mode,
            **kwargs,
        )

    def _prediction_target(self) -> np.ndarray:
        x, y, yaw = self.object_poses.T
        return np.stack([x / self.position_scale, y / self.position_scale, np.cos(yaw), np.sin(yaw)], -1).astype(np.float32)

    @staticmethod
    def pose_from_target(target: np.ndarray, position_scale: float = 0.15) -> np.ndarray:
        """The ``(x, y, yaw)`` that a target (or a prediction) encodes."""
        target = np.asarray(target, dtype=np.float64)
        return np.stack([target[..., 0] * position_scale, target[..., 1] * position_scale,
                         np.arctan2(target[..., 3], target[..., 2])], axis=-1)

    def _caption(self, prediction: np.ndarray, env_id: int) -> str:
        _, metrics = self.loss_fn.numpy_loss_and_metrics(np.asarray(prediction)[env_id], self._prediction_target()[env_id])
        return f"error {float(metrics['linear_error']):.1f} cm {float(metrics['angular_error']):.0f} deg"
