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
        (benchmarks/RESULTS.md). ``None`` leaves torch's setting alone. Ignored on other devices.
    :param preset_overrides: Any field of :class:`sb3_apple.common.presets.ApplePreset` (``batch_size``,
        ``actor_learning_rate``, ``initial_utd``, ``learning_starts``, ...); the rest comes from the paper's preset
        for this algorithm and the env's observations. An unknown keyword raises ``TypeError`` naming the fields.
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
