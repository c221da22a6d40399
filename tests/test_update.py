"""One update, checked number by number against the equations written out: the soft Bellman target, Polyak averaging
of SAC's targets, the copy of their normalization statistics, CrossQ's joint critic pass, the actor loss with its
gradients, the policy-delay schedule and the critics' modes while the actor loss is taken."""

import math

import pytest
import torch
from helpers import SMALL
from torch.utils.flop_counter import FlopCounterMode

from sb3_apple import AppleCrossQ, AppleSAC
from sb3_apple.common.policies import bound_log_std
from sb3_apple.common.utils import flat


def _filled(algorithm, **kwargs):
    model = algorithm("apple_envs/CircleSquare-v0", **{**SMALL, **kwargs})
    model.learn(96)  # a few finished episodes in the buffer
    model.policy.set_training_mode(False)  # no dropout: the step and the reference see the same networks
    return model


@pytest.mark.slow  # trains a few episodes first
def test_a_sac_critic_step_regresses_on_the_soft_bellman_target_and_moves_the_targets_by_tau():
    model = _filled(AppleSAC)
    policy, alpha = model.policy, torch.tensor(0.3)
    batch = model.replay_buffer.sample(4, generator=torch.Generator().manual_seed(0))
    valid = batch.mask.reshape(-1)
    target_before = [p.detach().clone() for p in model._target_parameters]
    with torch.no_grad():
        states_all = policy.backbone(batch.observations)
        states, next_states = states_all[:, :-1], states_all[:, 1:]
        # r~_t = r_t - w_t loss(prediction(h_t), label_t), with the current prediction head
        rewards = batch.base_rewards - model.target_layout.torch_loss(policy.prediction_head(states), batch.targets,
                                                                       batch.weights)
        torch.manual_seed(5)
        next_actions, next_log_prob = policy.sample_action(next_states)
        # y = r~ + gamma (1 - done) (min_j Q'_j(h'_{t+1}, a') - alpha log pi(a' | h_{t+1})), h' from the target backbone
        target_next_states = flat(policy.backbone_target(batch.observations)[:, 1:])[valid]
        q_next = policy.q_values(target_next_states, flat(next_actions)[valid], target=True).min(dim=0).values
        not_done = 1.0 - batch.terminated.reshape(-1)[valid].float()
        y = rewards.reshape(-1)[valid] + model.gamma * not_done * (q_next - alpha * next_log_prob.reshape(-1)[valid])
        q_now = policy.q_values(flat(states)[valid], flat(batch.actions)[valid])
        expected = sum(((q - y) ** 2).mean() for q in q_now)
    torch.manual_seed(5)  # the step's only random draw is the same a'
    model._critic_step(batch, alpha)
    model._after_update()  # the end of the update (no actor round here): the targets follow
    torch.testing.assert_close(model._train_stats["critic_loss"][-1], expected)
    torch.testing.assert_close(model._train_stats["reward_recomputed"][-1],
                               (rewards * batch.mask).sum() / batch.mask.sum())
    moved = 0
    for before, after, online in zip(target_before, model._target_parameters, model._online_parameters, strict=True):
        torch.testing.assert_close(after, (1 - model.tau) * before + model.tau * online.detach())
        moved += not torch.equal(after, before)
    assert moved > 0  # the critic step changed the online networks, and the targets followed by tau


@pytest.mark.slow  # trains a few episodes first
def test_sac_targets_copy_the_normalization_statistics_rather_than_average_them():
    model = _filled(AppleSAC, critic_norm="batch_renorm")
    assert model._online_buffers, "a BatchRenorm critic has running statistics"
    for buffer in model._online_buffers:
        if buffer.is_floating_point():
            buffer.add_(1.0)  # statistics that differ from the targets'
    model._critic_step(model.replay_buffer.sample(4), torch.tensor(0.1))
    model._after_update()
    for target, online in zip(model._target_buffers, model._online_buffers, strict=True):
        torch.testing.assert_close(target, online, rtol=0, atol=0)


@pytest.mark.slow  # trains a few episodes first
@pytest.mark.parametrize("policy_delay", [1, 3])
def test_actor_rounds_follow_the_policy_delay(policy_delay, monkeypatch):
    model = _filled(AppleCrossQ, policy_delay=policy_delay)
    steps = {"critic": 0, "actor": 0}
    original = model._step

    def counting(optimizer, loss):
        if optimizer is model.policy.actor_optimizer:
            steps["actor"] += 1
        elif optimizer is model.policy.critic_optimizer:
            steps["critic"] += 1
        original(optimizer, loss)

    monkeypatch.setattr(model, "_step", counting)
    start = model.n_critic_updates
    for _ in range(6):
        model._update(model.replay_buffer.sample(4))
    rounds = sum((start + i + 1) % policy_delay == 0 for i in range(6))
    assert steps["critic"] == 6
    assert steps["actor"] == rounds * model.preset.actor_steps_per_round


