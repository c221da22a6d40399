"""Save and load round trips with randomized state, as SB3's tests/test_save_load.py does: every parameter, buffer
and optimizer state, the entropy temperature and the prediction of a fixed observation come back as they were."""

import json

import numpy as np
import pytest
import torch
from helpers import ALGORITHMS, SMALL
from stable_baselines3.common.callbacks import BaseCallback

import apple_envs  # noqa: F401
from sb3_apple import AppleCrossQ, ApplePPO, AppleRND, AppleSAC
from sb3_apple.common.callbacks import AtomicCheckpointCallback
from sb3_apple.common.vec_env import make_active_perception_vec_env


def _randomize(model) -> None:
    """Random weights, normalization statistics, optimizer moments and temperature: nothing left at its default."""
    generator = torch.Generator().manual_seed(123)
    policy = model.policy
    with torch.no_grad():
        for tensor in [*policy.parameters(), *(b for b in policy.buffers() if b.is_floating_point())]:
            tensor.copy_(torch.rand(tensor.shape, generator=generator) + 0.1)  # positive: valid running variances
        model.log_ent_coef.fill_(-1.234)
    for optimizer, parameters in ((policy.actor_optimizer, None), (policy.critic_optimizer, None),
                                  (model.ent_coef_optimizer, [model.log_ent_coef])):
        parameters = parameters or [p for group in optimizer.param_groups for p in group["params"]]
        optimizer.zero_grad()
        sum((p * torch.rand(p.shape, generator=generator)).sum() for p in parameters).backward()
        optimizer.step()  # Adam's step count and moments become non-trivial


def _assert_same_state(original, loaded) -> None:
    for name, tensor in original.policy.state_dict().items():
        torch.testing.assert_close(loaded.policy.state_dict()[name], tensor, rtol=0, atol=0, msg=name)
    for name in ("actor_optimizer", "critic_optimizer"):
        _assert_same_optimizer(getattr(original.policy, name), getattr(loaded.policy, name), name)
    _assert_same_optimizer(original.ent_coef_optimizer, loaded.ent_coef_optimizer, "ent_coef_optimizer")
    torch.testing.assert_close(loaded.log_ent_coef, original.log_ent_coef, rtol=0, atol=0)


def _assert_same_optimizer(original: torch.optim.Optimizer, loaded: torch.optim.Optimizer, name: str) -> None:
    before, after = original.state_dict(), loaded.state_dict()
    assert before["state"].keys() == after["state"].keys() and len(before["state"]) > 0, name
    for key, state in before["state"].items():
        for field, value in state.items():
            torch.testing.assert_close(torch.as_tensor(after["state"][key][field]), torch.as_tensor(value), rtol=0,
                                       atol=0, msg=f"{name} state {key} {field}")
    for group_before, group_after in zip(before["param_groups"], after["param_groups"], strict=True):
        assert {k: v for k, v in group_before.items() if k != "params"} == \
            {k: v for k, v in group_after.items() if k != "params"}, name


