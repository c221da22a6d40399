"""The reliability audit in a fast form: every registered id under random and malformed actions.

Each id must step through random actions with observations inside its space and finite rewards, and every malformed
action must raise a ``ValueError`` that names the part of the action at fault (or, for an out-of-range inner action,
be clipped); nothing may hang, crash with another exception, or leak a NaN.
"""

import gymnasium as gym
import numpy as np
import pytest

import apple_envs
from apple_envs.fuzz import malformed_actions

# CIFAR-10 needs its binary files (tested with written files in test_glimpse_envs.py).
FUZZED_IDS = [env_id for env_id in apple_envs.all_env_ids() if not env_id.startswith("CIFAR10")]
RANDOM_STEPS = 40


@pytest.mark.slow
@pytest.mark.parametrize("env_id", FUZZED_IDS)
def test_random_and_malformed_actions(env_id):
    env = gym.make_vec(env_id, num_envs=2)
    env.action_space.seed(0)
    observation, _ = env.reset(seed=0)
    for _ in range(RANDOM_STEPS):
        action = env.action_space.sample()
        action["action"] = action["action"] * 3.0  # out of range: clipped, never an error
        observation, reward, _terminated, _truncated, info = env.step(action)
        assert env.observation_space.contains(observation), f"{env_id}: observation outside its space"
        assert np.all(np.isfinite(reward)), f"{env_id}: non-finite reward {reward}"
        for metric, values in info["prediction"]["metrics"].items():
            assert np.all(np.isfinite(values)), f"{env_id}: non-finite metric {metric}"
    for action, message in malformed_actions(env):
        with pytest.raises(ValueError, match=message):
            env.step(action)
    env.close()
