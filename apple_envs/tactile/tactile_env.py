"""Tactile exploration of an object on a plate with a simulated GelSight Mini (the paper's tactile tasks).

:class:`TactilePerceptionVectorEnv` holds what every tactile task shares (the plate, the sensor's motion, the object's
pose and its noise, observations, rendering); the tasks add their objects, prediction and loss:
:class:`TactileMNISTVectorEnv` (classification), :class:`TactileMNISTVolumeVectorEnv` (volume regression) and
:class:`ToolboxVectorEnv` (pose regression). The geometry follows tactile-mnist, the public suite the paper uses.
"""

from __future__ import annotations

import os
from abc import abstractmethod
from pathlib import Path
from typing import Any, ClassVar

import cv2
import gymnasium as gym
import numpy as np
import shapely

from apple_envs.core import ActivePerceptionVectorEnv
from apple_envs.losses import CrossEntropyLoss, LossFn, MSELoss, PoseLoss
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
    size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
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

    metadata: ClassVar[dict[str, Any]] = {**ActivePerceptionVectorEnv.metadata, "render_fps": 5}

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

    def _touch(self, env_id: int) -> None:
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
    def render(self) -> np.ndarray | None:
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


# ------------------------------------------------------------------------------------------------------------ tasks
def _folder_stamp(folder: str | os.PathLike, selected: Any) -> str:
    """A folder's path and the name, size and time of each selected file: the cache key of what was built from it,
    so that edited data is built again rather than read stale from the cache."""
    files = sorted(p for p in Path(folder).rglob("*") if p.is_file() and selected(p))
    stamps = "|".join(f"{p.relative_to(folder)}:{p.stat().st_size}:{p.stat().st_mtime_ns}" for p in files)
    return f"{os.path.abspath(folder)}|{stamps}"


def digit_objects(
    split: str,
    style: obj.DigitStyle,
    mnist_dir: str | os.PathLike | None = None,
    mesh_dir: str | os.PathLike | None = None,
    max_objects: int | None = None,
    seed: int = 0,
) -> obj.ObjectSet:
    """The digits of a split from the embedded scikit-learn digits, MNIST IDX files, or a folder of meshes (cached).

    A mesh folder has one subfolder per class and no split of its own: ``split="test"`` takes every fifth mesh and
    ``"train"`` the rest.
    """
    if mnist_dir is not None and mesh_dir is not None:
        raise ValueError("Give mnist_dir or mesh_dir, not both.")
    if mesh_dir is not None:
        everything = obj.cached_object_set(
            f"meshes|{_folder_stamp(mesh_dir, lambda p: p.suffix.lower() in obj.MESH_SUFFIXES)}",
            lambda: obj.mesh_object_set(*obj.load_mesh_folder(mesh_dir)),
        )
        held_out = np.arange(len(everything)) % 5 == 4
        return everything.subset(np.flatnonzero(held_out if split == "test" else ~held_out)[:max_objects])
    source = "sklearn" if mnist_dir is None else f"mnist:{_folder_stamp(mnist_dir, lambda p: 'idx' in p.name)}"

    def build() -> obj.ObjectSet:
        images, labels = obj.sklearn_digits(split) if mnist_dir is None else obj.mnist_idx_digits(mnist_dir, split)
        return obj.digit_object_set(images[:max_objects], labels[:max_objects], style, seed)

    key = f"digits|{source}|{split}|{style.key()}|{max_objects}|{seed}"
    return obj.cached_object_set(key, build)


