"""AppleSAC: SAC with the APPLE backbone, reward recomputation and the supervised prediction loss."""

from __future__ import annotations

from typing import Any

import torch
from stable_baselines3 import SAC
from stable_baselines3.common.utils import polyak_update

from sb3_apple.common.buffers import EpisodeBatch
from sb3_apple.common.off_policy import EpisodicOffPolicyAlgorithm
from sb3_apple.common.presets import ApplePreset
from sb3_apple.sac.policies import AppleSACPolicy


class AppleSAC(EpisodicOffPolicyAlgorithm, SAC):  # type: ignore[misc]  # the mixin narrows the policy and replaces train()
    """APPLE-SAC (paper, Section "Deriving APPLE-SAC and APPLE-CrossQ"; the Figure results labelled SAC).

    The critic targets come from Polyak-averaged copies (``tau``) of the backbone and the Q-networks.
    """

    algorithm_name = "sac"
    apple_policy_class = AppleSACPolicy

    def _base_algorithm_kwargs(self, preset: ApplePreset) -> dict[str, Any]:
        return {"tau": preset.tau}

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
        valid: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        q_now = self.policy.q_values(states, actions)
        with torch.no_grad():
            target_states = self.policy.backbone_target(batch.observations)[:, 1:]
            target_states = target_states.reshape(-1, target_states.shape[-1])[valid]
            q_next = self.policy.q_values(target_states, next_actions, target=True)
        return q_now, q_next

    def _after_update(self) -> None:
        # After the actor steps, as in the authors' code: the target backbone takes in their change at once.
        polyak_update(self._online_parameters, self._target_parameters, self.tau)
        for target, online in zip(self._target_buffers, self._online_buffers, strict=False):
            target.copy_(online)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "_online_parameters",
            "_target_parameters",
            "_online_buffers",
            "_target_buffers",
        ]
