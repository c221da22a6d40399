"""The off-policy half of APPLE, what AppleSAC and AppleCrossQ share: env adaptation, the episode buffer, acting
with history, and ``train()`` (``on_policy.py`` is the on-policy half, for PPO and HAM).

The algorithms differ only in how the critic values the current and next states
(:meth:`EpisodicOffPolicyAlgorithm._critic_values`) and in what ends an update
(:meth:`EpisodicOffPolicyAlgorithm._after_update`); everything else, the training math included, is here once.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.save_util import load_from_pkl

from sb3_apple.common.base import ActivePerceptionBase
from sb3_apple.common.buffers import EpisodeBatch, EpisodeReplayBuffer
from sb3_apple.common.history import ActingState, EpisodeHistory
from sb3_apple.common.metrics import (
    EPISODE_STATS_WINDOW,
    record_episode_metrics,
)
from sb3_apple.common.policies import ApplePolicy
from sb3_apple.common.presets import DEFAULT_N_ENVS, ApplePreset, get_preset
from sb3_apple.common.progress import ProgressCallback
from sb3_apple.common.schedules import (
    UpdateAccumulator,
    learning_rate_factor,
    learning_rate_progress,
    updates_by,
    utd_ratio,
)
from sb3_apple.common.torch_layers import uses_vision_encoder
from sb3_apple.common.utils import episode_seed, flat, masked_mean
from sb3_apple.common.vec_env import ActivePerceptionVecEnv, make_active_perception_vec_env

if TYPE_CHECKING:  # the mixin always sits before SAC or CrossQ
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm as _OffPolicyBase
else:
    _OffPolicyBase = object

PURE_RL_PREDICTION_SCALE = 10.0  # our choice: logits in [-10, 10] span probabilities from 2e-9 to 1 - 2e-9


def observation_has_vision(observation_space: gym.spaces.Dict) -> bool:
    return any(uses_vision_encoder(space) for space in observation_space.spaces.values())


class EpisodicOffPolicyAlgorithm(ActivePerceptionBase, _OffPolicyBase):
    """Mixin placed before SB3's ``SAC`` or sb3-contrib's ``CrossQ`` in the bases of an APPLE algorithm (AppleSAC,
    AppleCrossQ and the baselines built on them); :meth:`__init__` documents the arguments they all take."""

    algorithm_name: str  # preset family: "sac" or "crossq"
    apple_policy_class: type
    policy: ApplePolicy
    policy_class: type[ApplePolicy]  # type: ignore[assignment]
    # Whole episodes, not SB3's transitions; made by learn() (it grows as it fills), None before
    replay_buffer: EpisodeReplayBuffer  # type: ignore[assignment]
    _rollout_state: ActingState | None  # the acting state of the running episodes, None before their first step
    # False for the fixed-control baselines (APPLE-RND, APPLE-GRID): their actions come from _control_actions and only
    # the critic, the backbone and the prediction head train.
    trains_actor: bool = True
    # False for APPLE-RND and APPLE-GRID, as the authors run them (``disable_critic_update``): no critic step, so only
    # the prediction loss trains the backbone.
    trains_critic: bool = True
    # predict() steps the backbone on a cache of the episode so far (O(1) per env step); False recomputes the episode.
    incremental_acting: bool = True

    def __init__(
        self,
        env: Any,
        n_envs: int | None = None,
        env_kwargs: dict[str, Any] | None = None,
        schedule_horizon: int | None = None,
        backbone: str = "transformer",
        pure_rl: bool = False,
        buffer_size: int | None = None,
        count_reset_steps: bool = True,
        transformer_kwargs: dict[str, Any] | None = None,
        vit_kwargs: dict[str, Any] | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: torch.device | str = "auto",
        torch_threads: int | None = 1,
        _init_setup_model: bool = True,
        policy: Any = None,  # given by SB3's load(); the policy class is fixed
        **preset_overrides: Any,
    ):
        """Build the algorithm on ``env`` with the paper's preset for it.

        :param env: An env id (built with ``gym.make_vec``), a gymnasium env or a gymnasium vector env that follows the
            active-perception protocol (ours or ap_gym's). A plain env raises ``TypeError``.
        :param n_envs: Parallel envs when ``env`` is an id (default: the preset's 4).
        :param env_kwargs: Keyword arguments for ``gym.make_vec``.
        :param schedule_horizon: Env steps over which the UTD and learning-rate schedules run; default: the
            ``total_timesteps`` of the first ``learn`` call, so that a run stopped early or resumed keeps its schedule.
        :param backbone: The temporal model: ``"transformer"`` (the paper's causal transformer) or ``"lstm"`` (the LSTM
            ablation, ``*_lstm`` in the paper's data); the per-step encoder is the same.
        :param pure_rl: PURE-RL (``*_pure_rl`` in the paper's data): the prediction becomes part of the RL action
            (squashed to [-1, 1], times 10), learned from the loss in the reward only; no supervised prediction loss.
        :param buffer_size: Replay capacity in transitions; default: the whole run, capped with a vision encoder at the
            preset's ``vision_buffer_size_per_env`` (1.25M, the authors') times ``n_envs``.
        :param count_reset_steps: Count the env step that each automatic reset spends, as ap_gym and the authors'
            code do (T + 1 steps per T-step episode, for the x-axis, ``learning_starts`` and the schedules); False
            counts transitions (docs/fidelity.md, row 9).
        :param transformer_kwargs: Overrides of the causal transformer (``model_dim``, ``num_layers``, ...).
        :param vit_kwargs: Overrides of the ViT encoder (``patch_size``, ``width``, ...).
        :param policy_kwargs: Overrides of the policy's constructor arguments.
        :param tensorboard_log: TensorBoard log folder.
        :param verbose: 0 silent, 1 SB3's progress tables.
        :param seed: Random seed.
        :param device: ``"auto"``, ``"cpu"`` or ``"cuda"``.
        :param torch_threads: torch's intra-op threads while this model learns on the CPU (``torch.set_num_threads``,
            set at each ``learn`` call; process-wide). Default 1: APPLE's kernels are too small to gain from more
            (at most 1.2x with 2 threads on an idle 2-core box) and lose 7-12x when the cores are shared
            (docs/notes/2026-12-13_update_throughput.md). ``None`` leaves torch's setting alone. Ignored on other devices.
        :param preset_overrides: Any field of :class:`sb3_apple.common.presets.ApplePreset` (``batch_size``,
            ``actor_learning_rate``, ``initial_utd``, ``learning_starts``, ...); the rest comes from the paper's preset
            for this algorithm and the env's observations. An unknown keyword raises ``TypeError`` naming the fields.
        """
        vec_env, preset = self._resolve(env, n_envs, env_kwargs, backbone, preset_overrides)
        self._init_apple_state(preset, backbone, schedule_horizon, transformer_kwargs, vit_kwargs)
        self.buffer_size_override = buffer_size
        self.count_reset_steps = count_reset_steps
        if torch_threads is not None and torch_threads < 1:
            raise ValueError(f"torch_threads must be a positive thread count or None, got {torch_threads}.")
        self.torch_threads = torch_threads
        self.pure_rl = pure_rl
        super().__init__(
            policy=self.apple_policy_class,
            env=vec_env,  # type: ignore[arg-type]  # None when SB3's load() builds the model
            learning_rate=preset.actor_learning_rate,
            buffer_size=buffer_size or 1,
            learning_starts=preset.learning_starts,
            batch_size=preset.batch_size,
            gamma=preset.gamma,
            train_freq=1,
            gradient_steps=-1,  # train() receives the new env transitions and applies the UTD schedule
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,  # type: ignore[call-arg]  # SAC's and CrossQ's argument
            **self._base_algorithm_kwargs(preset),
        )
        if _init_setup_model:
            self._setup_model()

    def _base_algorithm_kwargs(self, preset: ApplePreset) -> dict[str, Any]:
        """Constructor arguments that only the SB3 base class of this algorithm takes."""
        return {}

    # ------------------------------------------------------------------------------------------------ construction
    def _resolve(
        self,
        env: Any,
        n_envs: int | None,
        env_kwargs: dict[str, Any] | None,
        temporal_model: str,
        preset_overrides: dict[str, Any],
    ) -> tuple[ActivePerceptionVecEnv | None, ApplePreset]:
        """Adapt the env and pick the preset by its observations and the backbone (overridden by keyword)."""
        if env is None:  # loading: the preset travels in the saved data
            return None, get_preset(self.algorithm_name, False).override(**preset_overrides)
        vec_env = make_active_perception_vec_env(env, n_envs or DEFAULT_N_ENVS, env_kwargs)
        has_vision = observation_has_vision(vec_env.observation_space)
        preset = get_preset(self.algorithm_name, has_vision, temporal_model)
        return vec_env, preset.override(**preset_overrides)

    def _init_apple_state(
        self,
        preset: ApplePreset,
        temporal_model: str,
        schedule_horizon: int | None,
        transformer_kwargs: dict[str, Any] | None,
        vit_kwargs: dict[str, Any] | None,
    ) -> None:
        self.preset = preset
        self.temporal_model = temporal_model
        self.schedule_horizon = schedule_horizon
        self.transformer_kwargs = transformer_kwargs
        self.vit_kwargs = vit_kwargs
        self.update_accumulator = UpdateAccumulator()
        self.n_critic_updates = 0
        self.update_seconds = 0.0  # time spent in updates, for the progress report's ETA
        self._pending_reset_steps = 0
        self.episode_metrics: deque[dict[str, np.ndarray]] = deque(maxlen=EPISODE_STATS_WINDOW)
        self._running_metrics: list[list[dict[str, float]]] = []
        self._rollout_state = None
        self._train_stats: dict[str, list[torch.Tensor]] = {}

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self._convert_train_freq()
        if self.env is not None:  # else (loaded without an env) both come with the saved data
            self.target_layout = self.env.target_layout
            self.max_episode_steps = self.env.max_episode_steps
        self.policy_kwargs = {
            "prediction_dim": self.target_layout.prediction_dim,
            "temporal_model": self.temporal_model,
            "transformer_kwargs": self.transformer_kwargs,
            "vit_kwargs": self.vit_kwargs,
            "critic_hidden_dim": self.preset.critic_hidden_dim,
            "critic_norm": self.preset.critic_norm,
            "critic_input_norm": self.preset.critic_input_norm,
            "critic_skip_connection": self.preset.critic_skip_connection,
            "critic_hidden_norm_statistics": self.preset.critic_hidden_norm_statistics,
            "lstm_kwargs": {"hidden_dim": self.preset.lstm_hidden_dim},
            "embedding_dims": self.preset.lstm_embedding_dims if self.temporal_model == "lstm" else (),
            "actor_learning_rate": self.preset.actor_learning_rate,
            "critic_learning_rate": self.preset.critic_learning_rate,
            "weight_decay": self.preset.weight_decay,
            **{key: value for key, value in (self.policy_kwargs or {}).items() if key != "use_sde"},
        }
        self.inner_action_dim = int(np.prod(self.action_space.shape))
        self.backbone_observation_space = self.observation_space
        policy_action_space = self.action_space
        if self.pure_rl:
            # PURE-RL: the prediction is part of the action, squashed to [-1, 1] and scaled to logits/values.
            extra = self.target_layout.prediction_dim
            policy_action_space = gym.spaces.Box(
                np.concatenate([self.action_space.low, -np.ones(extra)]).astype(np.float32),
                np.concatenate([self.action_space.high, np.ones(extra)]).astype(np.float32),
            )
        self.policy = self.policy_class(self.observation_space, policy_action_space, self.lr_schedule, **self.policy_kwargs)
        self.policy = self.policy.to(self.device)
        self.actor, self.critic = self.policy, self.policy  # SB3 expects these aliases
        self.target_entropy = -float(np.prod(policy_action_space.shape))
        # The temperature starts at 1 (log 0) and follows the critic's learning rate, as in the authors' code.
        self.log_ent_coef = torch.zeros(1, device=self.device, requires_grad=True)
        self.ent_coef_optimizer = torch.optim.AdamW(
            [self.log_ent_coef], lr=self.preset.critic_learning_rate, weight_decay=self.preset.weight_decay
        )
        self.replay_buffer = None  # type: ignore[assignment]

    def _make_replay_buffer(self) -> EpisodeReplayBuffer:
        if self.buffer_size_override is not None:
            buffer_size = self.buffer_size_override
        else:
            # Without images the whole run fits: the buffer holds every transition. With images, the authors' cap.
            buffer_size = self.horizon + (self.n_envs + 1) * self.max_episode_steps
            if observation_has_vision(self.observation_space):
                buffer_size = min(buffer_size, self.preset.vision_buffer_size_per_env * self.n_envs)
        buffer = EpisodeReplayBuffer(
            buffer_size,
            self.observation_space,
            int(np.prod(self.policy.action_space.shape)),
            self.target_layout,
            self.max_episode_steps,
            self.n_envs,
            self.device,
        )
        if self.verbose:
            print(f"Replay buffer: {buffer.capacity * self.max_episode_steps:,} transitions, "
                  f"{buffer.required_bytes / 2**30:.2f} GiB on {self.device} at capacity")
        return buffer

    # ---------------------------------------------------------------------------------------------------- learning
    def learn(self, total_timesteps: int, callback: Any = None, log_interval: int = 4, tb_log_name: str | None = None,
              reset_num_timesteps: bool = True, progress_bar: bool = False) -> EpisodicOffPolicyAlgorithm:
        end = int(total_timesteps) + (0 if reset_num_timesteps else self.num_timesteps)
        if self.schedule_horizon is None:
            # The schedules run over the first learn() call; a resumed or extended run keeps that horizon.
            self.schedule_horizon = end
        if self.replay_buffer is None:
            self.replay_buffer = self._make_replay_buffer()
        if end <= self.learning_starts:
            warnings.warn(
                f"learn({total_timesteps:,}) ends at env step {end:,}, before learning_starts={self.learning_starts:,}: "
                "it only collects episodes and makes no update. Train for longer, or pass a smaller learning_starts "
                f"(e.g. {type(self).__name__}(env, learning_starts={max(1, end // 2):,})).",
                UserWarning,
                stacklevel=2,
            )
        if progress_bar:  # ours: labelled, with an ETA from the UTD schedule, and plain lines when not on a terminal
            callback = [ProgressCallback(), *(callback if isinstance(callback, list) else [callback] if callback else [])]
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=False,
        )

    def remaining_updates(self, end_step: int) -> float:
        """Critic updates that the UTD schedule still makes from now to ``end_step`` env steps."""
        start = max(self.num_timesteps, self.learning_starts)
        if end_step <= start:
            return 0.0
        return max(0.0, updates_by(self.preset, end_step, self.horizon) - updates_by(self.preset, start, self.horizon))

    def _setup_learn(self, total_timesteps: int, callback: Any = None, reset_num_timesteps: bool = True,
                     tb_log_name: str = "run", progress_bar: bool = False) -> Any:
        previous_observation = self._last_obs
        if previous_observation is None and self.num_timesteps > 0 and self.seed is not None and self.env is not None:
            # A resumed run resets fresh envs as restart_episodes() does, so that it continues as the saved run did.
            self.env.seed(episode_seed(self.seed, self.num_timesteps))
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if self._last_obs is not previous_observation or self._rollout_state is None:
            # SB3 reset the envs: the episodes that were running (e.g. in a checkpoint) are gone.
            self._rollout_state = None
            self._running_metrics = [[] for _ in range(self.n_envs)]
            self.replay_buffer.discard_running_episodes()
        return result

    def restart_episodes(self) -> None:
        super().restart_episodes()
        self._last_episode_starts = np.ones((self.env.num_envs,), dtype=bool)
        self._rollout_state = None
        self.replay_buffer.discard_running_episodes()

    # SB3's attribute names for what the preset holds: one source of truth, so that setting them takes effect.
    @property
    def policy_delay(self) -> int:
        """Critic updates per round of actor updates (the preset's ``policy_delay``); settable."""
        return self.preset.policy_delay

    @policy_delay.setter
    def policy_delay(self, value: int) -> None:
        if int(value) < 1:
            raise ValueError(f"policy_delay must be a positive number of critic updates, got {value}.")
        self.preset = self.preset.override(policy_delay=int(value))

    @property
    def ent_coef(self) -> str:
        """Always ``"auto"``: the entropy temperature is learned, as in the authors' code."""
        return "auto"

    @ent_coef.setter
    def ent_coef(self, value: Any) -> None:
        if value != "auto":
            raise ValueError(f"APPLE learns its entropy temperature (ent_coef='auto'); a fixed ent_coef={value!r} is "
                             "not supported. Its learning rate is the critic's.")

    @property
    def target_update_interval(self) -> int:
        """Always 1: SAC's target networks are Polyak-averaged after every critic update."""
        return 1

    @target_update_interval.setter
    def target_update_interval(self, value: int) -> None:
        if value != 1:
            raise ValueError(f"APPLE updates its target networks after every critic update; "
                             f"target_update_interval={value!r} is not supported (tau sets how fast they follow).")

    @property
    def horizon(self) -> int:
        """Env steps of the schedules (UTD, learning rates): ``schedule_horizon``, or the first learn() call's."""
        return max(1, self.schedule_horizon or 1)

    @property
    def progress(self) -> float:
        """Training progress over the schedule horizon, in [0, 1]."""
        return min(1.0, self.num_timesteps / self.horizon)

    def current_utd(self) -> float:
        return utd_ratio(self.preset, self.progress)

    def learning_rate_progress(self) -> float:
        """Progress of the learning-rate schedules (see :func:`~sb3_apple.common.schedules.learning_rate_progress`)."""
        return learning_rate_progress(self.preset, self.progress, self.n_critic_updates, self.horizon)

    def _set_learning_rates(self) -> None:
        factor = learning_rate_factor(self.preset.lr_schedule, self.learning_rate_progress(), self.preset.lr_warmup_fraction)
        for optimizer, base in (
            (self.policy.actor_optimizer, self.preset.actor_learning_rate),
            (self.policy.critic_optimizer, self.preset.critic_learning_rate),
            (self.ent_coef_optimizer, self.preset.critic_learning_rate),
        ):
            for group in optimizer.param_groups:
                group["lr"] = base * factor
        self.logger.record("train/learning_rate_actor", self.preset.actor_learning_rate * factor)
        self.logger.record("train/learning_rate_critic", self.preset.critic_learning_rate * factor)

    # ----------------------------------------------------------------------------------------- acting with history
    def _act(self, history: EpisodeHistory, steps: np.ndarray, deterministic: bool) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            states = history.latest_states(self.policy.backbone, steps, self.device, self.incremental_acting)
            actions, _ = self.policy.sample_action(states, deterministic)
            predictions = self._predictions(states, actions)
        env_actions = self._control_actions(actions.cpu().numpy()[:, : self.inner_action_dim], history.observations, steps)
        return env_actions, predictions.cpu().numpy().reshape((len(steps), *self.target_layout.prediction_shape))

    def _predictions(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The predictions made at ``states``: the prediction head's, or (PURE-RL) the tail of the actions."""
        if self.pure_rl:
            return actions[..., self.inner_action_dim :] * PURE_RL_PREDICTION_SCALE
        return self.policy.prediction_head(states)

    def _control_actions(
        self, policy_actions: np.ndarray, history: dict[str, np.ndarray], steps: np.ndarray
    ) -> np.ndarray:
        """The actions (in [-1, 1]) sent to the env after ``steps`` steps of the episodes in ``history``: the actor's,
        unless a fixed-control baseline overrides this."""
        return policy_actions

    def _sample_action(  # type: ignore[override]  # the protocol's dict action goes to the env
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        full_action, self._rollout_state = self.predict(self._last_obs, self._rollout_state)
        low, high = self.action_space.low, self.action_space.high
        scaled_action = (2.0 * (full_action["action"] - low) / (high - low) - 1.0).astype(np.float32)
        if self.pure_rl:
            flat_prediction = full_action["prediction"].reshape(len(scaled_action), -1)
            scaled_action = np.concatenate([scaled_action, flat_prediction / PURE_RL_PREDICTION_SCALE], axis=1)
        if self.num_timesteps < learning_starts and self.trains_actor:
            # Warm-up: uniform actions, while the env still scores the (untrained) predictions.
            scaled_action = np.random.uniform(-1.0, 1.0, size=scaled_action.shape).astype(np.float32)
            full_action["action"] = self._unscale_inner(scaled_action[:, : self.inner_action_dim])
            if self.pure_rl:
                prediction = scaled_action[:, self.inner_action_dim :] * PURE_RL_PREDICTION_SCALE
                full_action["prediction"] = prediction.reshape(full_action["prediction"].shape)
        return full_action, scaled_action

    def _store_transition(  # type: ignore[override]  # whole episodes and dict observations
        self,
        replay_buffer: EpisodeReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        replay_buffer.add_adapter_step(self._last_obs, buffer_action, infos, dones)
        if self.count_reset_steps:
            # ap_gym's NEXT_STEP autoreset spends one env step on every reset, and the authors' code counts it: their
            # x-axis, learning_starts, UTD and schedules run on T + 1 counted steps per T-step episode. SB3's adapter
            # resets inside the last step, so that step is counted here.
            ended = int(np.count_nonzero(dones))
            self.num_timesteps += ended
            if self.num_timesteps > self.learning_starts:
                self._pending_reset_steps += ended
        record_episode_metrics(self._running_metrics, self.episode_metrics, infos, dones)
        assert self._rollout_state is not None, "_sample_action sets the acting state before every step"
        self._rollout_state.start_episodes(dones)
        self._last_obs = new_obs

    def dump_logs(self) -> None:
        self.logger.record("train/utd", self.current_utd())
        super().dump_logs()

    # -------------------------------------------------------------------------------------------------- training
    def _critic_values(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        next_states: torch.Tensor,
        next_actions: torch.Tensor,
        batch: EpisodeBatch,
        valid: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``Q_j(h_t, a_t)`` with gradient and ``Q_j(h_{t+1}, a')`` without, both ``(n_critics, N)``, for the ``N``
        steps that exist (``valid``, the flattened ``batch.mask``)."""
        raise NotImplementedError(f"{type(self).__name__} must define how its critics value states (see AppleCrossQ).")

    def _after_update(self) -> None:
        """Hook at the end of each update, after its actor steps (SAC: Polyak-update the target networks)."""

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """Run the updates due for ``gradient_steps`` new env transitions at the current UTD ratio."""
        if self.replay_buffer.num_episodes == 0:
            return  # episodes longer than learning_starts: nothing to sample before the first one ends
        new_steps, self._pending_reset_steps = gradient_steps + self._pending_reset_steps, 0
        num_updates = self.update_accumulator.updates_for(new_steps, self.current_utd())
        if num_updates == 0:
            return
        self.policy.set_training_mode(True)
        self._set_learning_rates()
        start = time.perf_counter()
        for _ in range(num_updates):
            self._update(self.replay_buffer.sample(batch_size))
        self._log_train_stats(num_updates, time.perf_counter() - start)

    def _update(self, batch: EpisodeBatch) -> None:
        """One critic update (steps 1-3), every ``policy_delay``-th a round of actor steps (step 4), then the hook
        that ends an update (step 5)."""
        alpha = self.log_ent_coef.exp().detach()
        if self.trains_critic:
            self._critic_step(batch, alpha)
        self.n_critic_updates += 1
        if self.n_critic_updates % self.policy_delay == 0:
            self._actor_steps(batch, alpha)
        self._after_update()

    def _critic_step(self, batch: EpisodeBatch, alpha: torch.Tensor) -> None:
        """One critic update on ``batch`` (steps 1-3 of the update)."""
        policy, mask = self.policy, batch.mask.float()

        # 1. One backbone pass over o_0..o_L: h[:, t] depends on o_0..o_t, so h[:, :-1] are the states h_t at which
        #    a_t was taken and h[:, 1:] the next states h_{t+1}.
        states_all = policy.backbone(batch.observations)
        states, next_states = states_all[:, :-1], states_all[:, 1:]

        with torch.no_grad():
            # 2. Recompute the reward with the current prediction head: the prediction from h_t (o_0..o_t) is scored
            #    against targets[:, t], the label of step t, by the env's own loss, weighted by w_t (weights[:, t]).
            # (PURE-RL scores the prediction stored in the action, so the reward is the one the env gave.)
            # target_pass="eval" takes these predictions and the next actions from a pass without dropout.
            # Detached, so that its views carry no autograd history either: a no-grad view of a tensor that requires
            # grad has no grad_fn, which torch's module tracker (FlopCounterMode, profilers) rejects.
            target_states = (
                policy.evaluation_states(batch.observations) if self.preset.target_pass == "eval" else states_all.detach()
            )
            rewards = self.loss_augmented_rewards(self._predictions(target_states[:, :-1], batch.actions), batch)
            next_actions, next_log_prob = policy.sample_action(target_states[:, 1:])

        # 3. Critic target: r~_t + gamma (1 - done) (min_j Q_j(h_{t+1}, a') - alpha log pi(a'|h_{t+1})). Only the
        #    steps that exist reach the critics, so padding never enters their normalization statistics.
        valid = batch.mask.reshape(-1)
        q_now, q_next = self._critic_values(
            flat(states)[valid], flat(batch.actions)[valid], flat(next_states)[valid], flat(next_actions)[valid],
            batch, valid,
        )
        not_done = 1.0 - batch.terminated.reshape(-1)[valid].float()
        next_value = q_next.min(dim=0).values - alpha * next_log_prob.reshape(-1)[valid]
        target_q = (rewards.reshape(-1)[valid] + self.gamma * not_done * next_value).detach()
        critic_loss = cast(torch.Tensor, sum(((q - target_q) ** 2).mean() for q in q_now))  # sum of tensors: a tensor
        self._record("critic_loss", critic_loss)
        self._record("q_value", q_now.mean())
        self._record("reward_recomputed", masked_mean(rewards, mask))
        self._step(policy.critic_optimizer, critic_loss)

    def _actor_steps(self, batch: EpisodeBatch, alpha: torch.Tensor) -> None:
        """``actor_steps_per_round`` actor steps on ``batch`` (step 4 of the update)."""
        policy, mask = self.policy, batch.mask.float()

        # 4. The actor loss alpha log pi - min_j Q_j(sg(h), a) plus the supervised prediction loss, then the entropy
        #    temperature.
        # The states h_0..h_{L-1} at which actions were taken: causal, so o_L is not needed (the critic step's pass
        # is not reused: the backbone moved with the step before).
        acted_on = {key: value[:, :-1] for key, value in batch.observations.items()}
        for _ in range(self.preset.actor_steps_per_round):
            states = policy.backbone(acted_on)
            if self.pure_rl:  # the label reaches PURE-RL through the reward only
                prediction_loss = torch.zeros((), device=self.device)
            else:
                prediction_loss = self.prediction_loss(policy.prediction_head(states), batch)
                self._record("prediction_loss", prediction_loss)
            if not self.trains_actor:  # fixed control: only the predictor (and the backbone) learn here
                self._step(policy.actor_optimizer, prediction_loss)
                continue
            actions, log_prob = policy.sample_action(states)
            with policy.frozen_critics():
                q_actor = policy.q_values(flat(states.detach()), flat(actions)).min(dim=0).values.reshape(mask.shape)
            actor_loss = masked_mean(alpha * log_prob - q_actor, mask)
            self._record("actor_loss", actor_loss)
            self._step(policy.actor_optimizer, actor_loss + prediction_loss)

            # The authors' loss is linear in alpha, so its gradient in log alpha shrinks with alpha: a small
            # temperature moves more slowly than under SB3's loss, which is linear in log alpha.
            entropy = masked_mean(-log_prob.detach(), mask)  # a one-sample estimate, as the authors log it
            entropy_gap = entropy - self.target_entropy
            temperature = self.log_ent_coef.exp() if self.preset.temperature_loss == "alpha" else self.log_ent_coef
            entropy_coef_loss = (temperature * entropy_gap).squeeze()
            self._step(self.ent_coef_optimizer, entropy_coef_loss)
            alpha = self.log_ent_coef.exp().detach()
            self._record("ent_coef_loss", entropy_coef_loss)
            self._record("entropy", entropy)

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        """Backpropagate ``loss`` and step ``optimizer``, clipping its gradients' global norm (``max_grad_norm``,
        per optimizer, as optax's ``clip_by_global_norm`` in the authors' code)."""
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if math.isfinite(self.preset.max_grad_norm):
            parameters = [p for group in optimizer.param_groups for p in group["params"]]
            torch.nn.utils.clip_grad_norm_(parameters, self.preset.max_grad_norm)
        optimizer.step()

    def _record(self, name: str, value: torch.Tensor) -> None:
        # Kept on the device: one host sync per train() call, not one per update. On the CPU a check costs nothing,
        # so a non-finite loss stops training before its gradient reaches the networks.
        if self.device.type == "cpu":
            self._checked(name, value)
        self._train_stats.setdefault(name, []).append(value.detach())

    def _training_position(self) -> str:
        return f" (critic update {self.n_critic_updates})"

    def _log_train_stats(self, num_updates: int, seconds: float) -> None:
        stats = {name: torch.stack(values).mean().item() for name, values in self._train_stats.items()}
        self._train_stats = {}
        for name, value in stats.items():
            self._checked(name, value)
            self.logger.record(f"train/{name}", value)
        self._n_updates += num_updates
        self.update_seconds += seconds
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", float(self.log_ent_coef.exp().item()))
        self.logger.record("train/utd", self.current_utd())
        self.logger.record("time/updates_per_s", num_updates / max(seconds, 1e-9))

    # -------------------------------------------------------------------------------------------- saving/loading
    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "actor", "critic", "_rollout_state", "_train_stats"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.actor_optimizer", "policy.critic_optimizer", "ent_coef_optimizer"], ["log_ent_coef"]

    def save_replay_buffer(self, path: str | os.PathLike) -> Path:  # type: ignore[override]  # a path: written atomically
        """Write the replay buffer as a checksummed ``.npz`` of its filled part, atomically (no pickle); see
        :meth:`EpisodeReplayBuffer.save`. Returns the path written."""
        return self.replay_buffer.save(path)

    def load_replay_buffer(  # type: ignore[override]  # a path, and trusted for the pickled format
        self, path: str | os.PathLike, truncate_last_traj: bool = True, trusted: bool = False
    ) -> None:
        """Load a buffer written by :meth:`save_replay_buffer` (``.npz``, read without pickle and checked against its
        checksums). A pickled buffer (SB3's format, and ours before 2026-12-16) can run code when loaded: it loads only
        with ``trusted=True``, for files you wrote yourself."""
        path = Path(path)
        if path.suffix != ".npz" and not path.exists() and path.with_name(path.name + ".npz").exists():
            path = path.with_name(path.name + ".npz")
        if path.suffix == ".npz":
            buffer = EpisodeReplayBuffer.load(path, self.device)
        elif trusted:
            buffer = load_from_pkl(path, self.verbose)
            if not isinstance(buffer, EpisodeReplayBuffer):
                raise TypeError(f"{path} does not hold an EpisodeReplayBuffer.")
            buffer.device = self.device
        else:
            raise ValueError(
                f"{path} is not a .npz buffer; a pickled buffer can run code when it is loaded. Pass trusted=True only "
                "for a file you wrote yourself, or write it again with save_replay_buffer."
            )
        buffer.check_fits(path, self.observation_space, self.n_envs, self.max_episode_steps)
        self.replay_buffer = buffer