class TactileMNISTVectorEnv(TactilePerceptionVectorEnv):
    """TactileMNIST: tell which of 10 digits lies on a 12x12 cm plate, by touch, in 16 steps.

    The digits are 3D strokes (about 1 cm wide, 4 mm high, up to 10 cm tall) on the plate, at a random position and a
    yaw within +-pi/8, shifting a little with every touch. The default digits are scikit-learn's embedded 8x8 digits
    redrawn as strokes (1,500 for training, 297 held out for ``split="test"``); ``mnist_dir`` takes MNIST's IDX files
    instead and ``mesh_dir`` a folder of meshes with one subfolder per class.

    ## Action Space
    ``Dict(action=Box(-1, 1, (3,)), prediction=Box(-inf, inf, (10,)))``: the sensor's move (up to 1.5 cm; see
    :class:`TactilePerceptionVectorEnv` for ``action_mode``) and the logits of the 10 digits (of the folder's classes
    with ``mesh_dir``).

    ## Observation Space
    ``Dict(sensor_img=Box(0, 255, (32, 32, 3), uint8), sensor_pos=Box(-1, 1, (3,)), time_step=Box(-1, 1, ()))``.

    ## Rewards
    ``-1e-3 * mean(action^2)`` minus the cross-entropy of the logits, plain as in tactile-mnist (``normalize_loss=True``
    divides it by ``ln 10``, so that a uniform guess costs 1).

    ## Starting State
    A uniformly random digit of the split, placed at random on the plate; the sensor at a random position.

    ## Episode End
    Terminates after 16 steps.

    :param num_envs: Number of batched sub-envs.
    :param split: ``"train"`` or ``"test"`` (held-out digits).
    :param normalize_loss: Divide the cross-entropy by ``ln K``.
    :param mnist_dir: Folder with MNIST's IDX files (``train-images-idx3-ubyte`` and the rest, gzipped or not).
    :param mesh_dir: Folder of meshes, ``<mesh_dir>/<class>/<name>.stl`` (OBJ, PLY, ...), in millimetres.
    :param max_objects: Use only the first ``max_objects`` digits of the split (quicker first build).
    :param style: Size, stroke width and height ranges of the generated digits.
    :param kwargs: The plate, sensor and noise parameters of :class:`TactilePerceptionVectorEnv`.
    """

    def __init__(
        self,
        num_envs: int,
        split: str = "train",
        mnist_dir: str | os.PathLike | None = None,
        mesh_dir: str | os.PathLike | None = None,
        max_objects: int | None = None,
        style: obj.DigitStyle = DEFAULT_DIGIT_STYLE,
        step_limit: int = 16,
        normalize_loss: bool = False,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        objects = digit_objects(split, style, mnist_dir, mesh_dir, max_objects)
        num_classes = max(len(objects.class_names), int(objects.labels.max()) + 1)
        self.class_names = objects.class_names or [str(k) for k in range(num_classes)]
        super().__init__(
            num_envs,
            objects,
            gym.spaces.Box(-np.inf, np.inf, (num_classes,), np.float32),
            gym.spaces.Discrete(num_classes),
            CrossEntropyLoss(num_classes, normalize=normalize_loss),
            step_limit=step_limit,
            render_mode=render_mode,
            **kwargs,
        )

    def _prediction_target(self) -> np.ndarray:
        return self.objects.labels[self.object_indices]

    def _prediction_quality(self, prediction: np.ndarray, env_ids: np.ndarray) -> np.ndarray:
        return _softmax(np.asarray(prediction)[env_ids])[np.arange(len(env_ids)), self._prediction_target()[env_ids]]

    def _caption(self, prediction: np.ndarray, env_id: int) -> str:
        probabilities = _softmax(np.asarray(prediction)[env_id])
        predicted = int(np.argmax(probabilities))
        truth = self.class_names[self._prediction_target()[env_id]]
        return f"pred {self.class_names[predicted]} ({probabilities[predicted]:.2f}) true {truth}"


def _softmax(logits: np.ndarray) -> np.ndarray:
    exponentials = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return exponentials / exponentials.sum(axis=-1, keepdims=True)


VOLUME_STYLE = obj.DigitStyle(size=(0.06, 0.10), stroke_width=(0.008, 0.012), height=(0.002, 0.006))


class TactileMNISTVolumeVectorEnv(TactilePerceptionVectorEnv):
    """TactileMNISTVolume: estimate the volume of a 3D digit on a 12x12 cm plate by touch, in 32 steps.

    The digits vary in size (6 to 10 cm) and extrusion height (2 to 6 mm), so their volumes spread over several cm^3.
    The target is the digit's mesh volume (trimesh), z-scored with the mean and standard deviation of the training
    digits; the ``error`` metric is the absolute volume error in cm^3.

    ## Action Space
    ``Dict(action=Box(-1, 1, (3,)), prediction=Box(-inf, inf, (1,)))``: the sensor's move (as TactileMNIST's) and the
    z-scored volume.

    ## Observation Space
    ``Dict(sensor_img=Box(0, 255, (32, 32, 3), uint8), sensor_pos=Box(-1, 1, (3,)), time_step=Box(-1, 1, ()))``.

    ## Rewards
    ``-1e-3 * mean(action^2)`` minus the squared error of the z-scored volume.

    ## Starting State
    A uniformly random digit of the split at a uniformly random yaw and position; the sensor at a random position.

    ## Episode End
    Terminates after 32 steps (tactile-mnist's registration; the paper's text does not give the length).

    :param num_envs: Number of batched sub-envs.
    :param split: ``"train"`` or ``"test"``.
    :param mnist_dir: Folder with MNIST's IDX files, as for :class:`TactileMNISTVectorEnv`.
    :param max_objects: Use only the first ``max_objects`` digits of each split.
    :param style: Size, stroke width and height ranges of the digits.
    :param kwargs: The plate, sensor and noise parameters of :class:`TactilePerceptionVectorEnv`.
    """

    def __init__(
        self,
        num_envs: int,
        split: str = "train",
        mnist_dir: str | os.PathLike | None = None,
        max_objects: int | None = None,
        style: obj.DigitStyle = VOLUME_STYLE,
        step_limit: int = 32,
        initial_yaw: float = np.pi,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        objects = digit_objects(split, style, mnist_dir, None, max_objects)
        # The z-scoring uses the training digits in both splits, so that a test prediction means the same.
        train_objects = objects if split == "train" else digit_objects("train", style, mnist_dir, None, max_objects)
        train_volumes = train_objects.volumes
        self.volume_mean_cm3 = float(np.mean(train_volumes) * 1e6)
        self.volume_std_cm3 = float(np.std(train_volumes) * 1e6)
        super().__init__(
            num_envs,
            objects,
            gym.spaces.Box(-np.inf, np.inf, (1,), np.float32),
            gym.spaces.Box(-np.inf, np.inf, (1,), np.float32),
            MSELoss(error_scale=self.volume_std_cm3),
            step_limit=step_limit,
            initial_yaw=initial_yaw,
            render_mode=render_mode,
            **kwargs,
        )

    def _prediction_target(self) -> np.ndarray:
        volumes_cm3 = self.objects.volumes[self.object_indices] * 1e6
        return ((volumes_cm3 - self.volume_mean_cm3) / self.volume_std_cm3).astype(np.float32)[:, None]

    def _caption(self, prediction: np.ndarray, env_id: int) -> str:
        predicted = float(np.asarray(prediction)[env_id, 0]) * self.volume_std_cm3 + self.volume_mean_cm3
        truth = self.objects.volumes[self.object_indices[env_id]] * 1e6
        return f"pred {predicted:.1f} cm3 true {truth:.1f} cm3"


WRENCH_LENGTH = 0.24


def wrench_mesh(length: float = WRENCH_LENGTH, thickness: float = 0.006) -> obj.trimesh.Trimesh:
    """A flat open-end/ring wrench ``length`` long: a handle, an open jaw towards +x and a ring towards -x.

    The heads are placed so that the footprint's bounding box, whose centre is the object frame's origin (and so the
    pose that Toolbox asks for), is centred on the handle; the jaw's opening and the ring's hole tell the ends apart.
    """
    head_radius = 0.085 * length
    opening_half_width = 0.4 * head_radius
    jaw_tip = head_radius * np.sqrt(1.0 - (opening_half_width / head_radius) ** 2)  # how far the jaw's tips reach
    jaw_center, ring_center = length / 2 - jaw_tip, -(length / 2 - head_radius)
    handle = shapely.box(ring_center, -0.03 * length, jaw_center, 0.03 * length)
    ring_disc = shapely.Point(ring_center, 0)
    ring = ring_disc.buffer(head_radius).difference(ring_disc.buffer(0.45 * head_radius))
    opening = shapely.box(jaw_center - 0.2 * head_radius, -opening_half_width, length, opening_half_width)
    jaw = shapely.Point(jaw_center, 0).buffer(head_radius).difference(opening)
    return obj.extrude(shapely.unary_union([handle, ring, jaw]), thickness)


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
            f"wrench|{WRENCH_LENGTH}|2", lambda: obj.mesh_object_set([wrench_mesh()], np.zeros(1, dtype=np.int64))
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
