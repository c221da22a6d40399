"""The ap_gym protocol, checked on every registered id."""

import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import apple_envs
from apple_envs import has_prediction

# Our ids in their namespace: an install with ap_gym gives the shared plain ids to ap_gym (apple_envs.registration).
ALL_IDS = [f"apple_envs/{env_id}" for env_id in apple_envs.all_env_ids()]
CIFAR_IDS = [env_id for env_id in ALL_IDS if env_id.startswith("apple_envs/CIFAR10")]


@pytest.fixture(params=ALL_IDS)
def env_id(request, cifar_dir):
    return request.param


def rollout_actions(env: gym.Env, steps: int, seed: int) -> list[dict]:
    space = env.action_space
    space.seed(seed)
    return [space.sample() for _ in range(steps)]


# A prediction action is unbounded (logits, a regression target), as in ap_gym: check_env would say so for every id.
@pytest.mark.filterwarnings("ignore:.*Box action space (minimum|maximum) value is -?infinity:UserWarning")
@pytest.mark.filterwarnings("ignore:.*recommend using a symmetric and normalized space:UserWarning")
def test_check_env(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    frame = env.unwrapped.render() if env.unwrapped.render_mode else None
    assert frame is None or (frame.ndim == 3 and frame.dtype == np.uint8)


def test_protocol_attributes(env_id):
    env = gym.make(env_id).unwrapped
    assert set(env.action_space.spaces) == {"action", "prediction"}
    assert env.inner_action_space is env.action_space["action"]
    assert env.prediction_space is env.action_space["prediction"]
    assert env.prediction_target_space is not None and env.loss_fn is not None
    assert "time_step" in env.observation_space.spaces


def test_reward_identity_and_torch_loss(env_id):
    env = gym.make(env_id).unwrapped
    env.reset(seed=3)
    env.action_space.seed(3)
    terminated = False
    while not terminated:
        action = env.action_space.sample()
        _, reward, terminated, truncated, info = env.step(action)
        assert not truncated
        target, loss = info["prediction"]["target"], info["prediction"]["loss"]
        assert reward == pytest.approx(info["base_reward"] - loss, abs=1e-9)
        expected = env.loss_fn.numpy(action["prediction"], target)
        assert loss == pytest.approx(float(expected), abs=1e-9)
        if has_prediction(env.prediction_space):
            torch_target = (
                {key: torch.as_tensor(value) for key, value in target.items()}
                if isinstance(target, dict)
                else torch.as_tensor(target)
            )
            torch_loss = env.loss_fn.torch(torch.as_tensor(action["prediction"]), torch_target)
            # float32 against float64: relative, since regression losses in the env's units can be large
            assert float(torch_loss) == pytest.approx(float(loss), rel=1e-5, abs=1e-6)
            assert "metrics" in info["prediction"]


def test_step_limit_and_time_step(env_id):
    env = gym.make(env_id).unwrapped
    observation, _ = env.reset(seed=0)
    step_limit = env.vector_env.unwrapped.step_limit
    assert observation["time_step"] == pytest.approx(-1.0)
    for t in range(1, step_limit + 1):
        observation, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert observation["time_step"] == pytest.approx(2 * t / step_limit - 1, abs=1e-6)
        assert terminated == (t == step_limit) and not truncated


def test_seeded_determinism(env_id):
    runs = []
    for _ in range(2):
        env = gym.make(env_id)
        observations = [env.reset(seed=11)[0]]
        rewards = []
        for action in rollout_actions(env, 20, seed=5):  # crosses one episode end for 16-step tasks
            observation, reward, terminated, _, _ = env.step(action)
            observations.append(observation)
            rewards.append(reward)
            if terminated:
                observations.append(env.reset()[0])
        runs.append((observations, rewards))
    (obs_a, rewards_a), (obs_b, rewards_b) = runs
    assert rewards_a == rewards_b
    for a, b in zip(obs_a, obs_b, strict=False):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    # Another seed starts other episodes (some tasks show nothing before the first touch, so compare the rollout).
    env = gym.make(env_id)
    other = [env.reset(seed=12)[0]] + [env.step(action)[0] for action in rollout_actions(env, 3, seed=5)]
    assert not all(np.array_equal(o[key], a[key]) for o, a in zip(other, obs_a, strict=False) for key in o)


@pytest.mark.parametrize("num_envs", [1, 3])
def test_make_vec_matches_single_envs(env_id, num_envs):
    step_limit = gym.make(env_id).unwrapped.vector_env.unwrapped.step_limit
    vector_env = gym.make_vec(env_id, num_envs=num_envs)
    assert vector_env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    singles = [gym.make(env_id) for _ in range(num_envs)]
    vector_obs, _ = vector_env.reset(seed=100)
    single_obs = [env.reset(seed=100 + i)[0] for i, env in enumerate(singles)]
    rng = np.random.default_rng(0)
    for step in range(step_limit + 3):  # one autoreset included
        for i, observation in enumerate(single_obs):
            for key in observation:
                np.testing.assert_allclose(vector_obs[key][i], observation[key], atol=1e-6, err_msg=f"{key} @ {step}")
        action = vector_env.action_space.sample()
        action["action"] = rng.uniform(-1, 1, size=action["action"].shape).astype(np.float32)
        vector_obs, vector_reward, vector_terminated, _, _vector_info = vector_env.step(action)
        if step == step_limit:
            # NEXT_STEP autoreset: the step after the last only starts the next episode and earns nothing
            np.testing.assert_array_equal(vector_reward, 0.0)
            np.testing.assert_array_equal(vector_obs["time_step"], -1.0)
            single_obs = [env.reset()[0] for env in singles]
            continue
        for i, env in enumerate(singles):
            single_action = {key: value[i] for key, value in action.items()}
            single_obs[i], reward, terminated, _, _ = env.step(single_action)
            assert reward == pytest.approx(vector_reward[i], abs=1e-6)
            assert terminated == vector_terminated[i]


def test_sparse_variant_weights_only_the_last_step():
    env = gym.make("apple_envs/CircleSquare-sparse-v0").unwrapped
    dense = gym.make("apple_envs/CircleSquare-v0").unwrapped
    env.reset(seed=1)
    dense.reset(seed=1)
    terminated = False
    while not terminated:
        action = env.action_space.sample()
        _, reward, terminated, _, info = env.step(action)
        _, _dense_reward, _, _, dense_info = dense.step(action)
        weight = info["prediction"]["target"]["weight"]
        assert weight == float(terminated)
        assert info["prediction"]["target"]["target"] == dense_info["prediction"]["target"]
        assert reward == pytest.approx(info["base_reward"] - weight * dense_info["prediction"]["loss"], abs=1e-9)
        assert info["prediction"]["metrics"] == dense_info["prediction"]["metrics"]
    assert env.prediction_target_space["weight"].shape == ()


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("action", np.array([np.nan, 0.0], dtype=np.float32), "'action'.*NaN"),
        ("prediction", np.array([0.0, np.inf], dtype=np.float32), "'prediction'.*NaN or inf"),
        ("action", np.zeros(3, dtype=np.float32), r"'action'.*has shape \((1, )?3,?\).*expects \((1, )?2,?\)"),
        ("prediction", np.zeros((1, 2), dtype=np.float32), r"'prediction'.*has shape \((1, )?1, 2\)"),
        ("action", "left", "'action'.*cannot be read"),
    ],
)
def test_bad_input_raises_value_error_naming_the_key(key, value, message):
    for env in (gym.make("apple_envs/CircleSquare-v0").unwrapped,
                gym.make_vec("apple_envs/CircleSquare-v0", num_envs=1)):
        env.reset(seed=0)
        action = {"action": np.zeros((2,), np.float32), "prediction": np.zeros((2,), np.float32)}
        if isinstance(env, gym.vector.VectorEnv):
            action = {k: v[None] for k, v in action.items()}
            value = np.asarray(value)[None] if not isinstance(value, str) else value
        action[key] = value
        with pytest.raises(ValueError, match=message):
            env.step(action)
    with pytest.raises(ValueError, match="'action' and 'prediction'"):
        gym.make("apple_envs/CircleSquare-v0").unwrapped.step(np.zeros(2))


