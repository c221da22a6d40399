"""Small tensor and runtime helpers shared by the algorithms."""

from __future__ import annotations

import numpy as np
import torch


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
