"""One update, checked number by number against the equations written out: the soft Bellman target, Polyak averaging
of SAC's targets, the copy of their normalization statistics, the policy-delay schedule and the critics' modes
while the actor loss is taken."""

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from sb3_apple import AppleCrossQ, AppleSAC
from sb3_apple.common.utils import flat

SMALL = dict(learning_starts=64, batch_size=4, n_envs=2, seed=0)


def _filled(algorithm, **kwargs):
    model = algorithm("CircleSquare-v0", **{**SMALL, **kwargs})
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
    policy = AppleCrossQ("CircleSquare-v0", **SMALL).policy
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
