"""Our CircleSquare against the public ap_gym one (with the `apgym` extra installed)."""

import gymnasium as gym
import numpy as np
import pytest


@pytest.fixture(scope="module")
def ap_gym_env():
    saved_registry = dict(gym.registry)
    ap_gym = pytest.importorskip("ap_gym")
    try:
        yield ap_gym, gym.make("CircleSquare-v0").unwrapped
    finally:
        # ap_gym re-registers plain ids that the rest of the suite expects to be ours
        gym.registry.clear()
        gym.registry.update(saved_registry)


def _layout(value):
    if isinstance(value, dict):
        return {key: _layout(item) for key, item in value.items()}
    array = np.asarray(value)
    return (array.shape, array.dtype.kind)


def test_circle_square_matches_ap_gym(ap_gym_env):
    _ap_gym, theirs = ap_gym_env
    ours = gym.make("apple_envs/CircleSquare-v0").unwrapped
    assert set(ours.observation_space.spaces) == set(theirs.observation_space.spaces)
    for key, space in theirs.observation_space.spaces.items():
        assert ours.observation_space[key].shape == space.shape and ours.observation_space[key].dtype == space.dtype
    assert set(ours.action_space.spaces) == set(theirs.action_space.spaces) == {"action", "prediction"}
    for key in ("action", "prediction"):
        assert ours.action_space[key].shape == theirs.action_space[key].shape
    assert ours.prediction_target_space == theirs.prediction_target_space

    our_obs, _ = ours.reset(seed=0)
    their_obs, _ = theirs.reset(seed=0)
    action = {"action": np.array([0.3, -0.4], np.float32), "prediction": np.array([0.2, -0.1], np.float32)}
    for _ in range(16):
        our_start, their_start = our_obs["glimpse_pos"], their_obs["glimpse_pos"]
        our_obs, _, our_terminated, _, our_info = ours.step(action)
        their_obs, _, their_terminated, _, their_info = theirs.step(action)
        assert our_terminated == their_terminated
        assert our_obs["time_step"] == pytest.approx(float(their_obs["time_step"]))
        # both move 0.2 * action in normalized coordinates, except where the border clips the move
        for start, observation in ((our_start, our_obs), (their_start, their_obs)):
            if np.all(np.abs(observation["glimpse_pos"]) < 1):
                np.testing.assert_allclose(observation["glimpse_pos"] - start, [0.06, -0.08], atol=1e-6)
        assert our_info["base_reward"] == pytest.approx(float(their_info["base_reward"]), rel=1e-5)
        for key in ("base_reward", "prediction"):
            assert key in their_info and key in our_info
        assert set(their_info["prediction"]) <= set(our_info["prediction"])
        assert _layout(our_info["prediction"]["target"])[0] == _layout(their_info["prediction"]["target"])[0]
        # the same normalized cross-entropy for the same prediction and label
        label = np.asarray(their_info["prediction"]["target"])
        assert ours.loss_fn.numpy(action["prediction"], label) == pytest.approx(
            float(theirs.loss_fn(action["prediction"], label)), rel=1e-6
        )
    assert our_terminated
