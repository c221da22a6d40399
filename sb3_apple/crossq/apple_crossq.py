"""AppleCrossQ: CrossQ with the APPLE backbone, reward recomputation and the supervised prediction loss."""

from __future__ import annotations

from typing import Any

import torch
from sb3_contrib import CrossQ

from sb3_apple.common.algorithm import AppleAlgorithm
from sb3_apple.common.buffers import EpisodeBatch
from sb3_apple.common.constructor import APPLE_PARAMETERS_DOC
from sb3_apple.crossq.policies import AppleCrossQPolicy


class AppleCrossQ(AppleAlgorithm, CrossQ):
    __doc__ = (
        """APPLE-CrossQ (paper, Section "Deriving APPLE-SAC and APPLE-CrossQ"; the Figure results labelled CrossQ).

    No target networks: the current and the next state-action pairs go through the BatchRenorm critics in one joint
    pass, so that both are normalized with the same batch statistics.
    """
        + APPLE_PARAMETERS_DOC
    )

    algorithm_name = "crossq"
    use_target_networks = False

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
            policy=AppleCrossQPolicy,
            env=vec_env,
            learning_rate=preset.actor_learning_rate,
            buffer_size=buffer_size or 1,
            learning_starts=preset.learning_starts,
            batch_size=preset.batch_size,
            gamma=preset.gamma,
            train_freq=1,
            gradient_steps=-1,  # train() receives the new env transitions and applies the UTD schedule
            policy_delay=preset.policy_delay,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()

    def _critic_values(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        next_states: torch.Tensor,
        next_actions: torch.Tensor,
        batch: EpisodeBatch,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        # One joint pass over [current; next]: the BatchRenorm layers see both halves in the same batch statistics.
        joint = self.policy.q_values(torch.cat([states, next_states.detach()]), torch.cat([actions, next_actions]))
        num_now = len(states)
        return joint[:, :num_now], joint[:, num_now:].detach()
