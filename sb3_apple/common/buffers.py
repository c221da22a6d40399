"""A replay buffer of whole episodes, which the algorithms sample as padded sequences.

It stores what is needed to recompute rewards at sampling time: the base reward, the prediction target and the loss
weight ``w_t``, never the stale loss-augmented reward. Images stay uint8. All storage is preallocated torch tensors
on the buffer's device (the GPU, if the algorithm runs there), so sampling never leaves the device.
"""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym
import numpy as np
import torch

from sb3_apple.common.prediction import TargetLayout


class EpisodeBatch(NamedTuple):
    """``B`` episodes padded to ``L`` steps (``L + 1`` observations)."""

    observations: dict[str, torch.Tensor]  # (B, L + 1, ...): o_0 .. o_L
    actions: torch.Tensor  # (B, L, A): a_t, taken after observing o_t
    base_rewards: torch.Tensor  # (B, L): r_t for a_t
    targets: torch.Tensor  # (B, L, ...): the label that the prediction made at o_t is scored against
    weights: torch.Tensor  # (B, L): the loss weight w_t
    terminated: torch.Tensor  # (B, L): o_{t+1} is terminal
    mask: torch.Tensor  # (B, L): step t exists (t < episode length)


def _storage_dtype(space: gym.spaces.Box) -> torch.dtype:
    return torch.uint8 if space.dtype == np.uint8 else torch.float32


