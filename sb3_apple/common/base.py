"""What every algorithm of the package shares, off- and on-policy: one place for saving and loading, the episode
metrics in the logs, resuming, and the checks that stop a diverging run."""

from __future__ import annotations

import os
from collections import deque
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch

from sb3_apple.common.buffers import EpisodeBatch
from sb3_apple.common.history import ActingState, EpisodeHistory, batch_observation
from sb3_apple.common.metrics import no_running_episodes, purge_tensorboard_from, summarize_episode_metrics
from sb3_apple.common.prediction import TargetLayout
from sb3_apple.common.save_util import load_checked, restore_rng_states, rng_states, save_atomically
from sb3_apple.common.utils import apply_torch_threads, episode_seed, masked_mean
from sb3_apple.common.vec_env import ActivePerceptionVecEnv, sb3_wrap_env

if TYPE_CHECKING:  # the mixin always sits before an SB3 algorithm, whose attributes it uses
    from stable_baselines3.common.base_class import BaseAlgorithm as _AlgorithmBase
else:
    _AlgorithmBase = object


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN or inf; training stops instead of corrupting the networks."""


class ActivePerceptionBase(_AlgorithmBase):
    """Mixin placed before the SB3 algorithm class (through :class:`~sb3_apple.common.off_policy.EpisodicOffPolicyAlgorithm` or
    :class:`~sb3_apple.common.on_policy.EpisodicOnPolicyAlgorithm`).

    Subclasses keep ``episode_metrics`` (a window of finished episodes' per-step metrics) and ``_running_metrics``
    (the running ones, per sub-env), and set ``torch_threads`` and ``apple_policy_class``.
    """

    apple_policy_class: type
    torch_threads: int | None = 1

    # Narrower than SB3's declarations: what every algorithm of the package holds once set up (``env`` is None only
    # for a model loaded without one, which cannot learn until set_env).
    env: ActivePerceptionVecEnv
    observation_space: gym.spaces.Dict
    action_space: gym.spaces.Box
    target_layout: TargetLayout
    max_episode_steps: int
    inner_action_dim: int
    backbone_observation_space: gym.spaces.Dict  # what the backbone sees of a step
    episode_metrics: deque[dict[str, np.ndarray]]
    _running_metrics: list[list[dict[str, float]]]
    _last_obs: dict[str, np.ndarray]  # type: ignore[assignment]

    # Our adapter is already a VecEnv with episode statistics; SB3's Monitor and image transposition would break the
    # dict actions and the channels-last images.
    _wrap_env = staticmethod(sb3_wrap_env)

    def _setup_learn(self, total_timesteps: int, callback: Any = None, reset_num_timesteps: bool = True,
                     tb_log_name: str = "run", progress_bar: bool = False) -> Any:
        apply_torch_threads(self.torch_threads, self.device)
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if not reset_num_timesteps:
            purge_tensorboard_from(self.logger, self.num_timesteps)
        return result

    def between_episodes(self) -> bool:
        """True when no sub-env is inside an episode: all ended at the last step, or none has begun."""
        return no_running_episodes(self._running_metrics)

    def restart_episodes(self) -> None:
        """Reset the envs, seeded from the run's seed and step (:func:`episode_seed`), and forget the running
        episodes. A run resumed from a checkpoint starts this way, so the checkpoint callback calls this right after it
        saves: the run that goes on and every run resumed from the checkpoint then continue alike, step for step."""
        if self.seed is not None:
            self.env.seed(episode_seed(self.seed, self.num_timesteps))
        self._last_obs = self.env.reset()
        self._running_metrics = [[] for _ in range(self.env.num_envs)]

    def dump_logs(self, *args: Any) -> None:
        for name, value in summarize_episode_metrics(list(self.episode_metrics)).items():
            self.logger.record(f"rollout/{name}", value)
        super().dump_logs(*args)

    def _checked(self, name: str, value: Any) -> float:
        """``value`` (a number or a 0-d tensor) as a float; a NaN or inf stops training with
        :class:`NonFiniteLossError`, before its gradient reaches the networks."""
        number = float(value.detach()) if isinstance(value, torch.Tensor) else float(value)
        if not np.isfinite(number):
            raise NonFiniteLossError(
                f"train/{name} became {number} at env step {self.num_timesteps}{self._training_position()}; lower the "
                "learning rates or check the env's rewards."
            )
        return number

    def _training_position(self) -> str:
        """Where in training a non-finite loss appeared, besides the env step (for the error message)."""
        return ""

    # ------------------------------------------------------------------------------------------ acting and losses
    def predict(  # type: ignore[override]  # the protocol's dict action, and the episode history as the state
        self,
        observation: dict[str, np.ndarray],
        state: ActingState | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[dict[str, np.ndarray], ActingState]:
        """The full action ``{"action", "prediction"}`` for the current observation, given the episode so far.

        :param observation: A single observation or a batch of them (leading dimension).
        :param state: The state returned by the previous call (``None`` at the start): the episodes' history, of which
            the backbone keeps its keys and values (or LSTM carry), so a step costs one backbone step.
        :param episode_start: Which batch entries start a new episode (their history is dropped).
        :param deterministic: The mean action instead of a sample.
        :return: The action and the new state.
        """
        observation, single = batch_observation(observation, self.observation_space)
        num_envs = len(observation["time_step"])
        if state is None:
            history = EpisodeHistory(self.backbone_observation_space, self.max_episode_steps, num_envs)
            state = ActingState(history, np.zeros((num_envs, self.inner_action_dim), np.float32))
        else:
            state = state.copy()
        if episode_start is not None:
            state.start_episodes(episode_start)
        steps = state.history.append(self._backbone_observation(observation, state.previous_actions))
        self.policy.set_training_mode(False)  # as SB3's predict: no dropout, normalization by running statistics
        actions, predictions = self._act(state.history, steps, deterministic)
        state.previous_actions = actions
        full_action = {"action": self._unscale_inner(actions), "prediction": predictions}
        if single:
            full_action = {key: value[0] for key, value in full_action.items()}
        return full_action, state

    def _backbone_observation(self, observation: dict[str, np.ndarray], previous_actions: np.ndarray) -> dict:
        """What the backbone sees of a step: the observation (HAM adds the previous action)."""
        return observation

    def _act(self, history: EpisodeHistory, steps: np.ndarray, deterministic: bool) -> tuple[np.ndarray, np.ndarray]:
        """Actions in [-1, 1] ``(n, A)`` and predictions ``(n, *P)`` at the latest step (``steps``) of every episode
        in ``history``, without gradients."""
        raise NotImplementedError

    def _unscale_inner(self, scaled: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1] -> the env's inner action bounds (SB3's convention for squashed policies)."""
        low, high = self.action_space.low, self.action_space.high
        return (low + 0.5 * (scaled + 1.0) * (high - low)).astype(np.float32)

    def prediction_loss(self, predictions: torch.Tensor, batch: EpisodeBatch) -> torch.Tensor:
        """The supervised loss of predictions ``(B, L, P)``: the mean of ``w_t * loss_t`` over the episodes' steps, as
        the authors' code takes it (not over the sum of ``w_t``; docs/fidelity.md, row 7)."""
        step_losses = self.target_layout.torch_loss(predictions, batch.targets, batch.weights)
        return masked_mean(step_losses, batch.mask.float())

    def loss_augmented_rewards(self, predictions: torch.Tensor, batch: EpisodeBatch) -> torch.Tensor:
        """APPLE's reward ``r_t - w_t * loss(prediction(h_t), label_t)`` for predictions ``(B, L, P)``, recomputed with
        the current prediction head rather than stored."""
        return batch.base_rewards - self.target_layout.torch_loss(predictions, batch.targets, batch.weights)

    # -------------------------------------------------------------------------------------------- saving/loading
    def save(  # type: ignore[override]  # a path: a stream cannot be written atomically
        self, path: str | os.PathLike, exclude: Any = None, include: Any = None
    ) -> None:
        """Save atomically: a complete file appears under ``path`` or nothing changes. The file carries the random
        generators' states (torch, numpy), which :meth:`load` restores, so that a resumed run draws what the saved
        one would have drawn next."""
        self._saved_by = type(self).__name__
        self._rng_states = rng_states(self.device)
        save_atomically(super().save, path, exclude=exclude, include=include)

    @classmethod
    def load(  # type: ignore[override]  # trusted: see load_checked
        cls, path: str | os.PathLike, env: Any = None, trusted: bool = False, **kwargs: Any
    ) -> Any:
        """SB3's ``load`` without running code from the file (see :func:`load_checked`; ``trusted=True`` is SB3's own
        unpickling), with one clear ``ValueError`` naming the file for a damaged file or one of another class, and the
        random generators' states of the saved run restored (SB3's load reseeds them with the run's seed)."""
        model = load_checked(cls, super().load, path, trusted=trusted, env=env, **kwargs)
        restore_rng_states(getattr(model, "_rng_states", None), model.device)
        return model

    def _excluded_save_params(self) -> list[str]:
        # backbone_observation_space is derived from the observation space in _setup_model
        return [*super()._excluded_save_params(), "_running_metrics", "backbone_observation_space"]