@pytest.mark.parametrize("env_id", ["TactileMNISTVolume-v0", "Toolbox-v0"])
def test_a_finite_prediction_whose_loss_overflows_a_float32_reward_is_refused(env_id):
    env = gym.make_vec(env_id, num_envs=1)
    env.reset(seed=0)
    action = env.action_space.sample()
    action["prediction"] = np.full_like(action["prediction"], 1e10)  # a squared error of 1e20: a finite reward
    _, reward, *_ = env.step(action)
    assert np.isfinite(reward).all()
    action["prediction"] = np.full_like(action["prediction"], 1e30)
    with pytest.raises(ValueError, match=r"beyond what a float32 reward can hold.*diverged"):
        env.step(action)


def test_out_of_range_action_is_clipped():
    env = gym.make("apple_envs/CircleSquare-v0").unwrapped
    observation, _ = env.reset(seed=0)
    start = observation["glimpse_pos"].copy()
    _, _reward, _, _, info = env.step({"action": np.array([5.0, 0.0], np.float32), "prediction": np.zeros(2, np.float32)})
    # clipped to (1, 0): a move of 0.2 along x (unless the border stops it) and a penalty of 1e-3 * 1
    assert info["base_reward"] == pytest.approx(-1e-3)
    moved = env.vector_env.positions[0] - start
    assert moved[1] == pytest.approx(0.0, abs=1e-6) and moved[0] == pytest.approx(min(0.2, 1 - start[0]), abs=1e-6)