class EpisodeReplayBuffer:
    """Ring buffer of episodes; each sub-env writes its running episode into a slot of its own.

    :param buffer_size: Capacity in transitions (rounded down to whole episodes of ``max_episode_steps``).
    :param observation_space: The single Dict observation space.
    :param action_dim: Width of the inner action.
    :param target_layout: Shape and dtype of the prediction targets.
    :param max_episode_steps: The longest episode (shorter ones are padded).
    :param n_envs: Sub-envs writing at the same time.
    :param device: Where the storage lives.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: gym.spaces.Dict,
        action_dim: int,
        target_layout: TargetLayout,
        max_episode_steps: int,
        n_envs: int,
        device: torch.device | str = "cpu",
    ):
        self.max_episode_steps = max_episode_steps
        self.capacity = buffer_size // max_episode_steps
        if self.capacity <= n_envs:
            raise ValueError(
                f"buffer_size={buffer_size} holds {self.capacity} episodes of {max_episode_steps} steps, but "
                f"{n_envs} envs write at once; use a buffer_size above {(n_envs + 1) * max_episode_steps}."
            )
        self.n_envs = n_envs
        self.device = torch.device(device)
        steps, obs_steps = max_episode_steps, max_episode_steps + 1

        def zeros(*shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.zeros(self.capacity, *shape, dtype=dtype, device=self.device)

        self.observations = {
            key: zeros(obs_steps, *space.shape, dtype=_storage_dtype(space))
            for key, space in observation_space.spaces.items()
        }
        self.actions = zeros(steps, action_dim)
        self.base_rewards = zeros(steps)
        self.targets = zeros(steps, *target_layout.target_shape, dtype=target_layout.target_dtype)
        self.weights = zeros(steps)
        self.terminated = zeros(steps, dtype=torch.bool)
        # Length of each stored episode; 0 while a slot is empty or its episode is still running.
        self.lengths = zeros(dtype=torch.int64)
        self._next_slot = 0
        self._env_slots = np.array([self._claim_slot() for _ in range(n_envs)])
        self._env_steps = np.zeros(n_envs, dtype=np.int64)

    def _claim_slot(self) -> int:
        slot = self._next_slot
        self._next_slot = (self._next_slot + 1) % self.capacity
        self.lengths[slot] = 0
        return slot

    def _as_tensor(self, value: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(np.asarray(value), device=self.device).to(dtype)

    def add(
        self,
        observations: dict[str, np.ndarray],
        actions: np.ndarray,
        base_rewards: np.ndarray,
        targets: np.ndarray,
        weights: np.ndarray,
        terminated: np.ndarray,
        dones: np.ndarray,
        terminal_observations: dict[int, dict[str, np.ndarray]],
    ) -> None:
        """Record step ``t`` of every sub-env: ``o_t``, ``a_t`` and what followed; close the episodes that ended.

        :param terminal_observations: The last observation of every sub-env whose episode ended, by env index.
        """
        slots, steps = self._env_slots, self._env_steps
        if np.any(steps >= self.max_episode_steps):
            raise RuntimeError(
                f"An episode ran longer than max_episode_steps={self.max_episode_steps}; pass a larger value."
            )
        for key, value in observations.items():
            self.observations[key][slots, steps] = self._as_tensor(value, self.observations[key].dtype)
        self.actions[slots, steps] = self._as_tensor(actions, torch.float32)
        self.base_rewards[slots, steps] = self._as_tensor(base_rewards, torch.float32)
        self.targets[slots, steps] = self._as_tensor(targets, self.targets.dtype)
        self.weights[slots, steps] = self._as_tensor(weights, torch.float32)
        self.terminated[slots, steps] = self._as_tensor(terminated, torch.bool)
        self._env_steps += 1
        for env_index in np.flatnonzero(dones):
            slot, length = slots[env_index], self._env_steps[env_index]
            for key, value in terminal_observations[env_index].items():
                self.observations[key][slot, length] = self._as_tensor(value, self.observations[key].dtype)
            self.lengths[slot] = int(length)
            self._env_slots[env_index] = self._claim_slot()
            self._env_steps[env_index] = 0

    def add_adapter_step(
        self,
        observations: dict[str, np.ndarray],
        actions: np.ndarray,
        infos: list[dict],
        dones: np.ndarray,
        terminal_observations: dict[int, dict[str, np.ndarray]] | None = None,
    ) -> None:
        """:meth:`add` for one step of the env adapter, whose ``infos`` carry each sub-env's base reward, target,
        loss weight, termination flag and (at an episode's end) terminal observation."""
        if terminal_observations is None:
            terminal_observations = {i: infos[i]["terminal_observation"] for i in np.flatnonzero(dones)}
        self.add(
            observations=observations,
            actions=actions,
            base_rewards=np.array([info["base_reward"] for info in infos]),
            targets=np.stack([info["target"] for info in infos]),
            weights=np.array([info["weight"] for info in infos]),
            terminated=np.array([info["terminated"] for info in infos]),
            dones=dones,
            terminal_observations=terminal_observations,
        )

    def discard_running_episodes(self) -> None:
        """Forget the unfinished episodes (after the envs were reset); their slots are rewritten from step 0."""
        self._env_steps[:] = 0

    @property
    def num_episodes(self) -> int:
        return int((self.lengths > 0).sum())

    def size(self) -> int:
        """Stored transitions of finished episodes."""
        return int(self.lengths.sum())

    def finished_slots(self) -> torch.Tensor:
        """The slots that hold a finished episode."""
        return torch.nonzero(self.lengths > 0)[:, 0]

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> EpisodeBatch:
        """``batch_size`` finished episodes, uniformly with replacement."""
        complete = self.finished_slots()
        if len(complete) == 0:
            raise RuntimeError("The replay buffer holds no finished episode yet; raise learning_starts.")
        picks = torch.randint(len(complete), (batch_size,), device=self.device, generator=generator)
        return self.episodes(complete[picks])

    def episodes(self, slots: torch.Tensor) -> EpisodeBatch:
        """The episodes in ``slots``, padded to ``max_episode_steps``."""
        steps = torch.arange(self.max_episode_steps, device=self.device)
        return EpisodeBatch(
            observations={key: value[slots] for key, value in self.observations.items()},
            actions=self.actions[slots],
            base_rewards=self.base_rewards[slots],
            targets=self.targets[slots],
            weights=self.weights[slots],
            terminated=self.terminated[slots],
            mask=steps[None] < self.lengths[slots, None],
        )

    def bytes_per_transition(self) -> float:
        """Storage bytes per transition slot (observations, actions, rewards, targets, weights, flags)."""
        tensors = [*self.observations.values(), self.actions, self.base_rewards, self.targets, self.weights, self.terminated]
        total = sum(t.element_size() * t.nelement() for t in tensors)
        return total / (self.capacity * self.max_episode_steps)
