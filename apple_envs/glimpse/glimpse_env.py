"""Image classification through a small movable glimpse (the CircleSquare and CIFAR10 tasks of the paper)."""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np

from apple_envs.core import ActivePerceptionVectorEnv, empty_prediction_space
from apple_envs.glimpse.datasets import CIFAR10Images, ImageClassificationDataset
from apple_envs.losses import CrossEntropyLoss, LossFn, ZeroLoss, softmax_numpy
from apple_envs.rendering import draw_sensor_trail

ACTION_PENALTY = 1e-3
RENDER_MIN_WIDTH = 128


def project_to_unit_disk(vectors: np.ndarray) -> np.ndarray:
    """Scale vectors longer than 1 back onto the unit circle (per row)."""
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors / np.maximum(norm, 1.0)


def bilinear_glimpses(images: np.ndarray, centers: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Square glimpses sampled bilinearly from a batch of images.

    :param images: ``(n, H, W, C)`` images.
    :param centers: ``(n, 2)`` glimpse centres ``(x, y)`` in pixel coordinates (pixel ``(r, c)`` sits at ``x=c, y=r``).
    :param offsets: ``(G,)`` sample offsets from the centre along each axis, in pixels.
    :return: ``(n, G, G, C)`` float32 glimpses in [0, 1]; rows run along y.
    """
    height, width = images.shape[1:3]
    xs = centers[:, 0, None] + offsets
    ys = centers[:, 1, None] + offsets
    # The lower neighbour stops one pixel short of the border, so that a sample exactly on the last pixel
    # interpolates with weight 1 on it instead of reading past the image.
    x0 = np.clip(np.floor(xs), 0, width - 2).astype(np.int64)
    y0 = np.clip(np.floor(ys), 0, height - 2).astype(np.int64)
    fx = np.clip(xs - x0, 0.0, 1.0)[:, None, :, None]
    fy = np.clip(ys - y0, 0.0, 1.0)[:, :, None, None]
    batch = np.arange(len(images))[:, None, None]
    rows, cols = y0[:, :, None], x0[:, None, :]
    top = images[batch, rows, cols] * (1 - fx) + images[batch, rows, cols + 1] * fx
    bottom = images[batch, rows + 1, cols] * (1 - fx) + images[batch, rows + 1, cols + 1] * fx
    return np.clip(top * (1 - fy) + bottom * fy, 0.0, 1.0).astype(np.float32)


class GlimpseClassificationVectorEnv(ActivePerceptionVectorEnv):
    """Classify an image that the agent sees only through a small glimpse, which it moves each step.

    ## Action Space
    ``Dict(action=Box(-1, 1, (2,)), prediction=Box(-inf, inf, (K,)))``. The action moves the glimpse: it is projected
    into the unit disk (``action_mode="disk"``, ap_gym's code; ``"box"``: per axis, the paper's text) and scaled by
    ``max_step_length`` in normalized coordinates, and the position is clipped to [-1, 1]. The prediction holds the
    logits of the K classes. (Without a prediction, the prediction space is the empty ``Box(-1, 1, (0,))``.)

    ## Observation Space
    ``Dict(glimpse=Box(0, 1, (G, G, C), float32), glimpse_pos=Box(-1, 1, (2,)), time_step=Box(-1, 1, ()))``.
    ``glimpse`` is sampled bilinearly at the continuous glimpse position; ``glimpse_pos`` is ``(x, y)`` normalized
    over the positions where the glimpse fits in the image; ``time_step`` is ``2 t / T - 1``.

    ## Rewards
    ``-1e-3 * ||action||`` (the inner action, after clipping; ap_gym's code; ``action_penalty="squared_norm"``:
    ``-1e-3 * ||action||^2``, the paper's text) minus the prediction loss, the cross-entropy of the logits normalized
    by ``ln K`` (ap_gym 0.5.0; ``normalize_loss=False``: plain, as the paper's text and older ap_gym).

    ## Starting State
    A uniformly random image of the dataset and a uniformly random glimpse position.

    ## Episode End
    The episode terminates after ``step_limit`` steps. It never truncates.

    :param num_envs: Number of batched sub-envs.
    :param dataset: The labelled images.
    :param glimpse_size: Side length ``G`` of the square glimpse in pixels.
    :param max_step_length: Largest glimpse move per step, in normalized coordinates (the span of [-1, 1]).
    :param step_limit: Episode length ``T``.
    :param with_prediction: False removes the prediction and the loss (the NO-PRED ablation).
    :param action_mode: ``"disk"`` or ``"box"`` (see the action space).
    :param action_penalty: ``"norm"`` or ``"squared_norm"`` (see the rewards).
    :param normalize_loss: Divide the cross-entropy by ``ln K``.
    :param render_mode: ``None`` or ``"rgb_array"``.
    """

    def __init__(
        self,
        num_envs: int,
        dataset: ImageClassificationDataset,
        glimpse_size: int = 5,
        max_step_length: float = 0.2,
        step_limit: int = 16,
        with_prediction: bool = True,
        action_mode: str = "disk",
        action_penalty: str = "norm",
        normalize_loss: bool = True,
        render_mode: str | None = None,
    ):
        height, width, channels = dataset.image_shape
        if not 1 <= glimpse_size <= min(height, width):
            raise ValueError(f"glimpse_size={glimpse_size} must lie in [1, {min(height, width)}] for {height}x{width} images.")
        if step_limit < 1:
            raise ValueError(f"step_limit must be at least 1, got {step_limit}.")
        if action_mode not in ("disk", "box"):
            raise ValueError(f"action_mode must be 'disk' or 'box', got {action_mode!r}.")
        if action_penalty not in ("norm", "squared_norm"):
            raise ValueError(f"action_penalty must be 'norm' or 'squared_norm', got {action_penalty!r}.")
        self.action_mode, self.action_penalty = action_mode, action_penalty
        observation_space = gym.spaces.Dict(
            {
                "glimpse": gym.spaces.Box(0.0, 1.0, (glimpse_size, glimpse_size, channels), np.float32),
                "glimpse_pos": gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
                "time_step": gym.spaces.Box(-1.0, 1.0, (), np.float32),
            }
        )
        inner_action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        prediction_space: gym.spaces.Box
        target_space: gym.Space
        loss_fn: LossFn
        if with_prediction:
            prediction_space = gym.spaces.Box(-np.inf, np.inf, (dataset.num_classes,), np.float32)
            target_space = gym.spaces.Discrete(dataset.num_classes)
            loss_fn = CrossEntropyLoss(dataset.num_classes, normalize=normalize_loss)
        else:
            prediction_space = target_space = empty_prediction_space()
            loss_fn = ZeroLoss()
        super().__init__(
            num_envs, observation_space, inner_action_space, prediction_space, target_space, loss_fn, render_mode
        )
        self.dataset = dataset
        self.glimpse_size = glimpse_size
        self.max_step_length = max_step_length
        self.step_limit = step_limit
        self.with_prediction = with_prediction
        # Pixel coordinates (x, y) of the image centre, and how far from it the glimpse centre may travel while the
        # glimpse still fits: normalized position 1 maps to the last such pixel.
        self.image_center = np.array([(width - 1) / 2, (height - 1) / 2])
        self.position_limit = self.image_center - (glimpse_size - 1) / 2
        self.glimpse_offsets = np.arange(glimpse_size) - (glimpse_size - 1) / 2

        self.images = np.zeros((num_envs, height, width, channels), dtype=np.float32)
        self.labels = np.zeros(num_envs, dtype=np.int64)
        self.indices = np.zeros(num_envs, dtype=np.int64)
        self.positions = np.zeros((num_envs, 2))
        self.time_steps = np.zeros(num_envs, dtype=np.int64)
        # For rendering: every position of the episode and the probability of the true label predicted there.
        self._trail_positions = np.zeros((num_envs, step_limit + 1, 2))
        self._trail_quality = np.full((num_envs, step_limit + 1), np.nan)
        self._last_prediction = np.full((num_envs, max(dataset.num_classes, 1)), np.nan)

    # ----------------------------------------------------------------------------------------------- env dynamics
    def _reset_envs(self, mask: np.ndarray) -> None:
        env_ids = np.flatnonzero(mask)
        indices = np.array([self.env_rngs[i].integers(len(self.dataset)) for i in env_ids])
        self.positions[env_ids] = [self.env_rngs[i].uniform(-1.0, 1.0, size=2) for i in env_ids]
        self.indices[env_ids] = indices
        self.images[env_ids], self.labels[env_ids] = self.dataset.get_batch(indices)
        self.time_steps[env_ids] = 0
        self._trail_positions[env_ids] = self.positions[env_ids, None]
        self._trail_quality[env_ids] = np.nan
        self._last_prediction[env_ids] = np.nan

    def _advance(
        self, inner_action: np.ndarray, prediction: Any, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._record_prediction(prediction, active)
        step = project_to_unit_disk(inner_action) if self.action_mode == "disk" else inner_action
        moved = np.clip(self.positions + self.max_step_length * step, -1.0, 1.0)
        self.positions = np.where(active[:, None], moved, self.positions)
        self.time_steps += active
        self._trail_positions[active, self.time_steps[active]] = self.positions[active]
        base_reward = self._base_reward(inner_action)
        terminated = active & (self.time_steps >= self.step_limit)
        return base_reward, terminated, np.zeros(self.num_envs, dtype=bool)

    def _base_reward(self, inner_action: np.ndarray) -> np.ndarray:
        """The reward before the prediction loss, after the glimpse has moved."""
        if self.action_penalty == "squared_norm":
            return -ACTION_PENALTY * np.sum(inner_action**2, axis=-1)
        return -ACTION_PENALTY * np.linalg.norm(inner_action, axis=-1)

    def _record_prediction(self, prediction: Any, active: np.ndarray) -> None:
        if not self.with_prediction:
            return
        probabilities = softmax_numpy(prediction)
        env_ids = np.flatnonzero(active)
        self._last_prediction[env_ids] = probabilities[env_ids]
        self._trail_quality[env_ids, self.time_steps[env_ids]] = probabilities[env_ids, self.labels[env_ids]]

    def _observe(self) -> dict[str, np.ndarray]:
        return {
            "glimpse": self.glimpses_at(self.positions),
            "glimpse_pos": self.positions.astype(np.float32),
            "time_step": (2.0 * self.time_steps / self.step_limit - 1.0).astype(np.float32),
        }

    def _prediction_target(self) -> Any:
        return self.labels.copy() if self.with_prediction else np.zeros((self.num_envs, 0), dtype=np.float32)

    def _info(self) -> dict[str, Any]:
        return {"index": self.indices.copy()}

    # ----------------------------------------------------------------------------------------------------- geometry
    def to_pixels(self, positions: np.ndarray) -> np.ndarray:
        """Normalized glimpse positions ``(..., 2)`` as pixel coordinates ``(x, y)`` of the glimpse centre."""
        return self.image_center + positions * self.position_limit

    def glimpses_at(self, positions: np.ndarray) -> np.ndarray:
        """Glimpses of every sub-env's image at normalized positions ``(num_envs, 2)``."""
        return bilinear_glimpses(self.images, self.to_pixels(positions), self.glimpse_offsets)

    # ---------------------------------------------------------------------------------------------------- rendering
    def render(self) -> np.ndarray | None:  # type: ignore[override]  # one array for the batch, as ap_gym's
        """The image of every sub-env with the glimpse trail, ``(num_envs, H', W', 3)`` uint8."""
        if self.render_mode != "rgb_array":
            return None
        height, width, _ = self.images.shape[1:]
        scale = int(np.ceil(RENDER_MIN_WIDTH / width))
        frames = []
        for i in range(self.num_envs):
            image = np.repeat(np.repeat((self.images[i] * 255).astype(np.uint8), scale, 0), scale, 1)
            frame = np.broadcast_to(image, (height * scale, width * scale, 3)).copy()
            t = self.time_steps[i]
            boxes = self._glimpse_boxes(self._trail_positions[i, : t + 1], scale)
            frames.append(draw_sensor_trail(frame, boxes[:-1], self._trail_quality[i, :t], boxes[-1], self._caption(i)))
        return np.stack(frames)

    def _glimpse_boxes(self, positions: np.ndarray, scale: int) -> np.ndarray:
        # Pixel p covers [p, p + 1) of the image, so a glimpse centred on pixel c spans [c - (G-1)/2, c + (G+1)/2).
        centers = self.to_pixels(positions)
        half = self.glimpse_size / 2
        return np.concatenate([centers - half + 0.5, centers + half + 0.5], axis=-1) * scale

    def _caption(self, env_id: int) -> str | None:
        probabilities = self._last_prediction[env_id]
        if not self.with_prediction or not np.all(np.isfinite(probabilities)):
            return None
        predicted = int(np.argmax(probabilities))
        return f"pred {predicted} ({probabilities[predicted]:.2f}) true {self.labels[env_id]}"


class CIFAR10VectorEnv(GlimpseClassificationVectorEnv):
    """CIFAR10: classify a 32x32 RGB CIFAR-10 image into 10 classes through a 5x5x3 glimpse, in 16 steps.

    ## Action Space
    ``Dict(action=Box(-1, 1, (2,)), prediction=Box(-inf, inf, (10,)))``: the glimpse move (projected into the unit
    disk, times 0.2 in normalized coordinates, about 2.7 px) and the logits of the 10 classes.

    ## Observation Space
    ``Dict(glimpse=Box(0, 1, (5, 5, 3)), glimpse_pos=Box(-1, 1, (2,)), time_step=Box(-1, 1, ()))``.

    ## Rewards
    ``-1e-3 * ||action||`` minus the cross-entropy of the prediction normalized by ``ln 10``.

    ## Starting State
    A uniformly random image of the split and a uniformly random glimpse position.

    ## Episode End
    Terminates after 16 steps.

    :param num_envs: Number of batched sub-envs.
    :param data_dir: Folder with the CIFAR-10 binary files; defaults to ``$APPLE_DATA_DIR``. Without the files,
        construction raises ``FileNotFoundError`` saying which files to put where.
    :param split: ``"train"`` or ``"test"``.
    :param step_limit: Episode length.
    :param render_mode: ``None`` or ``"rgb_array"``.
    """

    def __init__(
        self,
        num_envs: int,
        data_dir: str | os.PathLike | None = None,
        split: str = "train",
        step_limit: int = 16,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        super().__init__(
            num_envs, CIFAR10Images(data_dir, split), step_limit=step_limit, render_mode=render_mode, **kwargs
        )
