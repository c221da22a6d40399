"""The APPLE policy: one backbone shared by the action policy, the prediction head and the Q-networks."""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_apple.common.torch_layers import WEIGHT_INITS, Backbone, QNetwork, flax_initialize

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
LOG_STD_BOUNDS = ("tanh", "clamp")


def bound_log_std(raw: torch.Tensor, bound: str) -> torch.Tensor:
    """The actor's raw log-std output -> a log-std in ``[LOG_STD_MIN, LOG_STD_MAX]``.

    ``"tanh"`` (the authors' code): ``min + (max - min) / 2 * (tanh(2 raw / (max - min)) + 1)``, smooth, with slope 1
    at 0, so an untrained actor (raw ~ 0) starts at log-std -1.5 (sigma 0.22). ``"clamp"``: a hard clamp, as SB3 and
    CleanRL do, so the actor starts at sigma ~ 1.
    """
    if bound == "tanh":
        span = LOG_STD_MAX - LOG_STD_MIN
        return LOG_STD_MIN + 0.5 * span * (torch.tanh(raw * (2.0 / span)) + 1.0)
    if bound == "clamp":
        return raw.clamp(LOG_STD_MIN, LOG_STD_MAX)
    raise ValueError(f"log_std_bound must be one of {LOG_STD_BOUNDS}, got {bound!r}.")