@pytest.mark.parametrize("training", [True, False])
def test_frozen_critics_are_in_eval_mode_without_gradients_and_come_back_as_they_were(training):
    policy = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL).policy
    policy.set_training_mode(training)
    with policy.frozen_critics():
        assert not policy.critics.training
        assert not any(p.requires_grad for p in policy.critics.parameters())
    assert policy.critics.training == training
    assert all(p.requires_grad for p in policy.critics.parameters())


@pytest.mark.slow  # trains a few episodes first
def test_the_temperature_step_moves_log_alpha_against_the_entropy_gap(monkeypatch):
    model = _filled(AppleCrossQ, policy_delay=1, actor_steps_per_round=1)
    sample_action = model.policy.sample_action

    def certain(states, deterministic=False):  # log pi = 0: entropy 0, above the target entropy of -2
        actions, log_prob = sample_action(states, deterministic)
        return actions, torch.zeros_like(log_prob)

    monkeypatch.setattr(model.policy, "sample_action", certain)
    with torch.no_grad():
        model.log_ent_coef.fill_(0.2)
    lr, decay = model.preset.critic_learning_rate, model.preset.weight_decay
    model.ent_coef_optimizer = torch.optim.AdamW([model.log_ent_coef], lr=lr, weight_decay=decay)
    model._update(model.replay_buffer.sample(4))
    # loss = -mean(log alpha (log pi + target)) = 2 log alpha: the gradient is +2, and AdamW's first step moves by lr
    # against its sign, after the decoupled weight decay.
    assert model.target_entropy == -2.0
    torch.testing.assert_close(model.log_ent_coef.detach(), torch.tensor([0.2 * (1 - lr * decay) - lr]))


@pytest.mark.slow  # trains a few episodes first
@pytest.mark.parametrize("algorithm", [AppleCrossQ, AppleSAC])
def test_an_update_runs_under_torch_flop_counter(algorithm):
    """benchmarks/update_throughput.py counts an update's FLOPs with FlopCounterMode, whose module tracker hooks the
    autograd graph of every module input: a target computed from a no-grad view of the training pass broke it."""
    model = _filled(algorithm)
    model.policy.set_training_mode(True)
    with FlopCounterMode(display=False) as counter:
        model._update(model.replay_buffer.sample(4))
    assert counter.get_total_flops() > 0


def _capture_first_step(model, optimizer, monkeypatch):
    """Replace the model's optimizer steps by backward passes only (no parameter moves), and keep the loss and the
    gradients of the first step taken with ``optimizer``."""
    parameters = [p for group in optimizer.param_groups for p in group["params"]]
    captured = {}

    def backward_only(step_optimizer, loss):
        step_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if step_optimizer is optimizer and not captured:
            captured["loss"] = loss.detach().clone()
            captured["grads"] = [None if p.grad is None else p.grad.clone() for p in parameters]
        step_optimizer.zero_grad(set_to_none=True)

    monkeypatch.setattr(model, "_step", backward_only)
    return parameters, captured


def _assert_same_gradients(parameters, captured, reference_loss):
    for p in parameters:
        p.grad = None
    reference_loss.backward()
    torch.testing.assert_close(captured["loss"], reference_loss.detach())
    checked = 0
    for p, grad in zip(parameters, captured["grads"], strict=True):
        if p.grad is None:
            assert grad is None or not grad.any()
            continue
        torch.testing.assert_close(grad, p.grad, rtol=1e-4, atol=1e-6)
        checked += bool(p.grad.any())
    assert checked > 0


