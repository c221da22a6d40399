"""The defaults that follow the authors' released code, one test per row of docs/fidelity.md (row numbers in names).

The tactile action space, loss scale and episode lengths (rows 1-3) are pinned in tests/test_tactile_envs.py.
"""

import copy
import math

import numpy as np
import pytest
import torch
from helpers import SMALL
from sb3_contrib.common.torch_layers import BatchRenorm1d
from stable_baselines3.common.callbacks import BaseCallback

import apple_envs  # noqa: F401
from sb3_apple import HAM, AppleCrossQ, AppleGrid, ApplePPO, AppleRND, AppleRNDSAC, AppleSAC
from sb3_apple.common.callbacks import AppleEvalCallback
from sb3_apple.common.evaluation import evaluate_active_perception
from sb3_apple.common.policies import bound_log_std
from sb3_apple.common.presets import get_preset
from sb3_apple.common.schedules import cumulative_updates, learning_rate_factor
from sb3_apple.common.torch_layers import QNetwork, ViTEncoder, flax_initialize


def _parameters(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _changed(before: list[torch.Tensor], module: torch.nn.Module) -> bool:
    return any(not torch.equal(a, b) for a, b in zip(before, module.parameters(), strict=False))


@pytest.mark.slow
@pytest.mark.parametrize(("algorithm", "base", "preset"), [(AppleRND, AppleCrossQ, "crossq"),
                                                            (AppleGrid, AppleCrossQ, "crossq"),
                                                            (AppleRNDSAC, AppleSAC, "sac")])
def test_row04_rnd_and_grid_train_only_the_predictor_on_their_base_presets(algorithm, base, preset):
    """The released configs build APPLE-RND and APPLE-GRID on CrossQ's; the paper's text APPLE-RND on SAC's."""
    assert issubclass(algorithm, base) and not algorithm.trains_critic and not algorithm.trains_actor
    model = algorithm("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL)
    assert model.preset == get_preset(preset, has_vision=False).override(learning_starts=64, batch_size=4)
    policy = model.policy
    critics, actor_head = _parameters(policy.critics), _parameters(policy.actor_head)
    backbone, prediction_head = _parameters(policy.backbone), _parameters(policy.prediction_head)
    log_ent_coef = model.log_ent_coef.detach().clone()
    model.learn(192)
    assert model.n_critic_updates > 0
    assert _changed(backbone, policy.backbone) and _changed(prediction_head, policy.prediction_head)
    assert not _changed(critics, policy.critics) and not _changed(actor_head, policy.actor_head)
    assert torch.equal(log_ent_coef, model.log_ent_coef.detach())
    assert "train/critic_loss" not in model.logger.name_to_value


def test_row05_sac_vit_learning_rate_advances_with_updates():
    preset = get_preset("sac", has_vision=True)
    horizon = 1_000_000
    total = cumulative_updates(preset.initial_utd, preset.final_utd, preset.utd_ramp_fraction, 1.0, horizon)
    # the integral of 0.25 -> 1.5 over 40% then 1.5: 1.25 updates per env step on average
    assert total == pytest.approx(1.25 * horizon)
    model = AppleSAC("apple_envs/CircleSquare-v0", n_envs=2, seed=0, lr_schedule="cosine", lr_warmup_fraction=0.15,
                     initial_utd=0.25, final_utd=1.5, utd_ramp_fraction=0.4, schedule_horizon=horizon)
    for fraction in (0.15, 0.5, 0.8):
        model.n_critic_updates = int(fraction * total)
        assert model.learning_rate_progress() == pytest.approx(fraction, abs=1e-6)
        factor = learning_rate_factor("cosine", model.learning_rate_progress(), 0.15)
        expected = 1.0 if fraction == 0.15 else 0.5 * (1 + math.cos(math.pi * (fraction - 0.15) / 0.85))
        assert factor == pytest.approx(expected, abs=1e-5)
    # the warm-up peaks where 15% of the updates are made: near 27.5% of the env steps
    peak = next(p for p in np.linspace(0, 1, 10_001)
                if cumulative_updates(0.25, 1.5, 0.4, p, horizon) >= 0.15 * total)
    assert peak == pytest.approx(0.2755, abs=1e-3)
    env_steps = AppleSAC("apple_envs/CircleSquare-v0", n_envs=2, seed=0, lr_schedule_unit="env_steps", schedule_horizon=100)
    env_steps.num_timesteps = 30
    assert env_steps.learning_rate_progress() == pytest.approx(0.3)


def test_row06_log_std_is_bounded_smoothly_and_starts_near_sigma_0_22():
    raw = torch.linspace(-50, 50, 1001)
    bounded = bound_log_std(raw, "tanh")
    assert bounded.min() >= -5.0 and bounded.max() <= 2.0 and torch.all(bounded.diff() >= 0)
    torch.testing.assert_close(bounded, -5 + 3.5 * (torch.tanh(2 * raw / 7) + 1))
    assert math.exp(float(bound_log_std(torch.zeros(1), "tanh"))) == pytest.approx(0.2231, abs=1e-4)
    torch.testing.assert_close(bound_log_std(raw, "clamp"), raw.clamp(-5, 2))
    model = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, seed=0)
    assert model.policy.log_std_bound == "tanh"
    with pytest.raises(ValueError, match="log_std_bound"):
        AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, policy_kwargs={"log_std_bound": "soft"})


