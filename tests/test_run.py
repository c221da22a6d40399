"""AppleSAC and AppleCrossQ end to end: the rewards they learn from, acting with history, training on every kind of
env, and the errors and settings a user meets (as SB3's tests/test_run.py)."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from helpers import ALGORITHMS, SMALL, assert_trained, snapshot
from stable_baselines3.common.callbacks import BaseCallback

import apple_envs  # noqa: F401
from sb3_apple import AppleCrossQ, AppleSAC
from sb3_apple.common.base import NonFiniteLossError


class RecordRewards(BaseCallback):
    """Keeps the env's own (loss-augmented) rewards of every finished episode, keyed by its base rewards."""

    def __init__(self):
        super().__init__()
        self.running, self.episodes = None, {}

    def _on_step(self) -> bool:
        rewards, infos, dones = self.locals["rewards"], self.locals["infos"], self.locals["dones"]
        if self.running is None:
            self.running = [[] for _ in infos]
        for i, info in enumerate(infos):
            self.running[i].append((info["base_reward"], rewards[i]))
            if dones[i]:
                base, reward = zip(*self.running[i], strict=False)
                self.episodes[np.float32(base).tobytes()] = np.array(reward)
                self.running[i] = []
        return True


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_the_learners_reward_equals_the_env_reward_while_the_networks_are_those_that_acted(algorithm):
    """The learner's ``loss_augmented_rewards`` scores the prediction made at o_t against the label of step t, as
    the env did: before any update, it gives back every reward the env paid (tests/test_update.py checks it after
    the prediction head has moved)."""
    model = algorithm("apple_envs/CircleSquare-v0", **{**SMALL, "learning_starts": 10_000})
    recorder = RecordRewards()
    model.learn(128, callback=recorder)  # no update yet: the networks are those that acted
    model.policy.set_training_mode(False)  # acting ran without dropout
    batch = model.replay_buffer.sample(32)
    with torch.no_grad():
        states = model.policy.backbone(batch.observations)[:, :-1]
        recomputed = model.loss_augmented_rewards(model.policy.prediction_head(states), batch)
    for i in range(len(recomputed)):
        env_reward = recorder.episodes[batch.base_rewards[i].numpy().astype(np.float32).tobytes()]
        np.testing.assert_allclose(recomputed[i].numpy(), env_reward, atol=1e-5)


def test_predict_with_state_matches_the_batched_backbone():
    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    model.policy.set_training_mode(False)
    env = model.env
    observation, state = env.reset(), None
    history, predictions = [], []
    for _ in range(6):
        history.append(observation)
        action, state = model.predict(observation, state, deterministic=True)
        predictions.append(action["prediction"])
        observation, *_ = env.step(action)
    sequences = {key: torch.as_tensor(np.stack([o[key] for o in history], axis=1)) for key in history[0]}
    with torch.no_grad():
        batched = model.policy.prediction_head(model.policy.backbone(sequences)).numpy()
    np.testing.assert_allclose(np.stack(predictions, axis=1), batched, atol=1e-5)
    # a single (unbatched) observation works as well, and episode_start drops the history
    single, _ = model.predict({key: value[0] for key, value in history[0].items()}, deterministic=True)
    assert single["action"].shape == (2,) and single["prediction"].shape == (2,)
    restarted, _ = model.predict(history[0], state, episode_start=np.ones(2, bool), deterministic=True)
    np.testing.assert_allclose(restarted["prediction"], predictions[0], atol=1e-5)


def test_nan_loss_stops_training_with_a_named_error():
    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    model.learn(64)
    model.replay_buffer.base_rewards.fill_(float("nan"))  # a corrupt reward poisons the critic target
    with pytest.raises(NonFiniteLossError, match="train/critic_loss became nan at env step"):
        model.learn(64, reset_num_timesteps=False)


@pytest.mark.slow
def test_sparse_env_trains_and_uses_the_weights():
    model = AppleCrossQ("apple_envs/CircleSquare-sparse-v0", **SMALL)
    assert model.target_layout.weighted
    model.learn(96)
    weights = model.replay_buffer.weights[model.replay_buffer.lengths > 0]
    assert torch.all(weights[:, -1] == 1) and torch.all(weights[:, :-1] == 0)


@pytest.mark.slow
def test_no_prediction_env_trains():
    model = AppleCrossQ("apple_envs/CircleSquareHideAndSeekNoPrediction-v0", **SMALL)
    assert model.target_layout.prediction_dim == 0
    model.learn(96)
    assert model.logger.name_to_value["train/prediction_loss"] == 0.0


