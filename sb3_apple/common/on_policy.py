"""What the on-policy methods (APPLE-PPO, HAM) share: whole-episode rollouts on the same adapter, episode storage,
history-based acting and metrics as the off-policy APPLE algorithms, and one policy with an actor, a value head and a
prediction head on a backbone.

A rollout always holds whole episodes, because the backbone needs ``o_0..o_t`` for every ``h_t``: it starts from freshly
reset envs and, once ``n_steps`` per env are collected, each env runs on to the end of its episode (the envs of the
paper's tasks all end together, so nothing is thrown away).
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_apple.common.base import ActivePerceptionBase
from sb3_apple.common.buffers import EpisodeBatch, EpisodeReplayBuffer
from sb3_apple.common.history import EpisodeHistory
from sb3_apple.common.metrics import (
    EPISODE_STATS_WINDOW,
    record_episode_metrics,
)
from sb3_apple.common.policies import ActorValuePolicy
from sb3_apple.common.vec_env import ActivePerceptionVecEnv, make_active_perception_vec_env

PREVIOUS_ACTION_KEY = "previous_action"


if TYPE_CHECKING:  # the mixin always sits before PPO or OnPolicyAlgorithm
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm as _OnPolicyBase
else:
    _OnPolicyBase = object


def discounted_advantages(
    rewards: torch.Tensor,
    values: torch.Tensor,
    terminated: torch.Tensor,
    mask: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(lambda) advantages and returns over padded episodes.

    :param rewards: ``(B, L)`` rewards of the steps.
    :param values: ``(B, L + 1)`` values of ``o_0..o_L``; the value after a step that ends an episode without
        terminating it (a time limit) bootstraps the return. All zeros with ``gae_lambda=1`` give the plain discounted
        reward-to-go (REINFORCE).
    :param terminated: ``(B, L)`` whether ``o_{t+1}`` is terminal (no bootstrap).
    :param mask: ``(B, L)`` float, 1 where the step exists.
    :return: ``(advantages, returns)``, each ``(B, L)`` (0 on padding).
    """
    not_terminal = 1.0 - terminated.float()
    deltas = rewards + gamma * not_terminal * values[:, 1:] - values[:, :-1]
    advantages = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[:, 0])
    for t in reversed(range(rewards.shape[1])):
        # The recursion stops at the episode's last step: the next step is padding (mask 0) or terminal.
        continues = not_terminal[:, t] * (mask[:, t + 1] if t + 1 < rewards.shape[1] else 0.0)
        running = deltas[:, t] + gamma * gae_lambda * continues * running
        advantages[:, t] = running
    advantages = advantages * mask
    return advantages, (advantages + values[:, :-1]) * mask


