"""AppleCrossQ: CrossQ with the APPLE backbone, reward recomputation and the supervised prediction loss."""

from __future__ import annotations

from typing import Any

import torch
from sb3_contrib import CrossQ

from sb3_apple.common.buffers import EpisodeBatch
from sb3_apple.common.off_policy import EpisodicOffPolicyAlgorithm
from sb3_apple.common.presets import ApplePreset
from sb3_apple.crossq.policies import AppleCrossQPolicy


class AppleCrossQ(EpisodicOffPolicyAlgorithm, CrossQ):  # type: ignore[misc]  # the mixin narrows the policy and replaces train()
    """APPLE-CrossQ (paper, Section "Deriving APPLE-SAC and APPLE-CrossQ"; the Figure results labelled CrossQ).

    No target networks: the current and the next state-action pairs go through the BatchNorm critics in one joint
    pass, so that both are normalized with the same batch statistics.
    """

    algorithm_name = "crossq"
    apple_policy_class = AppleCrossQPolicy

    def _base_algorithm_kwargs(self, preset: ApplePreset) -> dict[str, Any]:
        return {"policy_delay": preset.policy_delay}

    def _critic_values(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        next_states: torch.Tensor,
        next_actions: torch.Tensor,
        batch: EpisodeBatch,
        valid: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        # One joint pass over [current; next]: the BatchNorm layers see both halves in the same batch statistics.
        # Only the next half's values are cut from the graph (they are the target); its states are not, so the loss
        # differentiates the statistics through both halves, as the authors' `combined_q_evaluation` does
        # (docs/fidelity.md row 23).
        joint = self.policy.q_values(torch.cat([states, next_states]), torch.cat([actions, next_actions]))
        num_now = len(states)
        return joint[:, :num_now], joint[:, num_now:].detach()
