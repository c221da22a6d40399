"""Our CircleSquare against the public ap_gym one (with the `apgym` extra installed)."""

import gymnasium as gym
import numpy as np
import pytest


@pytest.fixture
def ap_gym_env(restore_gym_registry):
    ap_gym = pytest.importorskip("ap_gym")
    ap_gym.register_envs()  # another test may have restored the registry to before ap_gym's import
    return ap_gym, gym.make("CircleSquare-v0").unwrapped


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


_IMPORT_BOTH = """
import warnings
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as caught:
    import {first}, {second}
    import gymnasium as gym
print(sum("Overriding environment" in str(w.message) for w in caught),
      sum(type(w.message).__name__ == "ApGymIdsWarning" for w in caught),
      gym.spec("CircleSquare-v0").entry_point, gym.spec("CIFAR10-test-sparse-v0").entry_point,
      gym.spec("apple_envs/CircleSquare-v0").entry_point, gym.spec("TactileMNIST-v0").entry_point)
"""


def _stand_in_ap_gym(tmp_path):
    """An environment with a stand-in for ap_gym installed (CI does not install it): on import it registers its plain
    ids, as ap_gym does."""
    import os
    from pathlib import Path

    from apple_envs.registration import AP_GYM_IDS, sparse_id

    package = tmp_path / "ap_gym"
    package.mkdir()
    ids = sorted(AP_GYM_IDS | {sparse_id(env_id) for env_id in AP_GYM_IDS})
    (package / "__init__.py").write_text(
        "import gymnasium as gym\n"
        f"for env_id in {ids!r}:\n"
        "    gym.register(id=env_id, entry_point='ap_gym:make')\n"
    )
    repository = Path(__file__).resolve().parents[1]
    return {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{repository}", "OMP_NUM_THREADS": "1"}


@pytest.mark.parametrize("first, second", [("apple_envs", "ap_gym"), ("ap_gym", "apple_envs")])
def test_with_ap_gym_installed_both_import_orders_override_nothing_and_agree(tmp_path, first, second):
    import subprocess
    import sys

    output = subprocess.run([sys.executable, "-c", _IMPORT_BOTH.format(first=first, second=second)],
                            env=_stand_in_ap_gym(tmp_path), capture_output=True, text=True, check=True).stdout.split()
    assert output == ["0", "1", "ap_gym:make", "ap_gym:make", "apple_envs.registration:make_env",
                      "apple_envs.registration:make_env"]


_README_BESIDE_AP_GYM = """
import warnings
warnings.simplefilter("error")  # not one warning while ap_gym is not imported
import gymnasium as gym
from sb3_apple import AppleCrossQ
env = gym.make("CircleSquare-v0")
env.reset(seed=0)
env.step(env.action_space.sample())
AppleCrossQ("CircleSquare-v0", n_envs=2, learning_starts=32, batch_size=2, seed=0).learn(48)
print(gym.spec("CircleSquare-v0").entry_point)
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as caught:
    import ap_gym
print(gym.spec("CircleSquare-v0").entry_point, [type(w.message).__name__ for w in caught])
"""


def test_the_readme_examples_and_the_quickstart_run_where_ap_gym_is_installed(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    environment = _stand_in_ap_gym(tmp_path)
    output = subprocess.run([sys.executable, "-c", _README_BESIDE_AP_GYM], env=environment, capture_output=True,
                            text=True, timeout=300)
    assert output.returncode == 0, output.stderr[-3000:]
    lines = output.stdout.strip().splitlines()
    assert lines[-2] == "apple_envs.registration:make_env"  # ours while ap_gym is not imported
    assert lines[-1] == "ap_gym:make ['ApGymIdsWarning']"  # ap_gym's once it is, said once, nothing overridden
    quickstart = Path(__file__).resolve().parents[1] / "examples" / "quickstart.py"
    result = subprocess.run([sys.executable, str(quickstart), "--steps", "48", "--eval-episodes", "2", "--out",
                             str(tmp_path / "run")], env=environment, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "final accuracy" in result.stdout, result.stderr[-3000:]
