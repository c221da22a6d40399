"""Callbacks: evaluation, checkpoints, the progress report, and the logged metrics."""

import json

import pytest
import torch
from helpers import SMALL

import apple_envs  # noqa: F401
from sb3_apple import AppleCrossQ
from sb3_apple.common.callbacks import AppleEvalCallback, AtomicCheckpointCallback
from sb3_apple.common.evaluation import evaluate_active_perception, evaluation_env_id
from sb3_apple.common.vec_env import make_active_perception_vec_env


def test_eval_and_checkpoint_callbacks(tmp_path):
    assert evaluation_env_id("CIFAR10-v0") == "CIFAR10-test-v0"
    assert evaluation_env_id("CircleSquare-v0") == "CircleSquare-v0"
    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    evaluation = AppleEvalCallback("apple_envs/CircleSquare-v0", eval_freq=32, num_episodes=4, n_envs=2,
                                   log_path=tmp_path / "e.csv")
    checkpoint = AtomicCheckpointCallback(32, tmp_path / "ckpt", save_replay_buffer=True)
    model.learn(64, callback=[evaluation, checkpoint])
    rows = (tmp_path / "e.csv").read_text().splitlines()
    assert rows[0].startswith("step,accuracy_final,accuracy_avg") and len(rows) == 3
    assert 0.0 <= evaluation.last_results["accuracy_final"] <= 1.0
    assert "accuracy_glance_15" in evaluation.last_results
    manifest = json.loads((tmp_path / "ckpt.json").read_text())
    assert manifest["step"] == model.num_timesteps and manifest["model"] == f"ckpt-{model.num_timesteps}.zip"
    # the latest pair only: the first checkpoint's files were removed after the second manifest was in place
    assert sorted(p.name for p in tmp_path.glob("ckpt*")) == sorted(
        ["ckpt.json", manifest["model"], manifest["replay_buffer"]]
    )
    assert not list(tmp_path.glob("*.tmp"))


def test_evaluation_reports_the_base_return_without_the_loss():
    model = AppleCrossQ("apple_envs/CircleSquareHideAndSeek-v0", **SMALL)
    results = evaluate_active_perception(model, make_active_perception_vec_env("apple_envs/CircleSquareHideAndSeek-v0", 2), 4)
    # return = base return - summed prediction losses, and cross-entropies are positive. (No lower bound: an untrained
    # predictor can be confidently right on all episodes of a class it happens to favour.)
    assert results["return"] < results["base_return"]
    assert results["base_return"] - results["return"] < 32 * 20  # 32 steps of a normalized cross-entropy


@pytest.mark.slow
def test_logged_metrics(tmp_path):
    from stable_baselines3.common.logger import configure

    model = AppleCrossQ("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(160, log_interval=1)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for column in ("rollout/accuracy_final", "rollout/accuracy_avg", "rollout/accuracy_glance_15",
                   "rollout/correct_label_prob_final", "rollout/ep_rew_mean", "train/critic_loss",
                   "train/prediction_loss", "train/ent_coef", "train/utd", "time/updates_per_s", "time/fps"):
        assert column in header, column


def test_evaluations_are_seeded_from_the_run_seed_and_leave_the_training_rng_alone():
    from stable_baselines3.common.logger import configure

    model = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=1, seed=3, learning_starts=10_000)
    model.set_logger(configure(None, []))
    first = AppleEvalCallback("apple_envs/CircleSquare-v0", num_episodes=4, n_envs=2)
    second = AppleEvalCallback("apple_envs/CircleSquare-v0", num_episodes=4, n_envs=2)
    for callback in (first, second):
        callback.init_callback(model)
    rng_before = torch.random.get_rng_state()
    results = first.evaluate()
    assert torch.equal(torch.random.get_rng_state(), rng_before)
    assert second.evaluate() == results  # another callback, same seed and step: the same episodes and actions
    model.num_timesteps += 1
    assert first.evaluate() != results  # a later evaluation draws other episodes


def test_evaluation_csv_is_cut_to_the_step_the_run_starts_from(tmp_path):
    log = tmp_path / "eval.csv"
    log.write_text("step,accuracy_final\n100,0.5\n200,0.6\n300,0.7\n")
    model = AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=1, seed=0)
    model.num_timesteps = 200  # resumed from a checkpoint at step 200: the row at 300 came after it
    AppleEvalCallback("apple_envs/CircleSquare-v0", n_envs=1, log_path=log).init_callback(model)
    assert log.read_text() == "step,accuracy_final\n100,0.5\n200,0.6\n"
    model.num_timesteps = 0  # a run started afresh in the same folder
    AppleEvalCallback("apple_envs/CircleSquare-v0", n_envs=1, log_path=log).init_callback(model)
    assert log.read_text() == "step,accuracy_final\n"


@pytest.mark.slow
def test_progress_lines_name_the_run_and_estimate_the_time_left_from_the_schedule():
    import io

    from sb3_apple.common.progress import ProgressCallback

    stream = io.StringIO()  # not a terminal: plain lines
    model = AppleCrossQ("apple_envs/CircleSquare-v0", **{**SMALL, "learning_starts": 96}, schedule_horizon=100_000)
    model.learn(192, callback=ProgressCallback(print_every=64, stream=stream))
    lines = stream.getvalue().splitlines()
    assert lines[0] == "AppleCrossQ apple_envs/CircleSquare-v0: env steps 0 -> 192"
    warm_up, training = lines[1], lines[-1]
    assert "phase warm-up" in warm_up and "eta ?" in warm_up  # the updates' cost is not measured yet
    assert "phase training" in training and "train acc " in training and "eta ?" not in training
    assert " steps/s " in training and " elapsed 0:0" in training
    assert model.remaining_updates(model.num_timesteps) == 0
    # 1,000 more steps early in the CrossQ schedule: the UTD ramps from 0.25 by 3.25 over 45K of the 100K steps
    now, slope = model.num_timesteps, 3.25 / 45_000
    expected = 0.25 * 1000 + 0.5 * slope * ((now + 1000) ** 2 - now**2)
    assert model.remaining_updates(now + 1000) == pytest.approx(expected)
    assert model.remaining_updates(100_000) > model.remaining_updates(50_000)


def test_the_terminal_bar_reads_count_then_fields_and_a_run_without_updates_says_so():
    import io

    from sb3_apple.common.progress import ProgressCallback

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    stream = Terminal()
    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    with pytest.warns(UserWarning, match=r"ends at env step 96, before learning_starts=5,000: it only collects"):
        AppleCrossQ("apple_envs/CircleSquare-v0", n_envs=2, seed=0).learn(96)
    model.learn(96, callback=ProgressCallback(print_every=32, stream=stream))
    last = stream.getvalue().replace("\r", "\n").strip().splitlines()[-1]
    assert "96/96, phase training" in last and ", ," not in last and "=" not in last