def test_row07_sparse_prediction_loss_is_the_mean_over_steps():
    model = AppleRND("apple_envs/CircleSquare-sparse-v0", schedule_horizon=5000, **{**SMALL, "learning_starts": 10_000})
    model.learn(64)
    batch = model.replay_buffer.sample(4)
    assert float(batch.weights.sum()) == 4.0  # one labelled step per episode
    model.policy.set_training_mode(True)
    torch.manual_seed(1)
    with torch.no_grad():
        states = model.policy.backbone({key: value[:, :-1] for key, value in batch.observations.items()})
        log_p = torch.log_softmax(model.policy.prediction_head(states), dim=-1)
        # w_t * cross-entropy / ln 2, with w_t = 1 at an episode's last step only
        mask = batch.mask.float()
        last_step = (torch.arange(mask.shape[1])[None] == (mask.sum(dim=1, keepdim=True) - 1)).float()
        losses = -last_step * log_p.gather(-1, batch.targets.long()[..., None])[..., 0] / math.log(2)
    expected = (losses * mask).sum() / mask.sum()
    model.n_critic_updates = model.preset.policy_delay - 1  # the next update has its actor round
    torch.manual_seed(1)
    model._update(batch)
    recorded = model._train_stats["prediction_loss"][0]
    torch.testing.assert_close(recorded, expected)
    assert float(recorded) < float(losses.sum() / batch.weights.sum()) / 4  # 16x weaker than over sum(w)


def test_row08_evaluation_samples_actions_by_default():
    model = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, seed=0)
    callback = AppleEvalCallback("apple_envs/CircleSquare-v0", n_envs=2, num_episodes=2)
    assert callback.deterministic is False
    assert evaluate_active_perception.__defaults__ == (False, None)  # deterministic=False, no seed
    observation = callback.eval_env.reset()
    actions = [model.predict(observation, deterministic=False)[0]["action"] for _ in range(2)]
    assert not np.array_equal(*actions)
    deterministic = [model.predict(observation, deterministic=True)[0]["action"] for _ in range(2)]
    np.testing.assert_array_equal(*deterministic)


class CountEnvSteps(BaseCallback):
    def _on_step(self) -> bool:
        return True


@pytest.mark.parametrize("count_reset_steps", [True, False])
def test_row09_env_steps_count_the_reset_step(count_reset_steps):
    model = AppleCrossQ("apple_envs/CircleSquare-v0", schedule_horizon=5000, count_reset_steps=count_reset_steps,
                        **{**SMALL, "learning_starts": 10_000})
    counter = CountEnvSteps()
    model.learn(340, callback=counter)
    transitions, episodes = counter.n_calls * model.n_envs, int(model.replay_buffer.num_episodes)
    assert model.num_timesteps == 340 and episodes == 20
    # counted: 17 steps per 16-step episode (320 transitions); else one per transition
    assert transitions == (320 if count_reset_steps else 340)


