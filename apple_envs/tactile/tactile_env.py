"""Tactile exploration of an object on a plate with a simulated GelSight Mini: what the paper's tactile tasks share.

:class:`TactilePerceptionVectorEnv` holds the plate, the sensor's motion, the object's pose and its noise, the
observations and the rendering; each task adds its objects, prediction and loss in a module of its own:
:mod:`~apple_envs.tactile.tactile_mnist` (TactileMNIST, classification, and TactileMNISTVolume, volume regression) and
:mod:`~apple_envs.tactile.toolbox` (Toolbox, pose regression). The geometry follows tactile-mnist, the public suite the
paper uses.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any

import cv2
import gymnasium as gym
import numpy as np

from apple_envs.core import ActivePerceptionVectorEnv
from apple_envs.losses import LossFn
from apple_envs.rendering import draw_sensor_trail
from apple_envs.tactile import objects as obj
from apple_envs.tactile.sensor import GelSightMini, compose_affine, height_map_pixel_from_plate

ACTION_PENALTY = 1e-3
# Where the sensor's centre may go: the plate less the sensor's half outer size (32 x 28 mm), a 2.5 mm border and a
# 3 mm gap, as in tactile-mnist.
SENSOR_PADDING = np.array([0.003 + 0.016 + 0.0025, 0.003 + 0.014 + 0.0025])
SENSOR_MAX_Z = 0.02  # the sensor height that sensor_pos normalizes over [0, 0.02] m
PLACEMENT_MARGIN = 0.01  # objects keep 1 cm from the plate's edge when placed
RENDER_SIZE = 256
DEFAULT_DIGIT_STYLE = obj.DigitStyle()  # frozen, so one instance serves as every default
ACTION_MODES = ("ball3d", "box2d")


def make_sensor(sensor: str, image_size: int | tuple[int, int]) -> Any:
    """The sensor model by name: ``"gelsight"`` (RGB), ``"depth"`` (the indentation map) or ``"taxim"``."""
    size = (image_size, image_size) if isinstance(image_size, int) else (int(image_size[0]), int(image_size[1]))
    if sensor in ("gelsight", "depth"):
        return GelSightMini(size, output="rgb" if sensor == "gelsight" else "depth")
    if sensor == "taxim":
        from apple_envs.tactile.taxim_sensor import TaximGelSight

        return TaximGelSight(size)
    raise ValueError(f"sensor must be 'gelsight', 'depth' or 'taxim', got {sensor!r}.")


class TactilePerceptionVectorEnv(ActivePerceptionVectorEnv):
    """Find and explore an object on a plate by touch alone, with a GelSight Mini that presses 2.125 mm into its gel.

    ## Action Space
    ``Dict(action=Box(-1, 1, (3,)), prediction=...)`` (``action_mode="ball3d"``, tactile-mnist's): the sensor's target
    ``(x, y, z)`` relative to where it is, projected into the unit ball and scaled by ``max_step`` (1.5 cm in total).
    The sensor always presses onto the object from above, so z changes nothing about where it lands; it only uses
    up part of the step's length, as in tactile-mnist. ``action_mode="box2d"`` (the paper's text): ``Box(-1, 1, (2,))``,
    ``max_step`` per axis. Either way the move is clipped to the reachable part of the plate; the prediction is the
    task's.

    ## Observation Space
    ``Dict(sensor_img=Box(0, 255, (32, 32, 3), uint8), sensor_pos=Box(-1, 1, (3,)), time_step=Box(-1, 1, ()))``:
    the tactile image (``sensor="depth"``: the indentation map, ``(32, 32, 1)`` float32 in [0, 1]); the sensor's
    position, x and y normalized over its reachable range and z (the height of its surface) over [0, 2] cm; and
    ``2 t / T - 1``.

    ## Rewards
    ``-1e-3 * mean(action^2)`` over the action's components (``"box2d"``: ``-1e-3 * ||action||^2``, the paper's
    text) minus the task's prediction loss.

    ## Starting State
    A uniformly random object of the split, turned by a uniform yaw in ``[-initial_yaw, initial_yaw]`` and placed
    uniformly where it stays 1 cm inside the plate; the sensor at a uniformly random reachable position.

    ## Episode End
    Terminates after ``step_limit`` steps. After every touch (the first one at reset included) the object shifts by
    Gaussian noise in its own frame (``translation_noise`` in x and y, ``yaw_noise`` in yaw), as an object does that
    is pushed around by a finger; the prediction target is read after the shift, as in tactile-mnist.

    :param num_envs: Number of batched sub-envs.
    :param objects: The objects of the split, as height maps.
    :param prediction_space: The task's prediction space.
    :param prediction_target_space: The task's target space.
    :param loss_fn: The task's loss.
    :param plate_size: ``(x, y)`` size of the plate in metres.
    :param step_limit: Episode length ``T``.
    :param max_step: Largest sensor move per step, in metres (``"ball3d"``: its length; ``"box2d"``: per axis).
    :param action_mode: ``"ball3d"`` (tactile-mnist's code, the default) or ``"box2d"`` (the paper's text); see the
        action space and rewards above.
    :param sensor: ``"gelsight"`` (RGB uint8), ``"depth"`` (indentation map) or ``"taxim"`` (the ``taxim`` package).
    :param image_size: Side of the square tactile image in pixels (32 as in the paper; 64 for more detail).
    :param initial_yaw: Half-range of the object's initial yaw, in radians.
    :param translation_noise: Standard deviation of the object's per-step shift, in metres.
    :param yaw_noise: Standard deviation of the object's per-step turn, in radians.
    :param render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata: dict[str, Any] = {**ActivePerceptionVectorEnv.metadata, "render_fps": 5}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int,
        objects: obj.ObjectSet,
        prediction_space: gym.Space,
        prediction_target_space: gym.Space,
        loss_fn: LossFn,
        plate_size: tuple[float, float] = (0.12, 0.12),
        step_limit: int = 16,
        max_step: float = 0.015,
        action_mode: str = "ball3d",
        sensor: str = "gelsight",
        image_size: int = 32,
        initial_yaw: float = np.pi / 8,
        translation_noise: float = 1e-3,
        yaw_noise: float = 0.05,
        render_mode: str | None = None,
    ):
        if step_limit < 1:
            raise ValueError(f"step_limit must be at least 1, got {step_limit}.")
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}.")
        self.action_mode = action_mode
        self.sensor = make_sensor(sensor, image_size)
        image_high = 255 if self.sensor.observation_dtype == np.uint8 else 1.0
        observation_space = gym.spaces.Dict(
            {
                "sensor_img": gym.spaces.Box(0, image_high, self.sensor.observation_shape, self.sensor.observation_dtype),
                "sensor_pos": gym.spaces.Box(-1.0, 1.0, (3,), np.float32),
                "time_step": gym.spaces.Box(-1.0, 1.0, (), np.float32),
            }
        )
        super().__init__(
            num_envs,
            observation_space,
            gym.spaces.Box(-1.0, 1.0, (3 if action_mode == "ball3d" else 2,), np.float32),
            prediction_space,
            prediction_target_space,
            loss_fn,
            render_mode,
        )
        self.objects = objects
        self.plate_size = np.asarray(plate_size, dtype=np.float64)
        self.sensor_limit = self.plate_size / 2 - SENSOR_PADDING
        if np.any(self.sensor_limit <= 0):
            raise ValueError(
                f"plate_size={plate_size} leaves no room for the sensor (it needs more than {2 * SENSOR_PADDING} m)."
            )
        self.step_limit = step_limit
        self.max_step = max_step
        self.initial_yaw = initial_yaw
        self.translation_noise = translation_noise
        self.yaw_noise = yaw_noise
        # The extent of every object's footprint, for placing it on the plate.
        self.object_half_extents = np.stack([objects.half_extents(i) for i in range(len(objects))])

        self.object_indices = np.zeros(num_envs, dtype=np.int64)
        self.object_poses = np.zeros((num_envs, 3))  # x, y, yaw of each object on the plate
        self.sensor_xy = np.zeros((num_envs, 2))
        self.sensor_z = np.zeros(num_envs)
        self.time_steps = np.zeros(num_envs, dtype=np.int64)
        self.images = np.zeros((num_envs, *self.sensor.observation_shape), dtype=self.sensor.observation_dtype)
        self._heights: list[np.ndarray] = [np.zeros((1, 1), np.float32)] * num_envs
        # For rendering: the sensor positions of the episode and the prediction quality at each.
        self._trail_xy = np.zeros((num_envs, step_limit + 1, 2))
        self._trail_quality = np.full((num_envs, step_limit + 1), np.nan)
        self._caption_text: list[str | None] = [None] * num_envs

    @property
    def max_step_length(self) -> float:
        """How far a unit action moves the sensor in ``sensor_pos`` units (the smaller of the two axes), which sizes
        APPLE-GRID's serpentine."""
        return float(np.min(self.max_step / self.sensor_limit))

    # -------------------------------------------------------------------------------------------------- task hooks
    @abstractmethod
    def _prediction_target(self) -> Any:
        """The batched targets of the current episodes."""

    def _prediction_quality(self, prediction: Any, env_ids: np.ndarray) -> np.ndarray:
        """How good each prediction is, in [0, 1], for the trail's colour (here ``exp(-loss)``)."""
        target = self._prediction_target()
        return np.exp(-self.loss_fn.numpy(np.asarray(prediction)[env_ids], np.asarray(target)[env_ids]))

    def _caption(self, prediction: Any, env_id: int) -> str | None:
        return None

    # ----------------------------------------------------------------------------------------------- env dynamics
    def _reset_envs(self, mask: np.ndarray) -> None:
        for i in np.flatnonzero(mask):
            rng = self.env_rngs[i]
            index = int(rng.integers(len(self.objects)))
            yaw = rng.uniform(-self.initial_yaw, self.initial_yaw)
            # The footprint's axis-aligned half size after the turn; the object stays PLACEMENT_MARGIN inside.
            half_x, half_y = self.object_half_extents[index]
            turned = np.array([abs(np.cos(yaw)) * half_x + abs(np.sin(yaw)) * half_y,
                               abs(np.sin(yaw)) * half_x + abs(np.cos(yaw)) * half_y])
            room = np.maximum(self.plate_size / 2 - PLACEMENT_MARGIN - turned, 0.0)
            self.object_indices[i] = index
            self.object_poses[i] = (*rng.uniform(-room, room), yaw)
            self._heights[i] = self.objects.heights(index)
            self.sensor_xy[i] = rng.uniform(-self.sensor_limit, self.sensor_limit)
            self.time_steps[i] = 0
            self._touch(i)
            self._trail_xy[i] = self.sensor_xy[i]
            self._trail_quality[i] = np.nan
            self._caption_text[i] = None

    def _advance(
        self, inner_action: np.ndarray, prediction: Any, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        env_ids = np.flatnonzero(active)
        if len(env_ids) and self.render_mode is not None:
            # Only the picture uses the prediction's quality: without rendering, step() scores the prediction once.
            self._record_prediction(prediction, env_ids)
        if self.action_mode == "ball3d":
            length = np.linalg.norm(inner_action, axis=-1, keepdims=True)
            step = inner_action[:, :2] / np.maximum(length, 1.0)  # into the unit ball; z is dropped after that
            base_reward = -ACTION_PENALTY * np.mean(inner_action**2, axis=-1)
        else:
            step = inner_action
            base_reward = -ACTION_PENALTY * np.sum(inner_action**2, axis=-1)
        moved = np.clip(self.sensor_xy + self.max_step * step, -self.sensor_limit, self.sensor_limit)
        for i in env_ids:
            self.sensor_xy[i] = moved[i]
            self.time_steps[i] += 1
            self._touch(i)
            self._trail_xy[i, self.time_steps[i]] = self.sensor_xy[i]
        terminated = active & (self.time_steps >= self.step_limit)
        return base_reward, terminated, np.zeros(self.num_envs, dtype=bool)

    def _touch(self, env_id: int | np.integer) -> None:
        """Press the sensor onto the object; then the touch pushes the object (Gaussian noise in its own frame).

        As in tactile-mnist, the push comes after the reading, so the next prediction's target (the object's pose for
        Toolbox) already includes a shift that no reading has seen yet.
        """
        patch = self.sensor.depth_patch(self._heights[env_id], self.objects.resolution, self.object_poses[env_id],
                                        self.sensor_xy[env_id])
        self.images[env_id], self.sensor_z[env_id] = self.sensor.render(patch)
        rng = self.env_rngs[env_id]
        x, y, yaw = self.object_poses[env_id]
        shift = rng.normal(0.0, self.translation_noise, size=2)
        self.object_poses[env_id] = (x + np.cos(yaw) * shift[0] - np.sin(yaw) * shift[1],
                                     y + np.sin(yaw) * shift[0] + np.cos(yaw) * shift[1],
                                     yaw + rng.normal(0.0, self.yaw_noise))

    def _record_prediction(self, prediction: Any, env_ids: np.ndarray) -> None:
        self._trail_quality[env_ids, self.time_steps[env_ids]] = self._prediction_quality(prediction, env_ids)
        for i in env_ids:
            self._caption_text[i] = self._caption(prediction, i)

    def _observe(self) -> dict[str, np.ndarray]:
        position = np.concatenate(
            [self.sensor_xy / self.sensor_limit, (2.0 * self.sensor_z / SENSOR_MAX_Z - 1.0)[:, None]], axis=-1
        )
        return {
            "sensor_img": self.images.copy(),
            "sensor_pos": np.clip(position, -1.0, 1.0).astype(np.float32),
            "time_step": (2.0 * self.time_steps / self.step_limit - 1.0).astype(np.float32),
        }

    def _info(self) -> dict[str, Any]:
        return {"index": self.object_indices.copy(), "object_pose": self.object_poses.astype(np.float32)}

    # ---------------------------------------------------------------------------------------------------- rendering
    def render(self) -> np.ndarray | None:  # type: ignore[override]  # one array for the batch, as ap_gym's
        """Top view of each plate (object, sensor trail coloured by prediction quality) beside the tactile image."""
        if self.render_mode != "rgb_array":
            return None
        return np.stack([self._render_one(i) for i in range(self.num_envs)])

    def _render_one(self, env_id: int) -> np.ndarray:
        pixels_per_metre = RENDER_SIZE / self.plate_size.max()
        width, height = np.round(self.plate_size * pixels_per_metre).astype(int)
        heights = self._heights[env_id]
        px = 1.0 / pixels_per_metre
        plate_from_view = np.array([[px, 0.0, -self.plate_size[0] / 2 + px / 2], [0.0, -px, self.plate_size[1] / 2 - px / 2]])
        map_from_plate = height_map_pixel_from_plate(self.object_poses[env_id], self.objects.resolution, heights.shape)
        matrix = compose_affine(map_from_plate, plate_from_view)
        top = cv2.warpAffine(heights, matrix, (int(width), int(height)), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        shade = top / max(float(heights.max()), 1e-9)
        plate = np.array([200.0, 200.0, 205.0])
        frame = (plate * (1 - 0.6 * shade[..., None])).astype(np.uint8)

        def box(xy: np.ndarray) -> np.ndarray:
            """Sensor footprints at plate positions ``(k, 2)`` as view boxes (left, top, right, bottom)."""
            half = np.array(self.sensor.surface_size) / 2
            left_top = (xy + np.array([-half[0], half[1]])) * [1, -1] + self.plate_size / 2
            right_bottom = (xy + np.array([half[0], -half[1]])) * [1, -1] + self.plate_size / 2
            return np.concatenate([left_top, right_bottom], axis=-1) * pixels_per_metre

        t = self.time_steps[env_id]
        boxes = box(self._trail_xy[env_id, : t + 1])
        frame = draw_sensor_trail(frame, boxes[:-1], self._trail_quality[env_id, :t], boxes[-1], self._caption_text[env_id])
        image = self.images[env_id]
        if image.dtype != np.uint8:
            image = (np.clip(image, 0.0, 1.0) * 255).astype(np.uint8)
        if image.shape[-1] == 1:
            image = np.repeat(image, 3, axis=-1)
        tactile = cv2.resize(image, (frame.shape[0], frame.shape[0]), interpolation=cv2.INTER_NEAREST)
        return np.concatenate([frame, tactile], axis=1)
