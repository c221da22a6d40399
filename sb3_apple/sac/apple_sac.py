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

    def _after_critic_step(self) -> None:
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