def _adamw(parameters: list[nn.Parameter], learning_rate: float, weight_decay: float) -> torch.optim.AdamW:
    # The fused kernel where torch has one for the device, else the multi-tensor (foreach) path.
    try:
        return torch.optim.AdamW(parameters, lr=learning_rate, weight_decay=weight_decay, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.AdamW(parameters, lr=learning_rate, weight_decay=weight_decay, foreach=True)


class ApplePolicy(BasePolicy):
    """Backbone ``o_0..o_t -> h_t``; heads: a tanh-Gaussian actor, a linear prediction head and twin Q-networks.

    The actor optimizer trains the backbone, the actor head and the prediction head (the actor loss plus the
    prediction loss); the critic optimizer trains the backbone and the Q-networks.

    :param observation_space: Single Dict observation space.
    :param action_space: Inner action space (a Box).
    :param lr_schedule: SB3's schedule (unused: the algorithm sets both learning rates itself).
    :param prediction_dim: Number of prediction outputs (0 for tasks without a prediction).
    :param temporal_model: ``"transformer"`` or ``"lstm"``.
    :param transformer_kwargs: Arguments of the causal transformer.
    :param vit_kwargs: Arguments of the ViT encoder.
    :param critic_hidden_dim: Width of the Q-networks.
    :param critic_norm: Norm of the critics' hidden layers (see :class:`QNetwork`).
    :param critic_input_norm: Norm of the critics' inputs (``None``: ``critic_norm``).
    :param critic_skip_connection: The critics' residual connection.
    :param critic_hidden_norm_statistics: What the critics' hidden batch norms normalize by outside training (the
        actor loss): ``"batch"`` (the authors' code) or ``"running"`` (see :class:`QNetwork`).
    :param lstm_kwargs: Arguments of the LSTM (``temporal_model="lstm"``).
    :param embedding_dims: Widths of a ReLU MLP between the per-step encoder and the temporal model.
    :param n_critics: Number of Q-networks.
    :param use_target_networks: Keep Polyak-averaged copies of the backbone and the Q-networks (SAC).
    :param actor_learning_rate: Base learning rate of the actor/prediction optimizer.
    :param critic_learning_rate: Base learning rate of the critic optimizer.
    :param weight_decay: AdamW weight decay of both optimizers.
    :param log_std_bound: How the actor's log-std is kept in [-5, 2]: ``"tanh"`` (smoothly, the authors' code) or
        ``"clamp"`` (SB3's hard clamp); see :func:`bound_log_std`.
    :param weight_init: ``"flax"`` (the authors' code: LeCun-normal weights, zero biases, their ViT's patch, CLS and
        position initialisations; see :func:`~sb3_apple.common.torch_layers.flax_initialize`) or ``"torch"`` (torch's
        defaults).
    """

    observation_space: gym.spaces.Dict
    action_space: gym.spaces.Box


    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        action_space: gym.spaces.Box,
        lr_schedule: Schedule,
        prediction_dim: int,
        temporal_model: str = "transformer",
        transformer_kwargs: dict[str, Any] | None = None,
        vit_kwargs: dict[str, Any] | None = None,
        critic_hidden_dim: int = 256,
        critic_norm: str = "batch_renorm",
        critic_input_norm: str | None = None,
        critic_skip_connection: bool = True,
        critic_hidden_norm_statistics: str = "batch",
        lstm_kwargs: dict[str, Any] | None = None,
        embedding_dims: tuple[int, ...] = (),
        n_critics: int = 2,
        use_target_networks: bool = False,
        actor_learning_rate: float = 3e-4,
        critic_learning_rate: float = 3e-4,
        weight_decay: float = 1e-4,
        log_std_bound: str = "tanh",
        weight_init: str = "flax",
    ):
        super().__init__(observation_space, action_space, squash_output=True)
        if log_std_bound not in LOG_STD_BOUNDS:
            raise ValueError(f"log_std_bound must be one of {LOG_STD_BOUNDS}, got {log_std_bound!r}.")
        if weight_init not in WEIGHT_INITS:
            raise ValueError(f"weight_init must be one of {WEIGHT_INITS}, got {weight_init!r}.")
        self.log_std_bound = log_std_bound
        self.weight_init = weight_init
        self.prediction_dim = prediction_dim
        self.temporal_model = temporal_model
        self.transformer_kwargs = transformer_kwargs
        self.vit_kwargs = vit_kwargs
        self.critic_hidden_dim = critic_hidden_dim
        self.critic_norm = critic_norm
        self.critic_input_norm = critic_input_norm
        self.critic_skip_connection = critic_skip_connection
        self.critic_hidden_norm_statistics = critic_hidden_norm_statistics
        self.lstm_kwargs = lstm_kwargs
        self.embedding_dims = tuple(embedding_dims)
        self.n_critics = n_critics
        self.use_target_networks = use_target_networks
        self.actor_learning_rate = actor_learning_rate
        self.critic_learning_rate = critic_learning_rate
        self.weight_decay = weight_decay
        action_dim = int(np.prod(action_space.shape))

        self.backbone = Backbone(
            observation_space,
            temporal_model,
            transformer_kwargs=transformer_kwargs,
            lstm_kwargs=lstm_kwargs,
            vit_kwargs=vit_kwargs,
            embedding_dims=self.embedding_dims,
        )
        state_dim = self.backbone.output_dim
        self.actor_head = nn.Linear(state_dim, 2 * action_dim)
        self.prediction_head = nn.Linear(state_dim, prediction_dim)
        self.critics = nn.ModuleList(
            QNetwork(
                state_dim,
                action_dim,
                critic_hidden_dim,
                critic_norm,
                input_norm=critic_input_norm,
                skip_connection=critic_skip_connection,
                hidden_norm_statistics=critic_hidden_norm_statistics,
            )
            for _ in range(n_critics)
        )
        self.action_dist = SquashedDiagGaussianDistribution(action_dim)
        if weight_init == "flax":
            for module in (self.backbone, self.actor_head, self.prediction_head, self.critics):
                flax_initialize(module)
        if use_target_networks:
            self.backbone_target = copy.deepcopy(self.backbone).requires_grad_(False)
            self.critics_target = copy.deepcopy(self.critics).requires_grad_(False)
        self.actor_optimizer = _adamw(
            [*self.backbone.parameters(), *self.actor_head.parameters(), *self.prediction_head.parameters()],
            actor_learning_rate,
            weight_decay,
        )
        self.critic_optimizer = _adamw(
            [*self.backbone.parameters(), *self.critics.parameters()], critic_learning_rate, weight_decay
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            prediction_dim=self.prediction_dim,
            temporal_model=self.temporal_model,
            transformer_kwargs=self.transformer_kwargs,
            vit_kwargs=self.vit_kwargs,
            critic_hidden_dim=self.critic_hidden_dim,
            critic_norm=self.critic_norm,
            critic_input_norm=self.critic_input_norm,
            critic_skip_connection=self.critic_skip_connection,
            critic_hidden_norm_statistics=self.critic_hidden_norm_statistics,
            lstm_kwargs=self.lstm_kwargs,
            embedding_dims=self.embedding_dims,
            n_critics=self.n_critics,
            use_target_networks=self.use_target_networks,
            actor_learning_rate=self.actor_learning_rate,
            critic_learning_rate=self.critic_learning_rate,
            weight_decay=self.weight_decay,
            log_std_bound=self.log_std_bound,
            weight_init=self.weight_init,
        )
        return data

    # --------------------------------------------------------------------------------------------------- heads
    def sample_action(self, states: torch.Tensor, deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Tanh-Gaussian actions in [-1, 1] and their log-probabilities for states ``(..., D)``."""
        mean, log_std = self.actor_head(states).chunk(2, dim=-1)
        log_std = bound_log_std(log_std, self.log_std_bound)
        batch_shape = mean.shape[:-1]
        mean, log_std = mean.reshape(-1, mean.shape[-1]), log_std.reshape(-1, log_std.shape[-1])
        actions, log_prob = self.action_dist.log_prob_from_params(mean, log_std)
        if deterministic:
            actions = torch.tanh(mean)
        return actions.reshape(*batch_shape, -1), log_prob.reshape(batch_shape)

    def q_values(self, states: torch.Tensor, actions: torch.Tensor, target: bool = False) -> torch.Tensor:
        """``(n_critics, N)`` values of states ``(N, D)`` and actions ``(N, A)``."""
        critics = self.critics_target if target else self.critics
        return torch.stack([critic(states, actions) for critic in critics])

    def evaluation_states(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """The backbone's states from a pass in evaluation mode (no dropout, unless ``eval_attention_dropout``), without
        gradients."""
        training = self.backbone.training
        self.backbone.train(False)
        try:
            with torch.no_grad():
                return self.backbone(observations)
        finally:
            self.backbone.train(training)

    @contextlib.contextmanager
    def frozen_critics(self) -> Iterator[None]:
        """Critics in eval mode (input norms by their running statistics, hidden norms as
        ``critic_hidden_norm_statistics`` says) and without weight gradients, for the actor loss, which
        differentiates the Q-value through the action only."""
        self.critics.train(False)
        self.critics.requires_grad_(False)
        try:
            yield
        finally:
            self.critics.requires_grad_(True)
            self.critics.train(self.training)

    # ------------------------------------------------------------------------------------------- SB3 interface
    def forward(self, observations: dict[str, torch.Tensor], deterministic: bool = False) -> torch.Tensor:
        """Actions for the last step of observation sequences ``(B, T, ...)``."""
        return self.sample_action(self.backbone(observations)[:, -1], deterministic)[0]

    def _predict(  # type: ignore[override]  # Dict observations only
        self, observation: dict[str, torch.Tensor], deterministic: bool = False
    ) -> torch.Tensor:
        # A single observation is an episode of one step; the algorithms' predict() carries the history.
        sequences = {key: value[:, None] for key, value in observation.items()}
        return self.forward(sequences, deterministic)


class ActorValuePolicy(BasePolicy):
    """Backbone ``o_0..o_t -> h_t`` with a tanh-Gaussian actor, a value head (a baseline) and a linear prediction head,
    all trained by one optimizer.

    :param observation_space: The backbone's Dict observation space (with ``previous_action`` when the algorithm
        observes its actions).
    :param action_space: The policy's action space, a Box in [-1, 1].
    :param lr_schedule: SB3's learning-rate schedule (its value at the start sets the optimizer's rate).
    :param prediction_dim: Number of prediction outputs (0 without a prediction).
    :param backbone_kwargs: Arguments of :class:`~sb3_apple.common.torch_layers.Backbone`.
    :param optimizer_class: The optimizer.
    :param optimizer_kwargs: Its arguments besides the learning rate.
    """

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        action_space: gym.spaces.Box,
        lr_schedule: Schedule,
        prediction_dim: int,
        backbone_kwargs: dict[str, Any] | None = None,
        optimizer_class: type[torch.optim.Optimizer] = torch.optim.AdamW,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(observation_space, action_space, optimizer_class=optimizer_class,
                         optimizer_kwargs=optimizer_kwargs or {}, squash_output=True)
        self.prediction_dim = prediction_dim
        self.backbone_kwargs = backbone_kwargs or {}
        action_dim = int(np.prod(action_space.shape))
        self.backbone = Backbone(observation_space, **self.backbone_kwargs)
        state_dim = self.backbone.output_dim
        self.actor_head = nn.Linear(state_dim, 2 * action_dim)
        self.value_head = nn.Linear(state_dim, 1)
        self.prediction_head = nn.Linear(state_dim, prediction_dim)
        self.action_dist = SquashedDiagGaussianDistribution(action_dim)
        self.optimizer = optimizer_class(
            self.parameters(), lr=lr_schedule(1.0), **self.optimizer_kwargs  # type: ignore[call-arg]  # as every torch optimizer
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(prediction_dim=self.prediction_dim, backbone_kwargs=self.backbone_kwargs,
                    optimizer_class=self.optimizer_class, optimizer_kwargs=self.optimizer_kwargs)
        return data

    def _distribution(self, states: torch.Tensor) -> SquashedDiagGaussianDistribution:
        mean, log_std = self.actor_head(states.reshape(-1, states.shape[-1])).chunk(2, dim=-1)
        return self.action_dist.proba_distribution(mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX))

    def sample_action(self, states: torch.Tensor, deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions in [-1, 1] and their log-probabilities for states ``(..., D)``."""
        distribution = self._distribution(states)
        actions = distribution.mode() if deterministic else distribution.sample()
        log_prob = distribution.log_prob(actions)
        return actions.reshape(*states.shape[:-1], -1), log_prob.reshape(states.shape[:-1])

    def log_prob(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``log pi(a_t | h_t)`` of stored actions ``(..., A)`` at states ``(..., D)``."""
        distribution = self._distribution(states)
        return distribution.log_prob(actions.reshape(-1, actions.shape[-1])).reshape(states.shape[:-1])

    def values(self, states: torch.Tensor) -> torch.Tensor:
        return self.value_head(states)[..., 0]

    def forward(self, observations: dict[str, torch.Tensor], deterministic: bool = False) -> torch.Tensor:
        """Actions for the last step of observation sequences ``(B, T, ...)``."""
        return self.sample_action(self.backbone(observations)[:, -1], deterministic)[0]

    def _predict(  # type: ignore[override]  # Dict observations only
        self, observation: dict[str, torch.Tensor], deterministic: bool = False
    ) -> torch.Tensor:
        return self.forward({key: value[:, None] for key, value in observation.items()}, deterministic)
