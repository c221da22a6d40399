"""APPLE-GRID: the APPLE-CrossQ configuration with a fixed grid-search motion."""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_apple.common.grid import grid_actions, position_key
from sb3_apple.crossq.apple_crossq import AppleCrossQ


class AppleGrid(AppleCrossQ):
    """APPLE-GRID (``grid_policy`` in the paper's data; the CircleSquare baselines figure).

    The sensor follows a fixed serpentine: from its start to the closest corner, then vertical sweeps column by column
    towards the opposite side, as many columns as the episode's path length allows (step size times step limit). The
    motion depends on the start position only, never on what is sensed. As APPLE-RND (the authors' ``grid_policy``
    builds on ``random_act``), only the prediction loss trains the backbone and the prediction head. It works for any
    env with a 2D relative-motion action and a position observation (a ``*pos*`` Box, normalized to [-1, 1]); further
    action components are held at 0.

    :param env: An env id or env, as for :class:`~sb3_apple.AppleCrossQ`.
    :param grid_step_length: How far (in the position observation's units) a unit action moves the sensor in one step;
        read from the env's ``max_step_length`` when not given.
    :param kwargs: The other arguments of :class:`~sb3_apple.AppleCrossQ`.
    """

    trains_actor = False
    trains_critic = False

    def __init__(self, env: Any, grid_step_length: float | None = None, **kwargs: Any):
        self.grid_step_length: float = grid_step_length or 0.0  # 0: read from the env in _setup_model
        super().__init__(env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        self.grid_position_key = position_key(self.observation_space)
        if not self.grid_step_length:
            if self.env is None:
                raise ValueError("AppleGrid needs grid_step_length=... when it has no env to read it from.")
            try:
                self.grid_step_length = float(self.env.get_attr("max_step_length")[0])
            except AttributeError:
                raise ValueError(
                    "The env has no max_step_length; pass grid_step_length=<position change of a unit action>."
                ) from None

    def _control_actions(
        self, policy_actions: np.ndarray, history: dict[str, np.ndarray], steps: np.ndarray
    ) -> np.ndarray:
        positions = history[self.grid_position_key]
        rows = np.arange(len(steps))
        start, current = positions[:, 0, :2], positions[rows, steps, :2]
        planar = grid_actions(start, current, steps, self.grid_step_length, self.max_episode_steps)
        # Further action components (the tactile envs' z) stay 0, so that the whole step goes into the plane.
        actions = np.zeros_like(policy_actions)
        actions[:, :2] = planar
        return actions