def test_row10_vision_buffer_holds_1_25m_per_env_or_the_whole_run(monkeypatch):
    import sb3_apple.common.off_policy as algorithm_module

    assert get_preset("crossq", has_vision=True).vision_buffer_size_per_env == 1_250_000
    model = AppleCrossQ("TactileMNIST-v0", n_envs=2, seed=0, env_kwargs={"max_objects": 10})
    sizes = []  # the capacity asked for, without allocating it here
    monkeypatch.setattr(algorithm_module, "EpisodeReplayBuffer", lambda size, *args: sizes.append(size))
    model.schedule_horizon = 5_000_000
    model._make_replay_buffer()
    model.schedule_horizon = 100_000  # a shorter run: its whole length
    model._make_replay_buffer()
    assert sizes == [2_500_000, 100_000 + 3 * 16]


def test_row11_baseline_configs():
    lstm = get_preset("crossq", has_vision=False, temporal_model="lstm")
    assert (lstm.batch_size, lstm.critic_norm, lstm.critic_input_norm, lstm.critic_skip_connection) == (
        32, "layer_norm", "batch_norm", False)
    assert lstm.initial_utd == pytest.approx(3.1856, abs=1e-4) and lstm.final_utd == pytest.approx(0.6151, abs=1e-4)
    assert lstm.max_grad_norm == pytest.approx(0.1, abs=1e-3) and lstm.utd_ramp_fraction == 1.0
    model = AppleCrossQ("apple_envs/CircleSquare-v0", backbone="lstm", n_envs=2, seed=0)
    temporal = model.policy.backbone.temporal
    assert temporal.lstm.hidden_size == 64 and [m.out_features for m in model.policy.backbone.embedding
                                                 if isinstance(m, torch.nn.Linear)] == [64, 64]
    assert not model.policy.critics[0].skip_connection
    assert isinstance(model.policy.critics[0].norm1, torch.nn.LayerNorm)
    assert isinstance(model.policy.critics[0].state_norm, torch.nn.BatchNorm1d)
    ppo = ApplePPO("apple_envs/CircleSquare-v0", n_envs=4, seed=0)
    assert (ppo.n_steps, ppo.batch_size, ppo.n_epochs) == (2048, 64, 75)
    assert ppo.prediction_coef == pytest.approx(29.29, abs=0.01) and ppo.policy_coef == pytest.approx(0.2437, abs=1e-4)
    # their UTD of 0.0735 over 2048 x 4 counted steps: ~602 minibatch updates per rollout; 75 epochs of 8 make 600
    assert round(0.07350266997999763 * 2048 * 4) == 602
    assert HAM("MHSB-v0", n_envs=4, seed=0).batch_size == 4


def _truncated_std(tensor: torch.Tensor) -> float:
    return float(tensor.detach().flatten().std())


@pytest.mark.slow
def test_row12_flax_initialisation():
    torch.manual_seed(0)
    layer = flax_initialize(torch.nn.Linear(400, 300))
    assert torch.all(layer.bias == 0)
    # LeCun normal, truncated at 2 sigma with the variance restored: std 1 / sqrt(fan_in), nothing beyond the cut
    assert _truncated_std(layer.weight) == pytest.approx(1 / math.sqrt(400), rel=0.02)
    assert layer.weight.abs().max() <= 2 / math.sqrt(400) / 0.8796 + 1e-6
    vit = flax_initialize(ViTEncoder((32, 32, 3), width=1024))  # wide, for enough samples of each parameter
    assert torch.all(vit.patchify.bias == 0)
    assert _truncated_std(vit.patchify.weight) == pytest.approx(0.02 / math.sqrt(8 * 8 * 3), rel=0.05)
    assert _truncated_std(vit.position_embedding) == pytest.approx(0.02 / math.sqrt(17), rel=0.05)
    assert _truncated_std(vit.cls_token) == pytest.approx(0.02, rel=0.15)
    model = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, seed=0)
    assert model.policy.weight_init == "flax" and torch.all(model.policy.actor_head.bias == 0)
    torch_default = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, seed=0, policy_kwargs={"weight_init": "torch"})
    assert not torch.all(torch_default.policy.actor_head.bias == 0)


