"""Small tensor and runtime helpers shared by the algorithms."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch


def space_shape(space: gym.Space) -> tuple[int, ...]:
    """The shape of an observation, action or prediction space; spaces without one (Dict, Tuple, Graph, ...) cannot be
    a step's observation key or a prediction here."""
    if space.shape is None:
        raise TypeError(f"Expected a space with a shape (a Box), got {space}.")
    return space.shape


def box_spaces(space: gym.spaces.Dict) -> dict[str, gym.spaces.Box]:
    """The Box of every key of a Dict observation space (the buffers store Boxes); other spaces are refused."""
    boxes = {key: value for key, value in space.spaces.items() if isinstance(value, gym.spaces.Box)}
    if len(boxes) != len(space.spaces):
        others = {key: value for key, value in space.spaces.items() if key not in boxes}
        raise TypeError(f"Every observation key must be a Box space; these are not: {others}.")
    return boxes


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` over the steps where ``mask`` is 1 (0 where there are none)."""
    return (values * mask).sum() / mask.sum().clamp_min(1.0)


def flat(x: torch.Tensor) -> torch.Tensor:
    """``(B, L, D)`` -> ``(B * L, D)``."""
    return x.reshape(-1, x.shape[-1])


def apply_torch_threads(threads: int | None, device: torch.device) -> None:
    """``torch.set_num_threads(threads)`` when learning on the CPU (see ``torch_threads``)."""
    if threads is not None and device.type == "cpu" and torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


def episode_seed(seed: int, step: int) -> int:
    """The env seed of episodes that (re)start at env step ``step`` of a run seeded with ``seed``."""
    return int(np.random.SeedSequence([seed, step]).generate_state(1)[0])


def masked_statistics(values: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and standard deviation of ``values`` over the steps where ``mask`` is 1."""
    mean = masked_mean(values, mask)
    return mean, masked_mean((values - mean) ** 2, mask).sqrt()
