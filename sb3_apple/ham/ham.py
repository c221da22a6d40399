"""HAM, the Haptic Attention Model (Fleer et al. 2020, after Mnih et al.'s RAM): REINFORCE with a learned baseline
for where to touch, and supervision for what was touched."""

from __future__ import annotations

from typing import Any

import torch
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from sb3_apple.common.on_policy import EpisodicOnPolicyAlgorithm, discounted_advantages
from sb3_apple.common.presets import DEFAULT_N_ENVS
from sb3_apple.common.schedules import ExponentialSchedule
from sb3_apple.common.utils import masked_mean
from sb3_apple.ham.policies import HAMPolicy

REWARDS = ("loss", "binary")


class HAM(EpisodicOnPolicyAlgorithm, OnPolicyAlgorithm):
    """HAM (the paper's ``ham``, its main prior-work baseline on MHSB, and on CircleSquare in the appendix "Evaluating
    PPO and HAM on CircleSquare").

    Each update uses ``batch_size`` whole episodes. The network (:class:`HAMPolicy`) sees each sensor reading with the
    location it was taken at (the previous action). The location policy is trained by REINFORCE on the discounted
    reward-to-go minus a learned baseline, the baseline by regression on the same returns (on a stop-gradient of the
    core's state, as RAM trains it), and the classifier by supervision:
    ``loss = beta * policy_loss + prediction_loss + value_coef * baseline_loss``.

    The reward is, by default, the negative prediction loss plus the env's base reward (the paper's choice:
    "using the negative prediction loss directly as a reward yields similar results", appendix "HAM as a General
    Active Perception Method"); ``reward="binary"`` gives HAM's original 1 for each step whose predicted class is
    right. Hyperparameters follow the authors' HAM configuration: SGD with momentum 0.9, learning rate 8e-4 decaying
    exponentially to 3.7358e-4, beta 0.4, baseline coefficient 1.0, gamma 0.99, and 4 episodes per update as the
    paper ran it with the loss reward (their ``ham_cl.yaml``; their binary-reward ``ham.yaml`` uses 64).

    :param env: An env id, a gymnasium (vector) env, or an SB3 VecEnv on the active-perception protocol.
    :param n_envs: Sub-envs when ``env`` is an id or a single env (must divide ``batch_size``).
    :param env_kwargs: Arguments of ``gym.make_vec`` when ``env`` is an id.
    :param schedule_horizon: Env steps over which the schedules (learning rate, clip range) run; default: the
        ``total_timesteps`` of ``learn``.
    :param batch_size: Episodes per gradient update (one update per rollout).
    :param learning_rate: SGD's initial learning rate.
    :param final_learning_rate: The rate it decays to, exponentially, at the end of training.
    :param gamma: Discount of the reward-to-go.
    :param beta: Weight of the REINFORCE loss against the prediction loss.
    :param value_coef: Weight of the baseline's regression loss.
    :param reward: ``"loss"`` (the paper's) or ``"binary"`` (HAM's original; classification only).
    :param policy_kwargs: Arguments of :class:`HAMPolicy`.
    :param tensorboard_log: TensorBoard folder.
    :param verbose: SB3's verbosity.
    :param seed: Random seed.
    :param device: Torch device.
    """

    apple_policy_class = HAMPolicy
    observe_actions = True

    def __init__(
        self,
        env: Any,
        n_envs: int | None = None,
        env_kwargs: dict[str, Any] | None = None,
        schedule_horizon: int | None = None,
        batch_size: int = 4,
        learning_rate: float = 8e-4,
        final_learning_rate: float = 3.7358e-4,
        gamma: float = 0.99,
        beta: float = 0.4,
        value_coef: float = 1.0,
        reward: str = "loss",
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: torch.device | str = "auto",
        _init_setup_model: bool = True,
        policy: Any = None,  # given by SB3's load(); the policy class is fixed
    ):
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}.")
        vec_env = self._adapt_env(env, n_envs or DEFAULT_N_ENVS, env_kwargs)
        n_steps = 1
        if vec_env is not None:
            if batch_size % vec_env.num_envs != 0:
                raise ValueError(f"batch_size={batch_size} episodes must be a multiple of the {vec_env.num_envs} envs.")
            # One rollout: batch_size / n_envs whole episodes per env.
            n_steps = batch_size // vec_env.num_envs * vec_env.max_episode_steps
        self.batch_size, self.beta, self.value_coef, self.reward = batch_size, beta, value_coef, reward
        self.schedule_horizon = schedule_horizon
        super().__init__(
            policy=self.apple_policy_class,  # type: ignore[arg-type]  # episodes, not SB3's ActorCriticPolicy
            env=vec_env,  # type: ignore[arg-type]  # None when SB3's load() builds the model
            learning_rate=ExponentialSchedule(learning_rate, final_learning_rate),
            n_steps=n_steps,
            gamma=gamma,
            gae_lambda=1.0,
            ent_coef=0.0,
            vf_coef=value_coef,
            max_grad_norm=float("inf"),
            use_sde=False,
            sde_sample_freq=-1,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()
        if reward == "binary" and not self.target_layout.is_discrete:
            raise ValueError("reward='binary' scores a predicted class; this env's prediction is not a class.")

    def train(self) -> None:
        policy, batch = self.policy, self.rollout_episodes()
        mask = batch.mask.float()
        self.policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)

        # 1. The core's state h_t from o_0..o_t, each with the location a_{t-1} it was sensed at.
        states = policy.backbone(batch.observations)[:, :-1]
        predictions = policy.prediction_head(states)

        # 2. The reward of step t scores the prediction made from h_t against targets[:, t]; the return is the
        #    discounted reward-to-go (no bootstrap: HAM has no critic of the future).
        with torch.no_grad():
            if self.reward == "loss":
                rewards = self.loss_augmented_rewards(predictions, batch)
            else:
                correct = (predictions.argmax(dim=-1) == batch.targets).float()
                rewards = batch.base_rewards + batch.weights * correct
            returns, _ = discounted_advantages(rewards, torch.zeros_like(mask[:, :1]).expand(-1, mask.shape[1] + 1),
                                               batch.terminated, mask, self.gamma, 1.0)

        # 3. REINFORCE with the learned baseline b(sg(h_t)), and the baseline's regression on the returns.
        baseline = policy.values(states.detach())
        log_prob = policy.log_prob(states, batch.actions)
        policy_loss = -masked_mean((returns - baseline.detach()) * log_prob, mask)
        baseline_loss = masked_mean((returns - baseline) ** 2, mask)

        # 4. The classifier (or regressor) by supervision, weighted by w_t.
        prediction_loss = self.prediction_loss(predictions, batch)

        loss = self.beta * policy_loss + prediction_loss + self.value_coef * baseline_loss
        for name, value in (("policy_loss", policy_loss), ("baseline_loss", baseline_loss),
                            ("prediction_loss", prediction_loss), ("loss", loss)):
            self.logger.record(f"train/{name}", self._checked(name, value))
        policy.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        policy.optimizer.step()
        self._n_updates += 1
        self.logger.record("train/reward", float(masked_mean(rewards, mask)))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