@pytest.mark.parametrize("algorithm", [AppleSAC, AppleCrossQ, AppleRND])
def test_a_randomized_model_comes_back_whole(algorithm, tmp_path):
    model = algorithm("apple_envs/CircleSquare-v0", **SMALL)
    _randomize(model)
    model.save(tmp_path / "model")
    loaded = algorithm.load(tmp_path / "model", env=model.env)
    _assert_same_state(model, loaded)
    # the same prediction and action for a fixed observation (no dropout, the mean action)
    observation = {key: np.asarray(value) for key, value in model.env.reset().items()}
    model.policy.set_training_mode(False)
    loaded.policy.set_training_mode(False)
    expected, _ = model.predict(observation, deterministic=True)
    actual, _ = loaded.predict(observation, deterministic=True)
    assert not np.allclose(expected["prediction"], 0.0)
    np.testing.assert_array_equal(actual["prediction"], expected["prediction"])
    if model.trains_actor:  # APPLE-RND's actions are random by design
        np.testing.assert_array_equal(actual["action"], expected["action"])


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_training_smoke_save_load_and_resume(algorithm, tmp_path):
    model = algorithm("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL)
    model.learn(160)
    assert model.n_critic_updates > 0 and model._n_updates == model.n_critic_updates
    values = model.logger.name_to_value
    for name in ("train/critic_loss", "train/actor_loss", "train/prediction_loss", "train/ent_coef", "train/entropy",
                 "train/utd"):
        assert name in values and np.isfinite(values[name]), name
    assert 160 <= model.num_timesteps <= 162 and model.replay_buffer.size() > 0  # counted with the reset steps

    model.save(tmp_path / "model")
    assert (tmp_path / "model.zip").exists() and not list(tmp_path.glob("*.tmp"))
    loaded = algorithm.load(tmp_path / "model", env=model.env)
    original, restored = model.policy.state_dict(), loaded.policy.state_dict()
    assert original.keys() == restored.keys()
    for name, tensor in original.items():
        torch.testing.assert_close(tensor, restored[name], msg=name)
    for key in ("step",):
        original = model.policy.critic_optimizer.state_dict()["state"][0][key]
        assert loaded.policy.critic_optimizer.state_dict()["state"][0][key] == original
    observation = model.env.reset()
    model.policy.set_training_mode(False)
    loaded.policy.set_training_mode(False)
    expected, _ = model.predict(observation, deterministic=True)
    actual, _ = loaded.predict(observation, deterministic=True)
    np.testing.assert_allclose(actual["action"], expected["action"], atol=1e-6)
    assert loaded.schedule_horizon == 5000 and loaded.n_critic_updates == model.n_critic_updates

    # resuming keeps the schedule: the UTD continues from where the run stopped
    loaded.replay_buffer = model.replay_buffer
    utd_before = loaded.current_utd()
    loaded.learn(32, reset_num_timesteps=False)
    assert 192 <= loaded.num_timesteps <= 194 and loaded.current_utd() > utd_before  # + reset steps
    assert loaded.n_critic_updates > model.n_critic_updates


@pytest.mark.slow
@pytest.mark.parametrize("failing", ["model", "replay_buffer", "manifest"])
def test_a_checkpoint_killed_at_any_write_point_leaves_the_previous_pair(tmp_path, monkeypatch, failing):
    from sb3_apple.common import callbacks
    from sb3_apple.common.buffers import EpisodeReplayBuffer
    from sb3_apple.common.callbacks import load_checkpoint, save_checkpoint

    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    model.learn(64)
    save_checkpoint(model, tmp_path / "ckpt", save_replay_buffer=True)
    first_step, first_size = model.num_timesteps, model.replay_buffer.size()
    model.learn(64, reset_num_timesteps=False)

    def killed(*args, **kwargs):
        raise KeyboardInterrupt("killed")

    target = {"model": (AppleCrossQ, "save"), "replay_buffer": (EpisodeReplayBuffer, "save"),
              "manifest": (callbacks.json, "dump")}[failing]
    monkeypatch.setattr(*target, killed)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(model, tmp_path / "ckpt", save_replay_buffer=True)
    monkeypatch.undo()
    resumed = load_checkpoint(AppleCrossQ, tmp_path / "ckpt")
    assert resumed.num_timesteps == first_step and resumed.replay_buffer.size() == first_size


def test_damaged_or_foreign_model_files_get_one_error_that_names_the_file(tmp_path):
    import zipfile

    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    model.save(tmp_path / "crossq")
    good = (tmp_path / "crossq.zip").read_bytes()
    with pytest.raises(ValueError, match=r"crossq.zip holds an AppleCrossQ model: load it with AppleCrossQ.load, not"):
        AppleSAC.load(tmp_path / "crossq")
    (tmp_path / "truncated.zip").write_bytes(good[: len(good) // 2])
    with pytest.raises(ValueError, match=r"truncated.zip is not a model file"):
        AppleCrossQ.load(tmp_path / "truncated.zip")
    with zipfile.ZipFile(tmp_path / "crossq.zip") as source, zipfile.ZipFile(tmp_path / "partial.zip", "w") as target:
        for name in source.namelist():
            if name != "policy.optimizer.pth" and not name.endswith("optimizer.pth"):
                target.writestr(name, source.read(name))
    with pytest.raises(ValueError, match=r"partial.zip could not be loaded as AppleCrossQ"):
        AppleCrossQ.load(tmp_path / "partial.zip")
    with zipfile.ZipFile(tmp_path / "crossq.zip") as source, zipfile.ZipFile(tmp_path / "bad_json.zip", "w") as target:
        for name in source.namelist():
            target.writestr(name, b"{not json" if name == "data" else source.read(name))
    with pytest.raises(ValueError, match=r"bad_json.zip is not a model file"):
        AppleCrossQ.load(tmp_path / "bad_json.zip")
    assert AppleCrossQ.load(tmp_path / "crossq").num_timesteps == 0


@pytest.mark.slow
@pytest.mark.parametrize("field", ["ep_info_buffer", "observation_space", "preset"])
def test_loading_a_crafted_model_file_runs_no_code_unless_trusted(tmp_path, field):
    import base64
    import zipfile

    import cloudpickle

    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    model.learn(80)
    model.save(tmp_path / "good")
    marker = tmp_path / "code_ran"

    class Payload:
        def __reduce__(self):
            return (marker.write_text, ("yes",))

    with zipfile.ZipFile(tmp_path / "good.zip") as source, zipfile.ZipFile(tmp_path / "crafted.zip", "w") as target:
        for name in source.namelist():
            content = source.read(name)
            if name == "data":
                data = json.loads(content)
                data[field] = {":serialized:": base64.b64encode(cloudpickle.dumps(Payload())).decode()}
                content = json.dumps(data).encode()
            target.writestr(name, content)
    refused = rf"crafted.zip: the field '{field}' needs \S+ to be unpickled, which could run code.*trusted=True"
    with pytest.raises(ValueError, match=refused):
        AppleCrossQ.load(tmp_path / "crafted.zip")
    assert not marker.exists()
    with pytest.raises(ValueError, match=rf"custom_objects=\{{'{field}'"):
        AppleCrossQ.load(tmp_path / "crafted.zip", env=model.get_env())
    assert not marker.exists()
    # The payload is real: SB3's own loading, which trusted=True restores, runs it.
    try:
        AppleCrossQ.load(tmp_path / "crafted.zip", trusted=True)
    except ValueError:
        pass  # a space or preset replaced by write_text's return value need not load, but the code has run
    assert marker.read_text() == "yes"
    # An honest file loads without unpickling a thing, every pickled field decoded by the allowlist.
    import stable_baselines3.common.save_util as save_util

    def refuse(*args, **kwargs):
        raise AssertionError("cloudpickle.loads was called")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(save_util.cloudpickle, "loads", refuse)
        loaded = AppleCrossQ.load(tmp_path / "good.zip")
    assert loaded.num_timesteps == 80 and loaded.observation_space == model.observation_space
    assert loaded.preset == model.preset and list(loaded.ep_info_buffer) == list(model.ep_info_buffer)


@pytest.mark.slow
def test_two_resumes_of_one_checkpoint_continue_alike(tmp_path):
    from sb3_apple.common.callbacks import load_checkpoint, save_checkpoint

    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    model.learn(96)
    save_checkpoint(model, tmp_path / "ckpt", save_replay_buffer=True)
    runs = []
    for draw in range(2):
        torch.manual_seed(draw)  # whatever the process drew in between must not matter
        np.random.seed(draw)
        resumed = load_checkpoint(AppleCrossQ, tmp_path / "ckpt")
        # fresh envs, as a restarted script has
        resumed.set_env(make_active_perception_vec_env("apple_envs/CircleSquare-v0", 2))
        resumed.learn(64, reset_num_timesteps=False)
        runs.append((resumed.replay_buffer.base_rewards.clone(), [p.detach().clone() for p in resumed.policy.parameters()]))
    torch.testing.assert_close(runs[0][0], runs[1][0], rtol=0, atol=0)  # the same episodes
    for first, second in zip(runs[0][1], runs[1][1], strict=False):
        torch.testing.assert_close(first, second, rtol=0, atol=0)  # the same updates


def test_load_restores_the_random_streams_of_the_saved_run(tmp_path):
    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    model.save(tmp_path / "model")
    expected = (torch.rand(3), np.random.rand(3))  # what the saved run would draw next
    AppleCrossQ.load(tmp_path / "model")  # SB3 reseeds with the run's seed while it loads; then the states return
    torch.testing.assert_close(torch.rand(3), expected[0])
    np.testing.assert_array_equal(np.random.rand(3), expected[1])


class _StopAt(BaseCallback):
    """Ends training at an env step, as a kill would (the checkpoint on disk is all that is left of the run)."""

    def __init__(self, step: int):
        super().__init__()
        self.step = step

    def _on_step(self) -> bool:
        return self.num_timesteps < self.step


@pytest.mark.slow
@pytest.mark.parametrize(
    "algorithm, kwargs",
    [(AppleCrossQ, SMALL), (ApplePPO, dict(n_envs=2, n_steps=20, batch_size=2, n_epochs=2, seed=0))],
    ids=["crossq", "ppo"],
)
def test_kill_and_resume_gives_the_curve_of_an_uninterrupted_run(tmp_path, algorithm, kwargs):
    from sb3_apple.common.callbacks import load_checkpoint

    off_policy = algorithm is AppleCrossQ

    def checkpoints(name):
        return AtomicCheckpointCallback(60, tmp_path / name / "ckpt", save_replay_buffer=off_policy)

    whole = algorithm("apple_envs/CircleSquare-v0", **kwargs)
    whole.learn(170, callback=checkpoints("whole"))
    algorithm("apple_envs/CircleSquare-v0", **kwargs).learn(170, callback=[checkpoints("killed"), _StopAt(120)])
    torch.manual_seed(1)  # what the restarted process draws before it resumes must not matter
    np.random.seed(1)
    resumed = load_checkpoint(algorithm, tmp_path / "killed" / "ckpt")
    # The first step after 60 at which both envs' episodes ended: 2 episodes x 2 envs x 17 counted steps.
    assert resumed.num_timesteps == 68
    resumed.set_env(make_active_perception_vec_env("apple_envs/CircleSquare-v0", 2))
    resumed.learn(170 - resumed.num_timesteps, reset_num_timesteps=False, callback=checkpoints("killed"))

    assert resumed.num_timesteps == whole.num_timesteps and resumed._n_updates == whole._n_updates > 0
    if off_policy:
        used = whole.replay_buffer._slots_used
        for name, tensor in whole.replay_buffer._storage().items():
            torch.testing.assert_close(resumed.replay_buffer._storage()[name][:used], tensor[:used], rtol=0, atol=0,
                                       msg=name)
    for (name, expected), actual in zip(whole.policy.state_dict().items(), resumed.policy.state_dict().values(),
                                        strict=True):
        torch.testing.assert_close(actual, expected, rtol=0, atol=0, msg=name)
    assert [e["accuracy"].tolist() for e in resumed.episode_metrics] == [e["accuracy"].tolist() for e in whole.episode_metrics]


@pytest.mark.slow
def test_a_resumed_run_hides_from_tensorboard_what_the_killed_process_logged_after_its_checkpoint(tmp_path):
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    from sb3_apple.common.callbacks import load_checkpoint

    model = AppleCrossQ("apple_envs/CircleSquare-v0", tensorboard_log=str(tmp_path / "tb"), **SMALL)
    # Checkpoint at 68, then logs up to 136 that a kill would leave behind.
    model.learn(136, callback=AtomicCheckpointCallback(60, tmp_path / "ckpt", save_replay_buffer=True), log_interval=1)
    resumed = load_checkpoint(AppleCrossQ, tmp_path / "ckpt", tensorboard_log=str(tmp_path / "tb"))
    resumed.set_env(make_active_perception_vec_env("apple_envs/CircleSquare-v0", 2))
    resumed.learn(68, reset_num_timesteps=False, log_interval=1)
    (run,) = (tmp_path / "tb").iterdir()  # the same run folder
    lives = []
    for file in sorted(run.iterdir()):
        events = list(EventFileLoader(str(file)).Load())
        starts = [e.step for e in events if e.HasField("session_log") and e.session_log.status == e.session_log.START]
        if events_logged := sorted({e.step for e in events if e.HasField("summary")}):
            lives.append((starts, events_logged))  # (SB3's first writer of the resumed run is closed unused)
    assert len(lives) == 2 and lives[0][0] == []
    assert lives[1][0] == [68]  # TensorBoard drops the first life's events from step 68 on
    assert max(lives[0][1]) > 68 and min(lives[1][1]) > 68
