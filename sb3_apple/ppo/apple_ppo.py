"""APPLE-PPO: the APPLE objective (loss-augmented reward plus supervised prediction loss) trained on-policy with PPO."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.utils import FloatSchedule

from sb3_apple.common.on_policy import EpisodicOnPolicyAlgorithm, discounted_advantages
from sb3_apple.common.presets import DEFAULT_N_ENVS
from sb3_apple.common.utils import masked_mean, masked_statistics
from sb3_apple.ppo.policies import ApplePPOPolicy


class ApplePPO(EpisodicOnPolicyAlgorithm, PPO):
    """APPLE-PPO (the paper's ``ppo`` and ``ppo_lstm``, appendix "Evaluating PPO and HAM on CircleSquare"), a subclass
    of SB3's ``PPO`` on whole episodes.

    Each rollout collects whole episodes (at least ``n_steps`` steps per env). The backbone runs over each episode
    once per minibatch; the advantage uses the loss-augmented reward ``r_t - w_t loss(prediction(h_t), label_t)``
    (GAE), and the objective adds ``prediction_coef`` times the supervised prediction loss to PPO's clipped policy
    loss, value loss and entropy bonus.

    The paper tunes PPO with HEBO but does not list the values; the defaults are those of the authors' released
    ``experiments/dense/ppo/ppo.yaml`` (AdamW, weight decay 1e-4): learning rate 2.97e-5, 2048 steps per env and
    rollout, minibatches of 64 episodes, and 75 epochs, which makes the ~600 minibatch updates per rollout that their
    update-to-data ratio of 0.0735 gives (they sample the minibatches with replacement; we pass over the rollout);
    gamma 0.99, GAE lambda 0.95, clip 0.2 for the policy and the value, coefficients 0.244 (policy), 0.102
    (entropy), 3.65 (value) and 29.3 (prediction), gradient norm 6918. The value loss is CleanRL's, as theirs:
    ``0.5 * max((V - R)^2, (V_clipped - R)^2)``. The backbone runs without dropout (see :class:`ApplePPOPolicy`).

    :param env: An env id, a gymnasium (vector) env, or an SB3 VecEnv on the active-perception protocol.
    :param n_envs: Sub-envs when ``env`` is an id or a single env.
    :param env_kwargs: Arguments of ``gym.make_vec`` when ``env`` is an id.
    :param schedule_horizon: Env steps over which the schedules (learning rate, clip range) run; default: the
        ``total_timesteps`` of ``learn``.
    :param backbone: ``"transformer"`` (APPLE's) or ``"lstm"`` (``ppo_lstm``).
    :param learning_rate: AdamW's learning rate (or an SB3 schedule).
    :param n_steps: Steps per env in each rollout (rounded up to whole episodes).
    :param batch_size: Episodes per minibatch.
    :param n_epochs: Passes over each rollout.
    :param gamma: Discount factor.
    :param gae_lambda: GAE's lambda.
    :param clip_range: PPO's clip range (or a schedule).
    :param clip_range_vf: Clip range of the value (None: no clipping).
    :param normalize_advantage: Normalize the advantages over each minibatch's steps.
    :param ent_coef: Weight of the entropy bonus (estimated as ``-log pi``, the policy being tanh-squashed).
    :param vf_coef: Weight of the value loss.
    :param policy_coef: Weight of the clipped policy loss (the authors' ``pg_coef``).
    :param prediction_coef: Weight of the supervised prediction loss.
    :param max_grad_norm: Gradient-norm clipping.
    :param target_kl: Stop an iteration's epochs early when the KL estimate exceeds it (None: never).
    :param policy_kwargs: Arguments of :class:`ApplePPOPolicy` (``backbone_kwargs``, ``optimizer_kwargs``).
    :param tensorboard_log: TensorBoard folder.
    :param verbose: SB3's verbosity.
    :param seed: Random seed.
    :param device: Torch device.
    """

    apple_policy_class = ApplePPOPolicy

    def __init__(
        self,
        env: Any,
        n_envs: int | None = None,
        env_kwargs: dict[str, Any] | None = None,
        schedule_horizon: int | None = None,
        backbone: str = "transformer",
        learning_rate: float | Any = 2.9695768970045628e-05,
        n_steps: int = 2048,
        batch_size: int = 64,
        n_epochs: int = 75,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_range: float | Any = 0.2,
        clip_range_vf: float | None = 0.2,
        normalize_advantage: bool = True,
        ent_coef: float = 0.10183484890107296,
        vf_coef: float = 3.6505666899961824,
        policy_coef: float = 0.24366512530575432,
        prediction_coef: float = 29.292783067889683,
        max_grad_norm: float = 6918.258967999205,
        target_kl: float | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: torch.device | str = "auto",
        _init_setup_model: bool = True,
        policy: Any = None,  # given by SB3's load(); the policy class is fixed
    ):
        self.prediction_coef = prediction_coef
        self.policy_coef = policy_coef
        self.schedule_horizon = schedule_horizon
        policy_kwargs = dict(policy_kwargs or {})
        policy_kwargs.setdefault("backbone_kwargs", {"temporal_model": backbone})
        policy_kwargs.setdefault("optimizer_kwargs", {"weight_decay": 1e-4})
        super().__init__(
            policy=self.apple_policy_class,  # type: ignore[arg-type]  # episodes, not SB3's ActorCriticPolicy
            env=self._adapt_env(env, n_envs or DEFAULT_N_ENVS, env_kwargs),  # type: ignore[arg-type]  # None: load()
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            clip_range_vf=clip_range_vf,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            target_kl=target_kl,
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
        EpisodicOnPolicyAlgorithm._setup_model(self)
        # As SB3's PPO: constants become schedules.
        self.clip_range = self.clip_range if callable(self.clip_range) else FloatSchedule(self.clip_range)
        if self.clip_range_vf is not None and not callable(self.clip_range_vf):
            self.clip_range_vf = FloatSchedule(self.clip_range_vf)

    def train(self) -> None:
        policy, batch = self.policy, self.rollout_episodes()
        mask = batch.mask.float()
        self.policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]  # a schedule here

        # 1. The rollout under the policy that collected it (unchanged since, and without dropout): h for o_0..o_L,
        #    the values V(h_t), the log-probabilities of the actions a_t, and the loss-augmented rewards, which score
        #    the prediction made from h_t (o_0..o_t) against targets[:, t], the label of step t.
        with torch.no_grad():
            states = policy.backbone(batch.observations)
            old_values = policy.values(states)  # (B, L + 1): V(o_0..o_L), the last bootstraps time limits
            old_log_prob = policy.log_prob(states[:, :-1], batch.actions)
            rewards = self.loss_augmented_rewards(policy.prediction_head(states[:, :-1]), batch)
            advantages, returns = discounted_advantages(
                rewards, old_values, batch.terminated, mask, self.gamma, self.gae_lambda
            )
        old_values = old_values[:, :-1]

        stats: dict[str, list[float]] = {}
        num_episodes = len(batch.mask)
        continue_training = True
        for _ in range(self.n_epochs):
            for episodes in torch.randperm(num_episodes, device=self.device).split(self.batch_size):
                m = mask[episodes]
                states = policy.backbone({key: value[episodes] for key, value in batch.observations.items()})[:, :-1]

                # 2. PPO's clipped policy loss on the (normalized) advantages.
                advantage = advantages[episodes]
                if self.normalize_advantage and m.sum() > 1:
                    mean, std = masked_statistics(advantage, m)
                    advantage = (advantage - mean) / (std + 1e-8)
                log_prob = policy.log_prob(states, batch.actions[episodes])
                ratio = torch.exp(log_prob - old_log_prob[episodes])
                policy_loss = -masked_mean(
                    torch.min(advantage * ratio, advantage * torch.clamp(ratio, 1 - clip_range, 1 + clip_range)), m
                )

                # 3. The value loss against the GAE returns, with CleanRL's (and the authors') clipping: the larger of
                #    the errors of the new value and of the new value clipped around the old one.
                values = policy.values(states)
                squared_error = (returns[episodes] - values) ** 2
                if self.clip_range_vf is not None:
                    clip_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]
                    clipped = old_values[episodes] + torch.clamp(values - old_values[episodes], -clip_vf, clip_vf)
                    squared_error = torch.maximum(squared_error, (returns[episodes] - clipped) ** 2)
                value_loss = 0.5 * masked_mean(squared_error, m)

                # 4. The entropy bonus (-log pi estimates the entropy of the squashed Gaussian) and APPLE's
                #    supervised prediction loss, weighted by w_t.
                entropy_loss = masked_mean(log_prob, m)
                episode_batch = batch._replace(targets=batch.targets[episodes], weights=batch.weights[episodes],
                                               mask=batch.mask[episodes])
                prediction_loss = self.prediction_loss(policy.prediction_head(states), episode_batch)

                loss = (self.policy_coef * policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                        + self.prediction_coef * prediction_loss)
                with torch.no_grad():
                    log_ratio = log_prob - old_log_prob[episodes]
                    approx_kl = masked_mean((torch.exp(log_ratio) - 1) - log_ratio, m)
                    clip_fraction = masked_mean((torch.abs(ratio - 1) > clip_range).float(), m)
                for name, value in (("policy_gradient_loss", policy_loss), ("value_loss", value_loss),
                                    ("entropy_loss", entropy_loss), ("prediction_loss", prediction_loss),
                                    ("approx_kl", approx_kl), ("clip_fraction", clip_fraction), ("loss", loss)):
                    stats.setdefault(name, []).append(self._checked(name, value))
                if self.target_kl is not None and approx_kl > 1.5 * self.target_kl:
                    continue_training = False
                    break
                policy.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy.parameters(), self.max_grad_norm)
                policy.optimizer.step()
                self._n_updates += 1
            if not continue_training:
                break

        for name, entries in stats.items():
            self.logger.record(f"train/{name}", float(np.mean(entries)))
        self.logger.record("train/reward_recomputed", float(masked_mean(rewards, mask)))
        _, return_std = masked_statistics(returns, mask)
        _, residual_std = masked_statistics(returns - old_values, mask)
        self.logger.record("train/explained_variance", float(1 - residual_std**2 / return_std.clamp_min(1e-8) ** 2))
        self.logger.record("train/clip_range", clip_range)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