def test_ap_gym_circle_square_trains(restore_gym_registry):
    ap_gym = pytest.importorskip("ap_gym")
    ap_gym.register_envs()  # another test may have restored the registry to before ap_gym's import
    env = ap_gym.make_vec("apple_envs/CircleSquare-v0", num_envs=2)
    assert type(env.unwrapped).__module__.startswith("ap_gym")
    model = AppleCrossQ(env, **{key: value for key, value in SMALL.items() if key != "n_envs"})
    before = snapshot(model)
    model.learn(96)
    assert_trained(model, before)
    # ap_gym reports no metrics of its own; the adapter computes accuracy so that logging works the same
    assert "accuracy" in model.episode_metrics[-1]


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_vision_preset_trains_on_tactile_mnist(algorithm, tmp_path):
    model = algorithm("TactileMNIST-v0", schedule_horizon=5_000_000, buffer_size=4096, **SMALL)
    assert model.policy.backbone.encoder.has_vision
    assert model.preset.critic_norm == ("batch_renorm" if algorithm is AppleSAC else "batch_norm")
    assert model.preset.lr_schedule == ("cosine" if algorithm is AppleSAC else "constant")
    before = snapshot(model)
    model.learn(96)
    assert_trained(model, before)
    assert model.replay_buffer.observations["sensor_img"].dtype == torch.uint8
    model.save(tmp_path / "tactile")
    loaded = algorithm.load(tmp_path / "tactile")
    test_env = gym.make("TactileMNIST-test-v0")
    observation, _ = test_env.reset(seed=0)
    action, _state = loaded.predict(observation, deterministic=True)
    assert test_env.action_space.contains(action)


@pytest.mark.slow
def test_memory_crossq_trains_a_plain_pomdp_through_the_wrapper():
    import gymnasium as gym
    from gymnasium.wrappers import TransformObservation

    from apple_envs import ActivePerceptionWrapper

    # Pendulum without its angular velocity: a POMDP that needs memory
    masked = TransformObservation(
        gym.make("Pendulum-v1"), lambda o: o[:2], gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    )
    model = AppleCrossQ(
        ActivePerceptionWrapper(masked), learning_starts=64, batch_size=2, seed=0, schedule_horizon=100_000
    )
    assert model.target_layout.prediction_dim == 0 and model.max_episode_steps == 200
    before = snapshot(model)
    del before["prediction_head"]  # nothing to predict
    model.learn(240)  # the first episode ends at step 200; training waits for it
    assert_trained(model, before)
    assert model.replay_buffer.num_episodes == 1


def test_learn_sets_the_documented_cpu_thread_count_and_none_leaves_it():
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        model = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=1, seed=0, learning_starts=10_000, device="cpu")
        model.learn(20)
        assert torch.get_num_threads() == 1  # the default
        torch.set_num_threads(2)
        AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=1, seed=0, learning_starts=10_000, device="cpu",
                    torch_threads=None).learn(20)
        assert torch.get_num_threads() == 2
        with pytest.raises(ValueError, match="torch_threads"):
            AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=1, torch_threads=0)
    finally:
        torch.set_num_threads(previous)


def test_predict_says_what_is_wrong_with_an_observation():
    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    observation = {key: space.sample() for key, space in model.observation_space.spaces.items()}
    batch = {key: np.stack([value, value]) for key, value in observation.items()}
    assert model.predict(observation)[0]["action"].shape == (2,)
    assert model.predict(batch)[0]["action"].shape == (2, 2)
    cases = [
        (np.zeros(5), "takes a dict observation"),
        ({k: v for k, v in observation.items() if k != "time_step"}, r"missing \['time_step'\]"),
        ({**observation, "extra": np.zeros(1)}, r"unexpected \['extra'\]"),
        ({**observation, "glimpse": np.zeros((3, 3, 1))}, r"'glimpse' has shape \(3, 3, 1\); expected \(5, 5, 1\)"),
        ({key: value[None, None] for key, value in observation.items()}, "expected .* or \\(batch,"),
        ({**batch, "time_step": observation["time_step"]}, "disagree about the batch"),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            model.predict(bad)
    _, state = model.predict(batch)
    with pytest.raises(ValueError, match="tracks 2 episodes, but the observation is a batch of 1"):
        model.predict(observation, state)


def test_sb3_hyperparameter_attributes_take_effect_or_refuse():
    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    model.policy_delay = 7
    assert model.preset.policy_delay == 7 and model.policy_delay == 7
    model.learn(64)
    model.policy.set_training_mode(True)
    model._train_stats, model.n_critic_updates = {}, 0
    for _ in range(14):
        model._update(model.replay_buffer.sample(4))
    # actor rounds after critic updates 7 and 14, two actor steps each
    assert len(model._train_stats["critic_loss"]) == 14 and len(model._train_stats["actor_loss"]) == 4
    with pytest.raises(ValueError, match="policy_delay"):
        model.policy_delay = 0
    sac = AppleSAC("apple_envs/CircleSquare-v0", **SMALL)
    assert sac.ent_coef == "auto" and sac.target_update_interval == 1
    with pytest.raises(ValueError, match="learns its entropy temperature"):
        sac.ent_coef = 0.1
    with pytest.raises(ValueError, match="target_update_interval=2 is not supported"):
        sac.target_update_interval = 2
