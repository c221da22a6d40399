"""AppleSAC: SAC with the APPLE backbone, reward recomputation and the supervised prediction loss."""

from __future__ import annotations

from typing import Any

import torch
from stable_baselines3 import SAC
from stable_baselines3.common.utils import polyak_update

from sb3_apple.common.algorithm import AppleAlgorithm
from sb3_apple.common.buffers import EpisodeBatch
from sb3_apple.common.constructor import APPLE_PARAMETERS_DOC
from sb3_apple.sac.policies import AppleSACPolicy


class AppleSAC(AppleAlgorithm, SAC):
    __doc__ = (
        """APPLE-SAC (paper, Section "Deriving APPLE-SAC and APPLE-CrossQ"; the Figure results labelled SAC).

    The critic targets come from Polyak-averaged copies (``tau``) of the backbone and the Q-networks.
    """
        + APPLE_PARAMETERS_DOC
    )

    algorithm_name = "sac"
    use_target_networks = True

    def __init__(
        self,
        env: Any,
        n_envs: int | None = None,
        env_kwargs: dict[str, Any] | None = None,
        schedule_horizon: int | None = None,
        temporal_model: str = "transformer",
        buffer_size: int | None = None,
        transformer_kwargs: dict[str, Any] | None = None,
        vit_kwargs: dict[str, Any] | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: torch.device | str = "auto",
        _init_setup_model: bool = True,
        policy: Any = None,  # given by SB3's load(); the policy class is fixed
        **preset_overrides: Any,
    ):
        vec_env, preset = self._resolve(env, n_envs, env_kwargs, preset_overrides)
        self._init_apple_state(preset, temporal_model, schedule_horizon, transformer_kwargs, vit_kwargs)
        self.buffer_size_override = buffer_size
        super().__init__(
            policy=AppleSACPolicy,
            env=vec_env,
            learning_rate=preset.actor_learning_rate,
            buffer_size=buffer_size or 1,
            learning_starts=preset.learning_starts,
            batch_size=preset.batch_size,
            tau=preset.tau,
            gamma=preset.gamma,
            train_freq=1,
            gradient_steps=-1,  # train() receives the new env transitions and applies the UTD schedule
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        online = [*self.policy.backbone.parameters(), *self.policy.critics.parameters()]
        target = [*self.policy.backbone_target.parameters(), *self.policy.critics_target.parameters()]
        self._online_parameters, self._target_parameters = online, target
        # Normalization statistics are copied, not averaged, as in SB3's SAC.
        self._online_buffers = [*self.policy.critics.buffers()]
        self._target_buffers = [*self.policy.critics_target.buffers()]

    def _critic_values(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        next_states: torch.Tensor,
        next_actions: torch.Tensor,
        batch: EpisodeBatch,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        q_now = self.policy.q_values(states, actions)
        with torch.no_grad():
            target_states = self.policy.backbone_target(batch.observations)[:, 1:]
            q_next = self.policy.q_values(target_states.reshape(-1, target_states.shape[-1]), next_actions, target=True)
        return q_now, q_next

    def _after_critic_step(self) -> None:
        polyak_update(self._online_parameters, self._target_parameters, self.tau)
        torch._foreach_copy_(self._target_buffers, self._online_buffers)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "_online_parameters",
            "_target_parameters",
            "_online_buffers",
            "_target_buffers",
        ]
