"""CircleSquare and its HideAndSeek variant (paper, appendix "CircleSquare Task" and the HideAndSeek experiment)."""

from __future__ import annotations

from typing import Any

import numpy as np

from apple_envs.glimpse.datasets import CircleSquareImages
from apple_envs.glimpse.glimpse_env import GlimpseClassificationVectorEnv


class CircleSquareVectorEnv(GlimpseClassificationVectorEnv):
    """CircleSquare: tell a square from a circle in a 28x28 grayscale image through a 5x5 glimpse.

    The image holds a square of side 8 px (label 0) or a circle of diameter 8 px (label 1), centred on any pixel.
    Object pixels are 1; the background is the gradient ``1 - dist(pixel, object) / ||(28, 28)||``, which points
    the way to the object (``show_gradient=False`` removes it).

    ## Action Space
    ``Dict(action=Box(-1, 1, (2,)), prediction=Box(-inf, inf, (2,)))``: the glimpse move, projected into the unit
    disk and scaled by 0.2 in normalized coordinates (about 2.3 px), and the logits of (square, circle).
    ``hide_and_seek`` with ``with_prediction=False`` has the empty prediction space ``Box(-1, 1, (0,))``.

    ## Observation Space
    ``Dict(glimpse=Box(0, 1, (5, 5, 1)), glimpse_pos=Box(-1, 1, (2,)), time_step=Box(-1, 1, ()))``: the bilinearly
    sampled glimpse, its position ``(x, y)`` normalized over the positions where it fits, and ``2 t / T - 1``.

    ## Rewards
    ``-1e-3 * ||action||`` minus the cross-entropy of the prediction normalized by ``ln 2``. With ``hide_and_seek``,
    the base reward adds ``+d`` for a circle and ``-d`` for a square, where ``d`` is the distance between the glimpse
    and the object centre in normalized coordinates: the agent should flee circles and stay on squares.

    ## Starting State
    A uniformly random label and object centre, and a uniformly random glimpse position.

    ## Episode End
    Terminates after ``step_limit`` steps (16; 32 for HideAndSeek).

    :param num_envs: Number of batched sub-envs.
    :param show_gradient: Whether the background carries the gradient towards the object.
    :param hide_and_seek: Add the HideAndSeek distance term to the base reward.
    :param with_prediction: False removes the prediction and the loss (``CircleSquareHideAndSeekNoPrediction``).
    :param step_limit: Episode length.
    :param render_mode: ``None`` or ``"rgb_array"``.
    :param kwargs: The glimpse parameters of :class:`GlimpseClassificationVectorEnv` (step size, the paper text's
        ``action_mode="box"``, ``action_penalty="squared_norm"`` and ``normalize_loss=False``).
    """

    def __init__(
        self,
        num_envs: int,
        show_gradient: bool = True,
        hide_and_seek: bool = False,
        with_prediction: bool = True,
        step_limit: int = 16,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        self.circle_square_images = CircleSquareImages(show_gradient=show_gradient)
        super().__init__(
            num_envs,
            self.circle_square_images,
            step_limit=step_limit,
            with_prediction=with_prediction,
            render_mode=render_mode,
            **kwargs,
        )
        self.hide_and_seek = hide_and_seek

    def object_positions(self) -> np.ndarray:
        """Normalized position ``(x, y)`` of each sub-env's object centre, in the coordinates of ``glimpse_pos``."""
        row_col = self.circle_square_images.object_center(self.indices)
        return (row_col[:, ::-1] - self.image_center) / self.position_limit

    def _base_reward(self, inner_action: np.ndarray) -> np.ndarray:
        base_reward = super()._base_reward(inner_action)
        if self.hide_and_seek:
            distance = np.linalg.norm(self.positions - self.object_positions(), axis=-1)
            base_reward = base_reward + np.where(self.labels == 1, distance, -distance)
        return base_reward