@pytest.mark.slow  # trains a few episodes first
@pytest.mark.parametrize("algorithm", [AppleSAC, AppleCrossQ])
def test_the_actor_loss_is_alpha_log_pi_minus_min_q_at_detached_states_plus_the_prediction_loss(algorithm, monkeypatch):
    """The actor step's loss and gradients against ``mean(alpha log pi(a|h) - min_j Q_j(sg(h), a)) + prediction loss``
    written out: the tanh-Gaussian log-density by hand, the action re-parameterized with the update's noise."""
    model = _filled(algorithm, policy_delay=1, actor_steps_per_round=1)
    policy = model.policy
    alpha = 0.3
    with torch.no_grad():
        model.log_ent_coef.fill_(math.log(alpha))
    batch = model.replay_buffer.sample(4, generator=torch.Generator().manual_seed(0))
    monkeypatch.setattr(model, "_critic_step", lambda batch, alpha: None)  # the actor step alone
    sampled = []
    sample_action = policy.sample_action

    def recording(states, deterministic=False):
        actions, log_prob = sample_action(states, deterministic)
        sampled.append(policy.action_dist.gaussian_actions.detach().clone())  # u, with a = tanh(u)
        return actions, log_prob

    monkeypatch.setattr(policy, "sample_action", recording)
    parameters, captured = _capture_first_step(model, policy.actor_optimizer, monkeypatch)
    model._update(batch)

    mask = batch.mask.float()
    states = policy.backbone({key: value[:, :-1] for key, value in batch.observations.items()})
    mean, log_std = policy.actor_head(states).chunk(2, dim=-1)
    std = bound_log_std(log_std, policy.log_std_bound).exp()
    # a = tanh(mu + sigma eps), with the eps that gave the update's action
    eps = ((sampled[0].reshape(mean.shape) - mean) / std).detach()
    gaussian = mean + std * eps
    actions = torch.tanh(gaussian)
    log_pi = (torch.distributions.Normal(mean, std).log_prob(gaussian) - torch.log(1 - actions**2 + 1e-6)).sum(-1)
    with policy.frozen_critics():
        q = policy.q_values(flat(states.detach()), flat(actions)).min(dim=0).values.reshape(mask.shape)
    actor_loss = ((alpha * log_pi - q) * mask).sum() / mask.sum()
    prediction_loss = (model.target_layout.torch_loss(policy.prediction_head(states), batch.targets, batch.weights)
                       * mask).sum() / mask.sum()
    _assert_same_gradients(parameters, captured, actor_loss + prediction_loss)


@pytest.mark.slow  # trains a few episodes first
def test_the_crossq_critic_loss_normalizes_both_halves_together_and_cuts_only_the_target_values(monkeypatch):
    """CrossQ's critic step against its loss written out: one BatchNorm pass over [current; next] pairs (training
    statistics), the next half's values cut from the graph but not its states (docs/fidelity.md row 23)."""
    model = _filled(AppleCrossQ, policy_delay=1)
    policy, alpha = model.policy, torch.tensor(0.3)
    policy.critics.train(True)  # batch statistics; the backbone stays without dropout
    batch = model.replay_buffer.sample(4, generator=torch.Generator().manual_seed(0))
    valid = batch.mask.reshape(-1)
    parameters, captured = _capture_first_step(model, policy.critic_optimizer, monkeypatch)
    torch.manual_seed(5)  # the step's only random draw: the next actions
    model._critic_step(batch, alpha)

    states_all = policy.backbone(batch.observations)
    states, next_states = states_all[:, :-1], states_all[:, 1:]
    with torch.no_grad():
        rewards = batch.base_rewards - model.target_layout.torch_loss(policy.prediction_head(states), batch.targets,
                                                                       batch.weights)
        torch.manual_seed(5)
        next_actions, next_log_prob = policy.sample_action(next_states)
    now, later = flat(states)[valid], flat(next_states)[valid]
    joint = torch.stack([critic(torch.cat([now, later]), torch.cat([flat(batch.actions)[valid],
                                                                      flat(next_actions)[valid]]))
                         for critic in policy.critics])
    q_now, q_next = joint[:, : len(now)], joint[:, len(now):].detach()
    not_done = 1.0 - batch.terminated.reshape(-1)[valid].float()
    target = rewards.reshape(-1)[valid] + model.gamma * not_done * (
        q_next.min(dim=0).values - alpha * next_log_prob.reshape(-1)[valid])
    loss = ((q_now - target) ** 2).mean(dim=1).sum()
    _assert_same_gradients(parameters, captured, loss)


@pytest.mark.slow  # trains a few episodes first
@pytest.mark.parametrize(("env_id", "env_kwargs"), [("apple_envs/CircleSquare-v0", {}),
                                                    ("apple_envs/CircleSquare-sparse-v0", {}),
                                                    ("apple_envs/TactileMNISTVolume-v0", {"max_objects": 8})])
