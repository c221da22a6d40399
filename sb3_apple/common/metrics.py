"""Episode metrics: collected per sub-env while episodes run, summarized (final, average, per glance) for the logs."""

from __future__ import annotations

from collections.abc import MutableSequence
from typing import Any

import numpy as np
from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat

EPISODE_STATS_WINDOW = 100  # the training episodes that the rollout/ metrics average over, as SB3's stats window


def record_episode_metrics(
    running: list[list[dict[str, float]]], finished: MutableSequence, infos: list[dict[str, Any]], dones: np.ndarray
) -> None:
    """Append each sub-env's step metrics to its running episode, and move the episodes that ended to ``finished``."""
    for env_index, info in enumerate(infos):
        running[env_index].append(info["metrics"])
    for ended in np.flatnonzero(dones):
        steps = running[ended]
        if steps and steps[0]:
            finished.append({name: np.array([s[name] for s in steps]) for name in steps[0]})
        running[ended] = []


def no_running_episodes(running: list[list[dict[str, float]]]) -> bool:
    """Whether the running episodes of :func:`record_episode_metrics` are all empty."""
    return all(not steps for steps in running)


def summarize_episode_metrics(episodes: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """Per metric: its mean at the final step (``<name>_final``), over all steps (``<name>_avg``) and per glance."""
    if not episodes:
        return {}
    summary: dict[str, float] = {}
    for name in episodes[0]:
        values = [episode[name] for episode in episodes]
        summary[f"{name}_final"] = float(np.mean([v[-1] for v in values]))
        summary[f"{name}_avg"] = float(np.mean([v.mean() for v in values]))
        length = min(len(v) for v in values)
        for step in range(length):
            summary[f"{name}_glance_{step:02d}"] = float(np.mean([v[step] for v in values]))
    return summary


def purge_tensorboard_from(logger: Logger, step: int) -> None:
    """Make TensorBoard hide what a run logged at ``step`` and after in its earlier life: a resumed run goes on in the
    same log folder, and the steps that a killed process logged after its last checkpoint are logged again. This is
    TensorBoard's own mechanism (``SummaryWriter(purge_step=...)``); other outputs (CSV) are the callbacks' to cut."""
    for output in logger.output_formats:
        if isinstance(output, TensorBoardOutputFormat) and step > 0:
            from torch.utils.tensorboard import SummaryWriter  # present whenever SB3 made a TensorBoard output

            log_dir = output.writer.log_dir
            output.writer.close()
            output.writer = SummaryWriter(log_dir=log_dir, purge_step=step)