def _installed_non_editable() -> bool:
    """A `pip install .` of this project (an editable install has no .pth hook; a bare checkout none at all)."""
    for distribution in metadata.distributions(name="sb3-apple"):
        direct_url = distribution.read_text("direct_url.json")
        if direct_url:
            return not json.loads(direct_url).get("dir_info", {}).get("editable", False)
    return False


@pytest.mark.skipif(not _installed_non_editable(), reason="the .pth hook is installed by a regular `pip install .`")
def test_gym_make_works_without_importing_apple_envs():
    code = "import gymnasium as gym; env = gym.make('CircleSquare-v0'); print(type(env.unwrapped).__module__)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "apple_envs.core"


@pytest.mark.parametrize(
    "code",
    [
        # the .pth hook's module, after a lookup that imports nothing (which used to use the one-shot hook up)
        "import _apple_envs_autoregister, importlib.util; importlib.util.find_spec('gymnasium'); "
        "import gymnasium as gym; env = gym.make('CircleSquare-v0')",
        # gymnasium's own routes, which need no hook
        "import gymnasium as gym; env = gym.make('apple_envs:CircleSquare-v0')",
        "import gymnasium as gym, apple_envs; gym.register_envs(apple_envs); env = gym.make('CircleSquare-v0')",
    ],
)
def test_every_documented_registration_route_makes_our_env(code):
    root = Path(__file__).resolve().parents[1]
    environment = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-c", code + "; print(type(env.unwrapped).__module__)"],
                            capture_output=True, text=True, env=environment, cwd=root, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "apple_envs.core"


def test_reset_mask_resets_only_the_masked_envs():
    env = gym.make_vec("apple_envs/CircleSquare-v0", num_envs=3)
    observation, _ = env.reset(seed=0)
    for _ in range(4):
        observation, *_ = env.step(env.action_space.sample())
    mask = np.array([False, True, False])
    after, _ = env.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(after["time_step"][mask], -1.0)
    np.testing.assert_array_equal(after["time_step"][~mask], observation["time_step"][~mask])
    np.testing.assert_array_equal(after["glimpse"][~mask], observation["glimpse"][~mask])