def test_row13_toolbox_target_includes_the_push_after_the_last_touch():
    from apple_envs.tactile.toolbox import ToolboxVectorEnv

    env = ToolboxVectorEnv(1)
    touched = []
    depth_patch = env.sensor.depth_patch
    env.sensor.depth_patch = lambda heights, resolution, pose, xy: touched.append(np.array(pose)) or depth_patch(
        heights, resolution, pose, xy)
    env.reset(seed=0)
    action = {"action": np.zeros((1, 3), np.float32), "prediction": np.zeros((1, 4), np.float32)}
    for _ in range(3):
        env.step(action)
        pose = ToolboxVectorEnv.pose_from_target(env._prediction_target())[0]
        np.testing.assert_allclose(pose[:2], env.object_poses[0, :2], atol=1e-6)
        assert np.linalg.norm(pose[:2] - touched[-1][:2]) > 1e-5  # moved since the last reading


def test_row15_padded_steps_stay_out_of_the_critic_statistics():
    model = AppleCrossQ("apple_envs/CircleSquare-v0", schedule_horizon=5000, **{**SMALL, "learning_starts": 10_000})
    model.learn(64)
    batch = model.replay_buffer.sample(4)
    mask = batch.mask.clone()
    mask[0, 10:] = False  # as if the first episode had ended after 10 steps
    batch = batch._replace(mask=mask)
    rows = []
    q_values = model.policy.q_values
    model.policy.q_values = lambda states, actions, target=False: rows.append(len(states)) or q_values(
        states, actions, target)
    model.policy.set_training_mode(True)
    model._critic_step(batch, torch.ones(()))
    assert rows[0] == 2 * int(mask.sum())  # the joint pass over the existing current and next steps only


def test_circle_square_follows_ap_gym_with_the_paper_text_as_options():
    from apple_envs.glimpse.circle_square import CircleSquareVectorEnv

    action = {"action": np.array([[1.0, 1.0]], np.float32), "prediction": np.zeros((1, 2), np.float32)}
    for kwargs, step, penalty, blind_loss in (
        ({}, 0.2 / math.sqrt(2), 1e-3 * math.sqrt(2), 1.0),  # ap_gym 0.5.0: disk, ||a||, CE / ln 2
        ({"action_mode": "box", "action_penalty": "squared_norm", "normalize_loss": False, "max_step_length": 0.4},
         0.4, 2e-3, math.log(2)),  # the paper's text: 5.6 px per axis, ||a||^2, plain CE
    ):
        env = CircleSquareVectorEnv(1, **kwargs)
        env.reset(seed=0)
        env.positions[:] = 0.0
        _, reward, *_ = env.step(action)
        np.testing.assert_allclose(env.positions[0], [step, step], atol=1e-6)
        np.testing.assert_allclose(reward, -penalty - blind_loss, atol=1e-6)