def test_the_critic_regresses_on_rewards_recomputed_with_the_current_prediction_head(env_id, env_kwargs):
    """``r~_t = r_t - w_t loss(prediction(h_t), label_t)`` inside the learner's own critic step, after the prediction
    head has moved since the episodes were stored: the loss (cross-entropy over ln 2, or the squared error of the
    z-scored volume) and the weight (1, or 1 at an episode's last step only for ``-sparse``) written out by hand."""
    model = AppleSAC(env_id, env_kwargs=env_kwargs, **SMALL)
    model.learn(96 if "Volume" not in env_id else 140)  # a few finished episodes in the buffer
    policy, alpha = model.policy, torch.tensor(0.3)
    policy.set_training_mode(False)
    batch = model.replay_buffer.sample(4, generator=torch.Generator().manual_seed(0))
    mask = batch.mask.float()
    last_step = torch.arange(mask.shape[1])[None] == (mask.sum(dim=1, keepdim=True) - 1)
    weights = last_step.float() if "sparse" in env_id else torch.ones_like(mask)
    torch.testing.assert_close(batch.weights * mask, weights * mask)

    def by_hand(states):
        predictions = policy.prediction_head(states)
        if "Volume" in env_id:
            assert model.target_layout.loss_fn.scale == 1.0
            loss = ((predictions - batch.targets) ** 2).mean(dim=-1)
        else:
            log_p = torch.log_softmax(predictions, dim=-1)
            loss = -log_p.gather(-1, batch.targets.long()[..., None])[..., 0] / math.log(2)
        return batch.base_rewards - weights * loss

    with torch.no_grad():
        states_all = policy.backbone(batch.observations)
        stale = by_hand(states_all[:, :-1])
        for parameter in policy.prediction_head.parameters():  # the head moves after the episodes were stored
            parameter.add_(0.5 * torch.randn_like(parameter))
        rewards = by_hand(states_all[:, :-1])
        assert ((rewards - stale).abs() * mask * weights).sum() > 0.1  # a stale reward would be told apart
        valid = batch.mask.reshape(-1)
        torch.manual_seed(5)
        next_actions, next_log_prob = policy.sample_action(states_all[:, 1:])
        target_next = flat(policy.backbone_target(batch.observations)[:, 1:])[valid]
        q_next = policy.q_values(target_next, flat(next_actions)[valid], target=True).min(dim=0).values
        not_done = 1.0 - batch.terminated.reshape(-1)[valid].float()
        y = rewards.reshape(-1)[valid] + model.gamma * not_done * (q_next - alpha * next_log_prob.reshape(-1)[valid])
        q_now = policy.q_values(flat(states_all[:, :-1])[valid], flat(batch.actions)[valid])
        expected = ((q_now - y) ** 2).mean(dim=1).sum()
    torch.manual_seed(5)
    model._critic_step(batch, alpha)
    torch.testing.assert_close(model._train_stats["critic_loss"][-1], expected)
    torch.testing.assert_close(model._train_stats["reward_recomputed"][-1], (rewards * mask).sum() / mask.sum())


@pytest.mark.slow  # trains a few episodes first
def test_a_time_limit_truncation_is_stored_as_not_terminal_and_bootstrapped_in_the_target():
    """CircleSquare cut to 5 steps by gymnasium's TimeLimit: the buffer keeps the episode's real last observation
    and ``terminated = False``, and the critic's target at the cut bootstraps from it."""
    import gymnasium as gym

    env = gym.make("apple_envs/CircleSquare-v0", max_episode_steps=5)
    model = AppleSAC(env, learning_starts=64, batch_size=4, seed=0)
    model.learn(96)
    policy, alpha = model.policy, torch.tensor(0.3)
    policy.set_training_mode(False)
    batch = model.replay_buffer.sample(4, generator=torch.Generator().manual_seed(0))
    assert torch.all(batch.mask.sum(dim=1) == 5) and not batch.terminated.any()
    # o_5 is the cut episode's own last observation (time step 5 of 16), not the next episode's first (-1)
    torch.testing.assert_close(batch.observations["time_step"][:, 5], torch.full((4,), 2 * 5 / 16 - 1))
    with torch.no_grad():
        states_all = policy.backbone(batch.observations)
        rewards = model.loss_augmented_rewards(policy.prediction_head(states_all[:, :-1]), batch)
        torch.manual_seed(5)
        next_actions, next_log_prob = policy.sample_action(states_all[:, 1:])
        q_next = policy.q_values(flat(policy.backbone_target(batch.observations)[:, 1:]), flat(next_actions),
                                 target=True).min(dim=0).values
        # every step bootstraps, the last one too
        y = flat(rewards[..., None])[:, 0] + model.gamma * (q_next - alpha * next_log_prob.reshape(-1))
        q_now = policy.q_values(flat(states_all[:, :-1]), flat(batch.actions))
        expected = ((q_now - y) ** 2).mean(dim=1).sum()
    torch.manual_seed(5)
    model._critic_step(batch, alpha)
    torch.testing.assert_close(model._train_stats["critic_loss"][-1], expected)
