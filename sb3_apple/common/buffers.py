"""A replay buffer of whole episodes, which the algorithms sample as padded sequences.

It stores what is needed to recompute rewards at sampling time: the base reward, the prediction target and the loss
weight ``w_t``, never the stale loss-augmented reward. Images stay uint8. All storage is torch tensors on the
buffer's device (the GPU, if the algorithm runs there), so sampling never leaves the device. The tensors grow as
episodes arrive (doubling, up to the capacity), so a default 3M-transition buffer does not take its 10 GiB before the
first step; whether the capacity fits is checked when the buffer is made.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym
import numpy as np
import torch

from sb3_apple.common.prediction import TargetLayout
from sb3_apple.common.utils import box_spaces

BUFFER_FORMAT = "sb3_apple.EpisodeReplayBuffer/1"
# The per-episode tensors besides the observations.
_STEP_FIELDS = ("actions", "base_rewards", "targets", "weights", "terminated", "lengths")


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


def _storage_size(space: gym.spaces.Box) -> int:
    """Bytes of one stored observation of ``space``."""
    return int(np.prod(space.shape, dtype=np.int64)) * (1 if space.dtype == np.uint8 else 4)


def available_memory(device: torch.device) -> int | None:
    """Bytes free for new tensors on ``device``: CUDA's free memory, or Linux's ``MemAvailable``; None if unknown."""
    if device.type == "cuda":
        return torch.cuda.mem_get_info(device)[0]
    if device.type == "cpu":
        try:
            with open("/proc/meminfo") as file:
                for line in file:
                    if line.startswith("MemAvailable:"):
                        return int(line.split()[1]) * 1024
        except OSError:
            return None
    return None


class EpisodeReplayBuffer:
    """Ring buffer of episodes; each sub-env writes its running episode into a slot of its own.

    :param buffer_size: Capacity in transitions (rounded down to whole episodes of ``max_episode_steps``).
    :param observation_space: The single Dict observation space.
    :param action_dim: Width of the inner action.
    :param target_layout: Shape and dtype of the prediction targets.
    :param max_episode_steps: The longest episode (shorter ones are padded).
    :param n_envs: Sub-envs writing at the same time.
    :param device: Where the storage lives.
    :param initial_episodes: Episode slots allocated at first; the storage doubles from there as episodes arrive.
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
        initial_episodes: int = 256,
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
        self.required_bytes = self.capacity * (
            obs_steps * sum(_storage_size(space) for space in box_spaces(observation_space).values())
            + steps * (4 * action_dim + 4 + 4 + 1 + int(np.prod(target_layout.target_shape, dtype=np.int64))
                       * torch.empty((), dtype=target_layout.target_dtype).element_size())
            + 8
        )
        free = available_memory(self.device)
        if free is not None and self.required_bytes > free:
            raise ValueError(
                f"A replay buffer of {self.capacity * max_episode_steps:,} transitions needs "
                f"{self.required_bytes / 2**30:.1f} GiB on {self.device}, which has {free / 2**30:.1f} GiB free; pass "
                "a smaller buffer_size."
            )

        allocated = min(self.capacity, max(initial_episodes, 2 * n_envs))

        def zeros(*shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.zeros(allocated, *shape, dtype=dtype, device=self.device)

        self.observations = {
            key: zeros(obs_steps, *space.shape, dtype=_storage_dtype(space))
            for key, space in box_spaces(observation_space).items()
        }
        self.actions = zeros(steps, action_dim)
        self.base_rewards = zeros(steps)
        self.targets = zeros(steps, *target_layout.target_shape, dtype=target_layout.target_dtype)
        self.weights = zeros(steps)
        self.terminated = zeros(steps, dtype=torch.bool)
        # Length of each stored episode; 0 while a slot is empty or its episode is still running.
        self.lengths = zeros(dtype=torch.int64)
        self._next_slot = 0
        self._slots_used = 0  # slots ever claimed (all of them once the ring has wrapped): what a saved file holds
        self._env_slots = np.array([self._claim_slot() for _ in range(n_envs)])
        self._env_steps = np.zeros(n_envs, dtype=np.int64)

    @property
    def allocated_episodes(self) -> int:
        """Episode slots allocated so far (at most ``capacity``)."""
        return len(self.lengths)

    def _claim_slot(self) -> int:
        slot = self._next_slot
        if slot >= self.allocated_episodes:
            self._grow(min(self.capacity, max(slot + 1, 2 * self.allocated_episodes)))
        self._next_slot = (self._next_slot + 1) % self.capacity
        self._slots_used = max(self._slots_used, slot + 1)
        for tensor in self._storage().values():
            tensor[slot] = 0  # a reused slot must not show its old episode beyond the new one's end
        return slot

    def _grow(self, episodes: int) -> None:
        # New tensors rather than resize_(), which torch refuses once save() has shown a storage to numpy.
        def grown(tensor: torch.Tensor) -> torch.Tensor:
            larger = torch.zeros((episodes, *tensor.shape[1:]), dtype=tensor.dtype, device=tensor.device)
            larger[: len(tensor)] = tensor  # unclaimed slots stay zero: empty (length 0)
            return larger

        self.observations = {key: grown(value) for key, value in self.observations.items()}
        for name in _STEP_FIELDS:
            setattr(self, name, grown(getattr(self, name)))

    # ----------------------------------------------------------------------------------------------- files
    def _storage(self) -> dict[str, torch.Tensor]:
        tensors = {f"observations/{key}": value for key, value in self.observations.items()}
        tensors.update(actions=self.actions, base_rewards=self.base_rewards, targets=self.targets,
                       weights=self.weights, terminated=self.terminated, lengths=self.lengths)
        return tensors

    def save(self, path: str | os.PathLike) -> Path:
        """Write the buffer to ``path`` (``.npz`` is appended if missing), atomically, without pickle.

        Only the slots written so far are stored, with a header (the ring's state) and a SHA-256 of every array, so
        that :meth:`load` refuses a file that was changed or damaged. Returns the path written.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays = {name: tensor[: self._slots_used].cpu().numpy() for name, tensor in self._storage().items()}
        header = {
            "format": BUFFER_FORMAT,
            "capacity": self.capacity,
            "max_episode_steps": self.max_episode_steps,
            "n_envs": self.n_envs,
            "next_slot": self._next_slot,
            "slots_used": self._slots_used,
            "env_slots": self._env_slots.tolist(),
            "env_steps": self._env_steps.tolist(),
        }
        header["sha256"] = {"header": _header_digest(header), **{name: _digest(a) for name, a in arrays.items()}}
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
        temporary = path.with_name(path.name + ".tmp")
        with temporary.open("wb") as file:
            np.savez(file, **arrays)  # type: ignore[arg-type]  # no array is named allow_pickle
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, device: torch.device | str = "cpu") -> EpisodeReplayBuffer:
        """A buffer written by :meth:`save`; the file is read without pickle, and checked against its checksums.

        Raises ``ValueError`` naming the file when it is not such a buffer or does not match its checksums.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            raise ValueError(f"{path} is not a replay buffer written by EpisodeReplayBuffer.save: {error}") from error
        try:
            header = json.loads(arrays.pop("header").tobytes())
        except (KeyError, ValueError) as error:
            raise ValueError(
                f"{path} has no readable buffer header; it was not written by EpisodeReplayBuffer.save."
            ) from error
        if header.get("format") != BUFFER_FORMAT:
            raise ValueError(f"{path} holds format {header.get('format')!r}, expected {BUFFER_FORMAT!r}.")
        digests = header.get("sha256", {})
        damaged = sorted(name for name, array in arrays.items() if digests.get(name) != _digest(array))
        if digests.get("header") != _header_digest({k: v for k, v in header.items() if k != "sha256"}):
            damaged.insert(0, "header")
        if damaged or set(digests) != {"header", *arrays}:
            raise ValueError(
                f"{path} does not match its checksums ({', '.join(damaged) or 'missing arrays'}): the file is damaged "
                "or was changed; do not train on it."
            )
        buffer = cls.__new__(cls)
        buffer.capacity, buffer.max_episode_steps = header["capacity"], header["max_episode_steps"]
        buffer.n_envs, buffer.device = header["n_envs"], torch.device(device)
        buffer._next_slot, buffer._slots_used = header["next_slot"], header["slots_used"]
        buffer._env_slots = np.array(header["env_slots"], dtype=np.int64)
        buffer._env_steps = np.array(header["env_steps"], dtype=np.int64)

        def restored(array: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(array).to(buffer.device, copy=True)

        buffer.observations = {
            name.split("/", 1)[1]: restored(array) for name, array in arrays.items() if name.startswith("observations/")
        }
        for name in _STEP_FIELDS:
            setattr(buffer, name, restored(arrays[name]))
        return buffer

    def check_fits(
        self, source: str | os.PathLike, observation_space: gym.spaces.Dict, n_envs: int, max_episode_steps: int
    ) -> None:
        """Raise ``ValueError`` naming ``source`` (where the buffer was read from) unless it was filled by
        ``n_envs`` envs with ``max_episode_steps``-step episodes of ``observation_space``'s observations."""
        if self.n_envs != n_envs:
            raise ValueError(
                f"{source} was written by {self.n_envs} envs, but this model has {n_envs}; "
                f"set_env() an env with {self.n_envs} sub-envs first."
            )
        expected = {key: space.shape for key, space in observation_space.spaces.items()}
        stored = {key: tuple(value.shape[2:]) for key, value in self.observations.items()}
        if stored != expected or self.max_episode_steps != max_episode_steps:
            raise ValueError(
                f"{source} holds episodes of {self.max_episode_steps} steps with observations {stored}, but this "
                f"model's env has {max_episode_steps} steps and {expected}; it belongs to another env."
            )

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
        for env_index in map(int, np.flatnonzero(dones)):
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
            terminal_observations = {int(i): infos[i]["terminal_observation"] for i in np.flatnonzero(dones)}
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

    def newest_finished_slots(self, count: int) -> torch.Tensor:
        """The slots of the ``count`` most recently begun finished episodes, newest first (the ring's claim order)."""
        finished = self.finished_slots()
        age = (self._next_slot - 1 - finished) % self._slots_used  # 0: the slot claimed last
        return finished[torch.argsort(age)][:count]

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
        return sum(t[0].nbytes for t in tensors) / self.max_episode_steps


def _digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def _header_digest(header: dict) -> str:
    return hashlib.sha256(json.dumps(header, sort_keys=True).encode()).hexdigest()
