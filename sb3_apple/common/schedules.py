"""Schedules over training progress: the update-to-data (UTD) ratio and the learning rates.

All schedules take a progress in [0, 1] (clipped): ``num_timesteps / schedule_horizon`` for the UTD ratio, and for the
learning rates either that or the share of the run's optimizer updates made so far (the authors' choice, see
:func:`cumulative_updates`), so that a run that is stopped early or resumed follows the same schedule as the full run.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sb3_apple.common.presets import ApplePreset


def linear_ramp(initial: float, final: float, ramp_fraction: float, progress: float) -> float:
    """``initial`` at progress 0, moving linearly to ``final`` at ``ramp_fraction``, then constant."""
    if ramp_fraction <= 0:
        return final
    return initial + (final - initial) * min(1.0, max(0.0, progress) / ramp_fraction)


def cumulative_updates(initial: float, final: float, ramp_fraction: float, progress: float, horizon: float) -> float:
    """Updates made by ``progress * horizon`` env steps under :func:`linear_ramp`'s UTD schedule (its integral).

    The authors' code sizes its learning-rate schedules with this count at progress 1 and advances them with every
    optimizer update.
    """
    progress = min(1.0, max(0.0, progress))
    ramp = min(progress, ramp_fraction) if ramp_fraction > 0 else 0.0
    slope = (final - initial) / ramp_fraction if ramp_fraction > 0 else 0.0
    return horizon * ((initial + 0.5 * slope * ramp) * ramp + final * (progress - ramp))


def learning_rate_factor(schedule: str, progress: float, warmup_fraction: float = 0.0) -> float:
    """Multiplier of the base learning rate.

    :param schedule: ``"constant"`` or ``"cosine"`` (linear warm-up over ``warmup_fraction``, then cosine decay to 0
        at progress 1).
    """
    progress = min(1.0, max(0.0, progress))
    if schedule == "constant":
        return 1.0
    if schedule != "cosine":
        raise ValueError(f"Unknown learning-rate schedule {schedule!r}; use 'constant' or 'cosine'.")
    if progress < warmup_fraction:
        return progress / warmup_fraction
    decay_progress = (progress - warmup_fraction) / max(1e-12, 1.0 - warmup_fraction)
    return 0.5 * (1.0 + math.cos(math.pi * decay_progress))


def utd_ratio(preset: ApplePreset, progress: float) -> float:
    """Critic updates per env step at ``progress``: the preset's ramp from ``initial_utd`` to ``final_utd``."""
    return linear_ramp(preset.initial_utd, preset.final_utd, preset.utd_ramp_fraction, progress)


def updates_by(preset: ApplePreset, env_step: float, horizon: int) -> float:
    """Critic updates that the preset's UTD schedule over ``horizon`` env steps has made by ``env_step``."""
    return cumulative_updates(preset.initial_utd, preset.final_utd, preset.utd_ramp_fraction, env_step / horizon, horizon)


def learning_rate_progress(preset: ApplePreset, progress: float, updates_made: int, horizon: int) -> float:
    """Progress of the learning-rate schedules: the share of the run's critic updates made so far (the authors'
    code), or of its env steps, ``progress`` (``lr_schedule_unit="env_steps"``)."""
    if preset.lr_schedule_unit == "env_steps":
        return progress
    return min(1.0, updates_made / max(updates_by(preset, horizon, horizon), 1.0))


def updates_made(preset: ApplePreset, env_step: float, horizon: int) -> float:
    """Critic updates made by ``env_step``: the UTD schedule's count, less that of the ``learning_starts`` steps before
    the first update."""
    return updates_by(preset, env_step, horizon) - updates_by(preset, min(float(preset.learning_starts), env_step), horizon)


def summed_learning_rate(
    preset: ApplePreset, env_step: float, horizon: int, optimizer: str = "actor", points: int = 2000
) -> float:
    """The sum of the learning rates of all steps that ``optimizer`` (``"actor"``: backbone, actor and prediction
    heads; ``"critic"``) has taken by ``env_step`` under the preset's UTD and learning-rate schedules over ``horizon``
    env steps, updates beginning at ``learning_starts``.

    Adam moves a weight by about its learning rate per step, so this sum is how far the schedule has let the weights
    move: two runs whose predictors leave the uniform prediction at about the same summed rate are paced by their
    schedules, not by what their touches show. Integrated over ``points`` intervals (trapezoids: exact for a
    constant rate).
    """
    if optimizer not in ("actor", "critic"):
        raise ValueError(f"optimizer must be 'actor' or 'critic', got {optimizer!r}.")
    base = preset.actor_learning_rate if optimizer == "actor" else preset.critic_learning_rate
    steps_per_update = preset.actor_steps_per_round / preset.policy_delay if optimizer == "actor" else 1.0
    start = min(float(preset.learning_starts), env_step)
    total, previous_updates, previous_factor = 0.0, 0.0, 0.0
    for point in range(points + 1):
        step = start + (env_step - start) * point / points
        updates = updates_made(preset, step, horizon)
        progress = learning_rate_progress(preset, step / horizon, round(updates), horizon)
        factor = learning_rate_factor(preset.lr_schedule, progress, preset.lr_warmup_fraction)
        if point:
            total += 0.5 * (factor + previous_factor) * (updates - previous_updates)
        previous_updates, previous_factor = updates, factor
    return base * steps_per_update * total


class UpdateAccumulator:
    """Turns env steps into gradient updates at a fractional UTD ratio; the fractions carry over between calls.

    For example, at a UTD of 0.25 with 4 envs, every env step (4 transitions) yields one update.
    """

    def __init__(self) -> None:
        self.pending = 0.0

    def updates_for(self, new_env_steps: int, utd_ratio: float) -> int:
        self.pending += new_env_steps * utd_ratio
        updates = int(self.pending + 1e-9)  # 10 x 0.3 is 2.9999999999999996 in floating point
        self.pending -= updates
        return updates


class ExponentialSchedule:
    """An SB3 learning-rate schedule (a function of the remaining progress, 1 -> 0) that decays exponentially from
    ``initial`` to ``final`` over training, as HAM's SGD does."""

    def __init__(self, initial: float, final: float):
        if initial <= 0 or final <= 0:
            raise ValueError(f"An exponential schedule needs positive rates, got {initial} -> {final}.")
        self.initial, self.final = initial, final

    def __call__(self, progress_remaining: float) -> float:
        return self.initial * (self.final / self.initial) ** (1.0 - progress_remaining)