def test_active_perception_wrapper_gives_a_plain_env_the_protocol():
    from gymnasium.wrappers import TransformObservation

    from apple_envs import ActivePerceptionWrapper, CrossEntropyLoss

    pendulum = gym.make("Pendulum-v1")
    masked = TransformObservation(pendulum, lambda o: o[:2], gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
    env = ActivePerceptionWrapper(masked)
    check_env(env, skip_render_check=True)
    observation, _ = env.reset(seed=0)
    assert set(observation) == {"observation", "time_step"} and observation["time_step"] == -1.0
    observation, reward, _, _truncated, info = env.step({"action": np.array([0.5], np.float32), "prediction": ()})
    assert reward == info["base_reward"] and info["prediction"]["loss"] == 0.0
    assert observation["time_step"] == pytest.approx(2 / 200 - 1)
    assert not has_prediction(env.prediction_space)

    # with a label: "is the pendulum in the upper half?", read from the underlying state
    labelled = ActivePerceptionWrapper(
        gym.make("Pendulum-v1"),
        target_fn=lambda e: np.int64(np.cos(e.unwrapped.state[0]) > 0),
        prediction_space=gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
        prediction_target_space=gym.spaces.Discrete(2),
        loss_fn=CrossEntropyLoss(2),
    )
    labelled.reset(seed=0)
    _, reward, _, _, info = labelled.step({"action": np.zeros(1, np.float32), "prediction": np.array([5.0, -5.0])})
    assert reward == pytest.approx(info["base_reward"] - info["prediction"]["loss"])
    assert info["prediction"]["metrics"]["accuracy"] == float(info["prediction"]["target"] == 0)
    with pytest.raises(ValueError, match="prediction_space"):
        ActivePerceptionWrapper(gym.make("Pendulum-v1"), target_fn=lambda e: 0)


class CoinEnv(apple_envs.ActivePerceptionEnv):
    """A single env written on ActivePerceptionEnv: guess a hidden coin from noisy looks at it."""

    def __init__(self):
        self.action_space = apple_envs.ActivePerceptionActionSpace(
            gym.spaces.Box(-1, 1, (1,), np.float32), gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        )
        self.observation_space = gym.spaces.Dict(
            {"look": gym.spaces.Box(-np.inf, np.inf, (1,), np.float32), "time_step": gym.spaces.Box(-1, 1, (), np.float32)}
        )
        self.prediction_target_space = gym.spaces.Discrete(2)
        self.loss_fn = apple_envs.CrossEntropyLoss(2)

    def _observation(self):
        look = np.array([self.coin + self.np_random.normal(0, 1.0)], np.float32)
        return {"look": look, "time_step": np.array(self.t / 4 - 1, np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.coin, self.t = int(self.np_random.integers(2)), 0
        return self._observation(), {}

    def _step(self, action, prediction):
        self.t += 1
        return self._observation(), -1e-3 * float(np.sum(action**2)), self.t >= 8, False, {}, np.int64(self.coin)


def test_a_single_env_written_on_active_perception_env():
    env = CoinEnv()
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    _, reward, _, _, info = env.step({"action": np.array([0.5], np.float32), "prediction": np.array([1.0, -1.0])})
    assert reward == pytest.approx(info["base_reward"] - info["prediction"]["loss"])
    assert info["prediction"]["loss"] == pytest.approx(float(env.loss_fn.numpy(np.array([1.0, -1.0]), env.coin)))
    with pytest.raises(ValueError, match=r"'prediction'.*NaN"):
        env.step({"action": np.zeros(1, np.float32), "prediction": np.array([np.nan, 0.0])})


def test_one_version_for_both_packages_and_the_distribution():
    import sb3_apple

    assert sb3_apple.__version__ == apple_envs.__version__
    assert metadata.version("sb3-apple") == apple_envs.__version__
