"""The running episodes' observations: the state that the APPLE algorithms' ``predict`` carries from step to step.

The state is the history itself, preallocated to the longest episode, and what the backbone keeps of it (the
transformer's keys and values, or the LSTM's carry), so that ``h_t`` costs one step of the backbone at every ``t``
instead of a pass over ``o_0..o_t``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from sb3_apple.common.utils import box_spaces, space_shape


class EpisodeHistory:
    """The observations ``o_0..o_t`` of a batch of running episodes, padded to ``max_episode_steps + 1``.

    :param observation_space: The single Dict observation space.
    :param max_episode_steps: The longest episode.
    :param num_envs: Episodes tracked side by side.
    """

    def __init__(self, observation_space: gym.spaces.Dict, max_episode_steps: int, num_envs: int):
        self.max_episode_steps = max_episode_steps
        self.observations = {
            key: np.zeros((num_envs, max_episode_steps + 1, *space.shape), dtype=space.dtype)
            for key, space in box_spaces(observation_space).items()
        }
        self.lengths = np.zeros(num_envs, dtype=np.int64)
        self.cache: list[torch.Tensor] | None = None  # the backbone's, made at the first latest_states()

    def copy(self) -> EpisodeHistory:
        twin = object.__new__(EpisodeHistory)
        twin.max_episode_steps = self.max_episode_steps
        twin.observations = {key: value.copy() for key, value in self.observations.items()}
        twin.lengths = self.lengths.copy()
        twin.cache = None if self.cache is None else [tensor.clone() for tensor in self.cache]
        return twin

    def start_episodes(self, mask: np.ndarray) -> None:
        """Forget the history of the entries where ``mask`` is True (their next observation is an ``o_0``)."""
        self.lengths[np.asarray(mask, dtype=bool).reshape(len(self.lengths))] = 0

    def append(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Add ``o_t`` to every episode; returns ``t`` per episode (where the new observation sits)."""
        if np.any(self.lengths > self.max_episode_steps):
            raise ValueError(f"The episode is longer than max_episode_steps={self.max_episode_steps}; pass episode_start.")
        batch = len(next(iter(observation.values())))
        if batch != len(self.lengths):
            raise ValueError(
                f"The state tracks {len(self.lengths)} episodes, but the observation is a batch of {batch}; pass "
                "state=None to start new episodes."
            )
        rows = np.arange(len(self.lengths))
        for key, value in observation.items():
            self.observations[key][rows, self.lengths] = value
        steps = self.lengths.copy()
        self.lengths += 1
        return steps

    def as_tensors(self, device: torch.device) -> dict[str, torch.Tensor]:
        return {key: torch.as_tensor(value, device=device) for key, value in self.observations.items()}

    def latest_states(self, backbone: Any, steps: np.ndarray, device: torch.device, incremental: bool = True) -> torch.Tensor:
        """``h_t`` of the observations appended last (at ``steps``, as :meth:`append` returned), in eval mode.

        :param backbone: A :class:`~sb3_apple.common.torch_layers.Backbone`.
        :param incremental: One backbone step per call on the cache (O(1) per env step); False recomputes the whole
            history (O(t)), the reference that the incremental path is tested against. A backbone that draws
            dropout in evaluation mode (``Backbone.draws_eval_dropout``) is always recomputed.
        """
        rows = np.arange(len(steps))
        if not incremental or backbone.draws_eval_dropout:
            return backbone(self.as_tensors(device))[torch.as_tensor(rows), torch.as_tensor(steps)]
        if self.cache is None:
            if np.any(steps > 0):
                raise ValueError("This history has steps from before its cache existed; start it with latest_states().")
            self.cache = backbone.new_cache(len(steps), self.max_episode_steps + 1, device)
        latest = {key: torch.as_tensor(value[rows, steps], device=device) for key, value in self.observations.items()}
        return backbone.step(latest, self.cache, torch.as_tensor(steps, device=device))


def batch_observation(observation: dict[str, np.ndarray], single_space: gym.spaces.Dict) -> tuple[dict[str, np.ndarray], bool]:
    """A single observation as a batch of one (and whether it was single), or a batch unchanged.

    Raises ``ValueError`` saying what differs from ``single_space``: not a dict, missing or extra keys, a shape that
    is neither the space's nor a batch of it, or keys that disagree about the batch.
    """
    if not isinstance(observation, Mapping):
        raise ValueError(
            f"predict() takes a dict observation with the keys {sorted(single_space.spaces)}, got "
            f"{type(observation).__name__}."
        )
    expected, given = set(single_space.spaces), set(observation)
    if given != expected:
        raise ValueError(
            f"The observation's keys differ from the env's: missing {sorted(expected - given)}, unexpected "
            f"{sorted(given - expected)}."
        )
    arrays = {key: np.asarray(value) for key, value in observation.items()}
    batch_shapes = {}
    for key, array in arrays.items():
        shape = space_shape(single_space[key])
        if array.shape == shape:
            batch_shapes[key] = ()
        elif array.ndim == len(shape) + 1 and array.shape[1:] == shape:
            batch_shapes[key] = array.shape[:1]
        else:
            raise ValueError(
                f"The observation's {key!r} has shape {array.shape}; expected {shape} (one observation) or "
                f"(batch, {', '.join(map(str, shape))}) (a batch)."
            )
    if len(set(batch_shapes.values())) > 1:
        raise ValueError(f"The observation's keys disagree about the batch: {batch_shapes}.")
    single = batch_shapes[next(iter(batch_shapes))] == ()
    if single:
        arrays = {key: value[None] for key, value in arrays.items()}
    return arrays, single


@dataclass
class ActingState:
    """What ``predict`` carries from step to step: the running episodes' history, and the action each took last (in
    [-1, 1]; zero at an episode's start), which HAM observes."""

    history: EpisodeHistory
    previous_actions: np.ndarray

    def copy(self) -> ActingState:
        return ActingState(self.history.copy(), self.previous_actions.copy())

    def start_episodes(self, mask: np.ndarray) -> None:
        """Forget the entries where ``mask`` is True: their next observation is an ``o_0``."""
        mask = np.asarray(mask, dtype=bool).reshape(len(self.previous_actions))
        self.history.start_episodes(mask)
        self.previous_actions[mask] = 0.0