class EpisodicOnPolicyAlgorithm(ActivePerceptionBase, _OnPolicyBase):
    """Mixin placed before SB3's ``PPO`` or ``OnPolicyAlgorithm``: whole-episode rollouts into an episode buffer,
    ``predict`` with the episode history, episode metrics in the logs, atomic saves.

    Subclasses set ``observe_actions`` (feed ``a_{t-1}`` to the backbone as ``previous_action``, as HAM does) and
    implement ``train()``. Env steps count the autoreset step of every episode, as the off-policy algorithms and the
    authors' code do (docs/fidelity.md, row 9); set ``count_reset_steps = False`` on a model to count transitions.
    ``torch_threads`` is torch's CPU thread count while it learns, 1 by default as for the off-policy algorithms
    (see their ``torch_threads``); set it on a model to change it, or to ``None`` to leave torch's setting alone.
    """

    observe_actions: bool = False
    count_reset_steps: bool = True
    policy: ActorValuePolicy  # type: ignore[assignment]  # not SB3's ActorCriticPolicy: the backbone sees episodes
    policy_class: type[ActorValuePolicy]  # type: ignore[assignment]
    # Whole episodes, not SB3's rollout of transitions; None between learn() calls
    rollout_buffer: EpisodeReplayBuffer | None  # type: ignore[assignment]

    @staticmethod
    def _adapt_env(env: Any, n_envs: int, env_kwargs: dict[str, Any] | None) -> ActivePerceptionVecEnv | None:
        return None if env is None else make_active_perception_vec_env(env, n_envs, env_kwargs)


    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        if self.env is not None:
            self.target_layout = self.env.target_layout
            self.max_episode_steps = self.env.max_episode_steps
        self.inner_action_dim = int(np.prod(self.action_space.shape))
        spaces = dict(self.observation_space.spaces)
        if self.observe_actions:
            spaces[PREVIOUS_ACTION_KEY] = gym.spaces.Box(-1.0, 1.0, (self.inner_action_dim,), np.float32)
        self.backbone_observation_space = gym.spaces.Dict(spaces)
        policy_action_space = gym.spaces.Box(-1.0, 1.0, (self.inner_action_dim,), np.float32)
        self.policy = self.policy_class(
            self.backbone_observation_space,
            policy_action_space,
            self.lr_schedule,
            prediction_dim=self.target_layout.prediction_dim,
            **self.policy_kwargs,
        ).to(self.device)
        self.rollout_buffer = None
        if "episode_metrics" not in self.__dict__:  # load() runs this after restoring the saved run's window
            self.episode_metrics: deque[dict[str, np.ndarray]] = deque(maxlen=EPISODE_STATS_WINDOW)
        self._running_metrics: list[list[dict[str, float]]] = []

    # ----------------------------------------------------------------------------------------- acting with history
    def _backbone_observation(self, observation: dict[str, np.ndarray], previous_actions: np.ndarray) -> dict:
        if not self.observe_actions:
            return observation
        return {**observation, PREVIOUS_ACTION_KEY: previous_actions.astype(np.float32)}

    def _act(self, history: EpisodeHistory, steps: np.ndarray, deterministic: bool) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            states = history.latest_states(self.policy.backbone, steps, self.device)
            actions, _ = self.policy.sample_action(states, deterministic)
            predictions = self.policy.prediction_head(states)
        shape = (len(steps), *self.target_layout.prediction_shape)
        return actions.cpu().numpy(), predictions.cpu().numpy().reshape(shape)

    # -------------------------------------------------------------------------------------------------- rollouts
    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: Any, n_rollout_steps: int
    ) -> bool:
        """Collect whole episodes, at least ``n_rollout_steps`` steps per env, into a fresh episode buffer."""
        self.policy.set_training_mode(False)
        n_envs, horizon = env.num_envs, self.max_episode_steps
        buffer = EpisodeReplayBuffer(
            (n_rollout_steps + 2 * horizon) * (n_envs + 1), self.backbone_observation_space, self.inner_action_dim,
            self.target_layout, horizon, n_envs, self.device,
        )
        self.restart_episodes()  # whole episodes only: every rollout starts from envs reset as a resumed run's are
        history = EpisodeHistory(self.backbone_observation_space, horizon, n_envs)
        previous_action = np.zeros((n_envs, self.inner_action_dim), np.float32)
        collecting = np.ones(n_envs, dtype=bool)
        steps_per_env = 0
        callback.on_rollout_start()
        while collecting.any():
            observation = self._backbone_observation(self._last_obs, previous_action)
            steps = history.append(observation)
            actions, predictions = self._act(history, steps, deterministic=False)
            full_action = {"action": self._unscale_inner(actions), "prediction": predictions}
            new_obs, rewards, dones, infos = env.step(full_action)  # type: ignore[arg-type]  # the protocol's dict
            self.num_timesteps += n_envs + (int(np.count_nonzero(dones)) if self.count_reset_steps else 0)
            steps_per_env += 1
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            terminal = {int(i): self._backbone_observation(infos[i]["terminal_observation"], actions[i])
                        for i in np.flatnonzero(dones)}
            buffer.add_adapter_step(observation, actions, infos, dones, terminal)
            record_episode_metrics(self._running_metrics, self.episode_metrics, infos, dones)
            history.start_episodes(dones)
            previous_action = np.where(dones[:, None], 0.0, actions).astype(np.float32)
            self._last_obs = new_obs  # type: ignore[assignment]  # a Dict observation
            if steps_per_env >= n_rollout_steps:
                collecting &= ~dones
        self.rollout_buffer = buffer
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def rollout_episodes(self) -> EpisodeBatch:
        """Every episode of the last rollout."""
        if self.rollout_buffer is None:
            raise RuntimeError("No rollout yet: rollout_episodes() is for train(), after collect_rollouts().")
        return self.rollout_buffer.episodes(self.rollout_buffer.finished_slots())

    def _update_current_progress_remaining(self, num_timesteps: int, total_timesteps: int) -> None:
        # The schedules run over schedule_horizon when it is set (as the off-policy APPLE algorithms' do), so that a
        # shorter run follows the first part of the full run's schedules.
        horizon = getattr(self, "schedule_horizon", None) or total_timesteps
        self._current_progress_remaining = max(0.0, 1.0 - float(num_timesteps) / float(horizon))
