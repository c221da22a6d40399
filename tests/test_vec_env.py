"""The env adapter: which envs it takes, how it resets them, and what it refuses."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from helpers import assert_trained, snapshot

import apple_envs  # noqa: F401
from sb3_apple import AppleCrossQ
from sb3_apple.common.vec_env import make_active_perception_vec_env


def test_discrete_actions_are_refused_with_that_reason():
    with pytest.raises(TypeError, match="Discrete actions are not supported"):
        AppleCrossQ("CartPole-v1")


@pytest.mark.slow  # trains twice
def test_gymnasium_async_vector_envs_train_like_their_sync_twin():
    buffers, weights = {}, {}
    for mode in ("sync", "async"):
        env = gym.make_vec("apple_envs/CircleSquare-v0", num_envs=2, vectorization_mode=mode)
        model = AppleCrossQ(env, learning_starts=64, batch_size=4, seed=0)
        before = snapshot(model)
        model.learn(128)
        assert_trained(model, before)
        buffers[mode], weights[mode] = model.replay_buffer, model.policy.state_dict()
        env.close()
    assert buffers["async"].num_episodes == buffers["sync"].num_episodes > 0
    for name, tensor in buffers["sync"]._storage().items():
        torch.testing.assert_close(buffers["async"]._storage()[name], tensor, msg=name)
    for name, tensor in weights["sync"].items():  # the same episodes gave the same updates
        torch.testing.assert_close(weights["async"][name], tensor, msg=name)


def test_adapter_resets_finished_envs_and_reports_targets():
    env = make_active_perception_vec_env("apple_envs/CircleSquare-sparse-v0", 2)
    observation = env.reset()
    for step in range(16):
        action = {"action": np.zeros((2, 2), np.float32), "prediction": np.zeros((2, 2), np.float32)}
        observation, _reward, dones, infos = env.step(action)
        assert infos[0]["weight"] == float(step == 15)
    assert dones.all() and np.all(observation["time_step"] == -1.0)
    assert infos[0]["terminal_observation"]["time_step"] == 1.0
    assert infos[0]["episode"]["l"] == 16
    assert env.target_layout.weighted and env.max_episode_steps == 16


def test_plain_env_is_rejected_with_a_clear_error():
    with pytest.raises(TypeError, match=r"not an active-perception env.*Dict\(action=..., prediction=...\)"):
        make_active_perception_vec_env("Pendulum-v1", 1)


def test_adapter_accepts_single_envs_and_sb3_dummy_vec_envs():
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    single = make_active_perception_vec_env(gym.make("apple_envs/CircleSquare-v0"))
    dummy = make_active_perception_vec_env(DummyVecEnv([lambda: gym.make("apple_envs/CircleSquare-v0")] * 2))
    for env in (single, dummy):
        assert env.max_episode_steps == 16 and env.action_space.shape == (2,)
        env.reset()
        n = env.num_envs
        _, _, _, infos = env.step({"action": np.zeros((n, 2), np.float32), "prediction": np.zeros((n, 2), np.float32)})
        assert set(infos[0]) >= {"base_reward", "target", "weight", "metrics"}
    assert dummy.num_envs == 2
    with pytest.raises(TypeError, match="other processes"):
        make_active_perception_vec_env(SubprocVecEnv.__new__(SubprocVecEnv))