def test_row18_critics_value_the_actor_loss_with_running_input_and_batch_hidden_statistics(tmp_path):
    """The authors' critic puts its input norms in evaluation mode for the actor loss but calls its hidden-layer
    norms without the flag, so those normalize by the batch; no running statistic moves. ``"running"`` is torch's
    convention for every norm."""
    model = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, seed=0)
    policy = model.policy
    assert model.preset.critic_hidden_norm_statistics == "batch"
    critic = policy.critics[0]
    generator = torch.Generator().manual_seed(0)
    states = 3 * torch.randn(32, policy.backbone.output_dim, generator=generator) + 1
    actions = torch.rand(32, 2, generator=generator) * 2 - 1
    policy.set_training_mode(True)
    critic(states, actions)  # one training pass, so that the running statistics are not the initial ones
    statistics = {name: buffer.clone() for name, buffer in critic.named_buffers()}
    with policy.frozen_critics():
        assert not policy.critics.training and not any(p.requires_grad for p in policy.critics.parameters())
        q_batch = critic(states, actions)
        for name, buffer in critic.named_buffers():
            torch.testing.assert_close(buffer, statistics[name], msg=f"{name} moved")
    assert policy.critics.training and all(p.requires_grad for p in policy.critics.parameters())

    by_hand = copy.deepcopy(critic).train(True)  # hidden norms by the batch, input norms by running statistics
    for input_norm in (by_hand.state_norm, by_hand.action_norm, by_hand.join_norm):
        input_norm.eval()
    torch.testing.assert_close(q_batch, by_hand(states, actions))
    running = copy.deepcopy(critic).eval()
    running.hidden_norm_statistics = "running"
    assert not torch.allclose(q_batch, running(states, actions))  # the two conventions differ

    other = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, seed=0, critic_hidden_norm_statistics="running")
    other.save(tmp_path / "running")
    loaded = AppleCrossQ.load(tmp_path / "running")
    assert all(q.hidden_norm_statistics == "running" for q in loaded.policy.critics)  # kept by save/load
    with pytest.raises(ValueError, match="hidden_norm_statistics must be one of"):
        AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, seed=0, critic_hidden_norm_statistics="mean")


@pytest.mark.parametrize(
    ("algorithm", "vision", "backbone", "apart", "joined"),
    [
        ("crossq", False, "transformer", torch.nn.BatchNorm1d, torch.nn.BatchNorm1d),  # crossq/base.yaml
        ("sac", True, "transformer", torch.nn.Identity, BatchRenorm1d),  # transformer_vit.yaml, sac.yaml
        ("sac", False, "transformer", torch.nn.Identity, torch.nn.Identity),  # transformer_dense.yaml
        ("crossq", True, "lstm", torch.nn.BatchNorm1d, torch.nn.LayerNorm),  # lstm_vit.yaml over crossq/base.yaml
    ],
)
def test_row18_critic_inputs_are_normalized_apart_and_joined(algorithm, vision, backbone, apart, joined):
    """The authors' critic normalizes h and a apart (``critic_state_norm``, ``critic_action_hint_norm``), then their
    concatenation with ``critic_norm``; the residual adds the concatenation from before that norm."""
    preset = get_preset(algorithm, vision, backbone)
    critic = QNetwork(6, 3, 16, preset.critic_norm, input_norm=preset.critic_input_norm,
                      skip_connection=preset.critic_skip_connection)
    assert type(critic.state_norm) is apart and type(critic.action_norm) is apart
    assert type(critic.join_norm) is joined
    if joined is not torch.nn.Identity:  # a scale and a bias per joined feature
        assert sum(p.numel() for p in critic.join_norm.parameters()) == 2 * (6 + 3)


@pytest.mark.slow  # trains a few episodes first
@pytest.mark.parametrize("algorithm", [AppleCrossQ, AppleSAC])
def test_row22_rewards_and_next_actions_come_from_the_training_pass_or_one_without_dropout(algorithm, monkeypatch):
    """The authors' critic step (``compute_targets_in_train_mode: true``) scores the reward's predictions and samples
    the next actions from its training pass, dropout included; ``target_pass="eval"`` (their ``false``) takes them
    from a second pass in evaluation mode."""
    model = algorithm("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL)
    model.learn(200)
    assert model.preset.target_pass == "train"
    policy, batch = model.policy, model.replay_buffer.sample(4)
    policy.set_training_mode(True)
    seen: dict[str, list[torch.Tensor]] = {"next": [], "predicted": []}
    sample_action, predictions = policy.sample_action, model._predictions

    def spy_sample(states, deterministic=False):
        seen["next"].append(states.detach().clone())
        return sample_action(states, deterministic)

    def spy_predictions(states, actions):
        seen["predicted"].append(states.detach().clone())
        return predictions(states, actions)

    monkeypatch.setattr(policy, "sample_action", spy_sample)
    monkeypatch.setattr(model, "_predictions", spy_predictions)
    without_dropout = policy.evaluation_states(batch.observations)
    model._critic_step(batch, torch.ones(()))
    assert not torch.allclose(seen["next"][0], without_dropout[:, 1:])  # the training pass: dropout in it

    model.preset = model.preset.override(target_pass="eval")
    seen["next"].clear()
    seen["predicted"].clear()
    without_dropout = policy.evaluation_states(batch.observations)
    assert policy.backbone.training
    model._critic_step(batch, torch.ones(()))
    torch.testing.assert_close(seen["next"][0], without_dropout[:, 1:])
    torch.testing.assert_close(seen["predicted"][0], without_dropout[:, :-1])
    with pytest.raises(ValueError, match="target_pass must be"):
        algorithm("apple_envs/CircleSquare-v0", target_pass="none", **SMALL)


@pytest.mark.slow  # trains a few episodes first
def test_row23_crossq_differentiates_the_joint_statistics_through_the_next_states(monkeypatch):
    """In CrossQ's joint pass only the next half's values are cut from the graph: the critic loss reaches the
    states h_L, which enter it only as next states, through the BatchNorm statistics (the authors'
    ``combined_q_evaluation``)."""
    model = AppleCrossQ("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL)
    model.learn(200)
    policy, batch = model.policy, model.replay_buffer.sample(4)
    policy.set_training_mode(True)
    gradients = []
    forward = policy.backbone.forward

    def keeping_gradient(observations):
        states = forward(observations)
        if states.requires_grad:
            states.register_hook(gradients.append)
        return states

    monkeypatch.setattr(policy.backbone, "forward", keeping_gradient)
    model._critic_step(batch, torch.ones(()))
    (gradient,) = gradients  # the critic step's one training pass
    last = gradient[torch.arange(len(gradient)), batch.mask.sum(dim=1)]
    assert last.abs().sum() > 0


@pytest.mark.parametrize("shared", [True, False])
def test_attention_dropout_mask_is_shared_over_batch_and_heads(shared):
    from sb3_apple.common.attention import attention

    torch.manual_seed(0)
    steps = 6
    q = k = torch.zeros(3, 4, steps, 8)  # uniform weights, so the output shows the kept entries
    v = torch.eye(steps).expand(3, 4, steps, steps)
    out = attention(q, k, v, dropout_p=0.5, causal=False, shared_dropout=shared)
    same = all(torch.equal(out[0, 0], out[b, h]) for b in range(3) for h in range(4))
    assert same == shared
    kept = out[out != 0]
    torch.testing.assert_close(kept, torch.full_like(kept, 2.0 / steps))  # 1 / (1 - p) times the weight 1 / T
    model = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, seed=0)
    assert all(block.shared_attention_dropout for block in model.policy.backbone.temporal.blocks)


def test_eval_attention_dropout_keeps_only_the_attention_weights_dropout_in_evaluation_mode():
    """The authors' attention ignores evaluation mode (docs/fidelity.md, "What is not matched"): with
    ``eval_attention_dropout`` an evaluation-mode block equals a training-mode one whose residual and MLP dropouts are
    gone, under the same random draws."""
    from sb3_apple.common.torch_layers import PreLNBlock

    torch.manual_seed(0)
    block = PreLNBlock(16, 4, 32, dropout=0.5, causal=True, eval_attention_dropout=True).eval()
    reference = copy.deepcopy(block).train()
    reference.output_dropout = reference.mlp[2] = reference.mlp[4] = torch.nn.Identity()
    x = torch.randn(3, 7, 16)
    with torch.no_grad():
        torch.manual_seed(1)
        states = block(x)
        torch.manual_seed(1)
        torch.testing.assert_close(states, reference(x))
        assert not torch.allclose(block(x), states)  # new masks at every pass
        block.eval_attention_dropout = False
        assert torch.equal(block(x), block(x))


@pytest.mark.parametrize("eval_attention_dropout", [False, True])
def test_eval_attention_dropout_acts_with_new_masks_over_the_whole_episode(eval_attention_dropout):
    model = AppleSAC("apple_envs/CircleSquare-v0", n_envs=1, seed=0,
                     transformer_kwargs={"eval_attention_dropout": eval_attention_dropout})
    assert model.policy.backbone.draws_eval_dropout == eval_attention_dropout
    observation_space = model.observation_space
    observation_space.seed(0)
    state = None
    for _ in range(6):  # the cache path refuses a backbone that draws dropout: acting recomputes the episode
        observation = observation_space.sample()
        _, state = model.predict(observation, state, deterministic=True)
    first, second = (model.predict(observation, state, deterministic=True)[0]["action"] for _ in range(2))
    assert np.array_equal(first, second) != eval_attention_dropout
    if eval_attention_dropout:
        with pytest.raises(RuntimeError, match="eval_attention_dropout"):
            first_steps = {key: value[:, 0] for key, value in state.history.as_tensors(model.device).items()}
            model.policy.backbone.step(first_steps, [], torch.zeros(1, dtype=torch.long))


@pytest.mark.parametrize("form", ["alpha", "log_alpha"])
def test_row20_temperature_loss_is_linear_in_alpha(form):
    """The authors' loss exp(log a) (H - H_target) has the gradient a (H - H_target) in log a; SB3's, H - H_target."""
    kwargs = {} if form == "alpha" else {"temperature_loss": "log_alpha"}
    model = AppleSAC("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL, **kwargs)
    assert model.preset.temperature_loss == form
    model.learn(96)
    with torch.no_grad():
        model.log_ent_coef.fill_(math.log(0.5))
    gradients = []
    model.ent_coef_optimizer.step = lambda: gradients.append(model.log_ent_coef.grad.clone())  # keep log a at 0.5
    model.n_critic_updates = model.preset.policy_delay - 1  # the next update has its actor round
    model.policy.set_training_mode(True)
    model._update(model.replay_buffer.sample(4))
    losses = model._train_stats["ent_coef_loss"]
    assert len(gradients) == len(losses) == model.preset.actor_steps_per_round
    for gradient, loss in zip(gradients, losses, strict=True):
        temperature = 0.5 if form == "alpha" else math.log(0.5)
        gap = float(loss) / temperature  # H - H_target of that step's actions
        expected = 0.5 * gap if form == "alpha" else gap
        assert float(gradient) == pytest.approx(expected, rel=1e-5)
    with pytest.raises(ValueError, match=r"temperature_loss must be one of \('alpha', 'log_alpha'\)"):
        AppleSAC("apple_envs/CircleSquare-v0", temperature_loss="alpha_squared", **SMALL)


def test_row24_targets_follow_the_online_networks_after_the_actor_steps_and_layer_norms_use_flax_eps():
    """The authors Polyak-average the target networks at the end of each gradient step, after its actor steps, so the
    target backbone takes in the actor's change of the shared backbone at once; their LayerNorms keep Flax's epsilon."""
    model = AppleSAC("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL)
    model.learn(96)
    policy = model.policy
    policy.set_training_mode(True)
    model.n_critic_updates = model.preset.policy_delay - 1  # the next update has its actor round
    target_before = _parameters(policy.backbone_target)
    before_actor: list[torch.Tensor] = []
    actor_steps = model._actor_steps

    def spy_actor_steps(batch, alpha):
        before_actor.extend(_parameters(policy.backbone))
        actor_steps(batch, alpha)

    model._actor_steps = spy_actor_steps
    model._update(model.replay_buffer.sample(4))
    assert before_actor and _changed(before_actor, policy.backbone)  # the actor steps moved the shared backbone
    # An actor step moves a weight by about its learning rate, so the two orders differ by about tau * 5e-5, near
    # float32's resolution: compare the distances to both candidates instead of one tolerance.
    after, other = 0.0, 0.0
    with torch.no_grad():
        for before, critic_stepped, online, target in zip(target_before, before_actor, policy.backbone.parameters(),
                                                       policy.backbone_target.parameters(), strict=True):
            after += float(((1 - model.tau) * before + model.tau * online - target).abs().sum())
            other += float(((1 - model.tau) * before + model.tau * critic_stepped - target).abs().sum())
    assert after < other / 10
    norms = [m for m in policy.modules() if isinstance(m, torch.nn.LayerNorm)]
    assert norms and all(norm.eps == 1e-6 for norm in norms)
