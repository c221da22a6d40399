"""The command line (``python -m sb3_apple``): a killed sweep resumes without duplicate points, outputs match the
reference format, and every command runs."""

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sb3_apple.cli import main
from sb3_apple.cli import reproduce as reproduce_command

CLI = [sys.executable, "-m", "sb3_apple"]
TINY = ["--eval-every", "64", "--eval-episodes", "4", "--checkpoint-every", "64",
        "--override", "learning_starts=64", "batch_size=2"]


def reproduce(out: Path, steps: int, *extra: str) -> subprocess.CompletedProcess:
    command = [*CLI, "reproduce", "--env", "CircleSquare-v0", "--steps", str(steps),
               "--out", str(out), *TINY, *extra]
    return subprocess.run(command, capture_output=True, text=True, timeout=600)


def steps_of(curve: Path) -> list[int]:
    return [int(float(line.split(",")[0])) for line in curve.read_text().splitlines()[1:]]


@pytest.mark.slow
def test_killed_sweep_resumes_and_writes_reference_format(tmp_path):
    out = tmp_path / "sweep"
    # A run far longer than the test waits: the kill comes after the first checkpoint and before the end, however
    # fast the machine (the resume below asks for 320 steps of the same schedule).
    command = [*CLI, "reproduce", "--env", "CircleSquare-v0", "--steps", "100000",
               "--out", str(out), "--methods", "crossq", "--seeds", "0", *TINY]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoint = out / "CircleSquare-v0" / "runs" / "crossq" / "seed_0" / "checkpoint.json"
    deadline = time.time() + 300
    while not checkpoint.exists() and time.time() < deadline and process.poll() is None:
        time.sleep(0.2)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert checkpoint.exists(), "the run wrote no checkpoint before it was killed"
    run = checkpoint.parent
    assert not (run / "done").exists()

    result = reproduce(out, 320, "--methods", "crossq", "--seeds", "0")
    assert result.returncode == 0, result.stderr
    assert (run / "done").exists()
    steps = steps_of(run / "curve.csv")
    assert steps == sorted(set(steps)) and steps[-1] == 320  # no duplicate points after the resume
    assert "crossq" in result.stdout and "eval_final" in result.stdout

    env_dir = out / "CircleSquare-v0"
    for name in ("eval_final", "eval_avg", "train_final", "train_avg"):
        lines = (env_dir / "crossq" / f"{name}.csv").read_text().splitlines()
        assert lines[0] == "x,y_mean,y_std" and len(lines) == len(steps) + 1
    vec = np.loadtxt(env_dir / "crossq" / "eval_acc_vec.csv", delimiter=",", skiprows=1)
    assert vec.shape == (16, 3) and np.all((0 <= vec[:, 1]) & (vec[:, 1] <= 1))
    assert (env_dir / "curves.png").stat().st_size > 0 and (env_dir / "curves.svg").exists()

    # a second restart finds every run done and only re-aggregates
    again = reproduce(out, 320, "--methods", "crossq", "--seeds", "0")
    assert again.returncode == 0 and steps_of(run / "curve.csv") == steps


def test_ray_backend_runs_the_grid(tmp_path):
    pytest.importorskip("ray")
    result = reproduce(tmp_path / "ray", 128, "--methods", "crossq", "rand_act", "--seeds", "0", "--backend", "ray")
    assert result.returncode == 0, result.stderr
    for method in ("crossq", "rand_act"):
        assert (tmp_path / "ray" / "CircleSquare-v0" / "runs" / method / "seed_0" / "done").exists()


@pytest.mark.slow
def test_plot_glances(tmp_path):
    from sb3_apple import AppleCrossQ

    AppleCrossQ("CircleSquare-v0", n_envs=2, seed=0).save(tmp_path / "model")
    command = [*CLI, "glances", "--model", str(tmp_path / "model.zip"),
               "--env", "CircleSquare-v0", "--episodes", "8", "--out", str(tmp_path / "glances")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert result.returncode == 0, result.stderr
    table = np.loadtxt(tmp_path / "glances.csv", delimiter=",", skiprows=1)
    assert table.shape == (16, 3) and (tmp_path / "glances.png").exists()


def test_paper_curves_of_mhsb_are_found_under_the_papers_name(tmp_path):
    from sb3_apple.experiments.paper import PaperCurves

    folder = tmp_path / "HAMTactileClassification-v0" / "crossq"
    folder.mkdir(parents=True)
    (folder / "eval_acc_vec.csv").write_text("x,y_mean,y_std\n0,0.5,0.1\n1,0.9,0.1\n")
    curve = PaperCurves(tmp_path).curve("MHSB-v0", "crossq", "eval_acc_vec")  # filed under the paper's name
    np.testing.assert_array_equal(curve["y_mean"], [0.5, 0.9])
    assert PaperCurves(None).curve("MHSB-v0", "crossq", "eval_acc_vec") is None  # no data at hand: nothing drawn
    with pytest.raises(FileNotFoundError, match=r"--paper-curves .*nowhere is not a folder"):
        PaperCurves(tmp_path / "nowhere")


def test_a_run_trained_by_another_process_is_refused(tmp_path):
    from sb3_apple.experiments.lock import run_lock

    run = tmp_path / "run"
    with run_lock(run):
        with pytest.raises(RuntimeError, match="is being trained by"):
            with run_lock(run):
                pass
    # a lock left behind by a process that died is taken over
    (run / "lock").write_text(f"{socket.gethostname()}:999999999")
    with run_lock(run):
        assert (run / "lock").read_text().split(":")[1] == str(os.getpid())
    assert not (run / "lock").exists()
    if not Path("/proc/self/stat").exists():
        return
    # ... also when its PID now belongs to another process (here: this one, after a "reboot")
    (run / "lock").write_text(f"{socket.gethostname()}:{os.getpid()}:another-boot/123")
    with run_lock(run):
        pass
    # while the lock of a process that runs, named by its identity, holds
    with run_lock(run):
        held = (run / "lock").read_text()
        assert held.count(":") == 2 and held.split(":")[2]
        with pytest.raises(RuntimeError, match="is being trained by"):
            with run_lock(run):
                pass


@pytest.mark.slow
@pytest.mark.parametrize("method, overrides", [("ppo", {"n_steps": 16, "batch_size": 2}), ("ham", {"batch_size": 4})])
def test_on_policy_methods_run_and_resume_by_name(method, overrides, tmp_path):
    from sb3_apple.experiments.training import train_run

    out = tmp_path / method
    train_run(method, "CircleSquare-v0", 64, out, eval_every=32, eval_episodes=2, checkpoint_every=32,
              overrides=overrides)
    # whole-episode rollouts overshoot an evaluation point by a few counted steps (the reset steps among them)
    assert [step // 32 for step in steps_of(out / "curve.csv")] == [1, 2]
    assert json.loads((out / "checkpoint.json").read_text())["replay_buffer"] is None
    reached = int((out / "done").read_text())
    assert reached >= 64
    train_run(method, "CircleSquare-v0", 64, out, eval_every=32, eval_episodes=2, checkpoint_every=32,
              overrides=overrides)  # finished: nothing to do
    assert [step // 32 for step in steps_of(out / "curve.csv")] == [1, 2]
    train_run(method, "CircleSquare-v0", 128, out, eval_every=32, eval_episodes=2, checkpoint_every=32,
              overrides=overrides)  # more steps: the finished run continues from its checkpoint
    assert [step // 32 for step in steps_of(out / "curve.csv")] == [1, 2, 3, 4]
    assert int((out / "done").read_text()) >= 128
    (out / "done").write_text("")  # a run finished before done held its steps: the checkpoint's step counts
    train_run(method, "CircleSquare-v0", 128, out, eval_every=32, eval_episodes=2, checkpoint_every=32,
              overrides=overrides)
    assert [step // 32 for step in steps_of(out / "curve.csv")] == [1, 2, 3, 4]


@pytest.mark.slow
def test_hide_and_seek_curves_are_base_returns_with_the_no_pred_ablation(tmp_path):
    result = reproduce(tmp_path, 64, "--env", "CircleSquareHideAndSeek-v0", "--methods", "crossq", "crossq_no_pred",
                       "--eval-every", "32")
    assert result.returncode == 0, result.stderr[-3000:]
    for method in ("crossq", "crossq_no_pred"):
        curve = np.loadtxt(tmp_path / "CircleSquareHideAndSeek-v0" / method / "base_return.csv", delimiter=",",
                           skiprows=1)
        assert curve.shape == (2, 3) and list(curve[:, 0]) == [32, 64]
        # the run's own evaluation base returns (one seed: the mean, no spread), each inside what 32 steps of
        # +-distance (at most 2 sqrt 2 in normalized coordinates) and the action penalty can sum to
        with (tmp_path / "CircleSquareHideAndSeek-v0" / "runs" / method / "seed_0" / "curve.csv").open() as file:
            run = [float(row["base_return"]) for row in csv.DictReader(file)]
        np.testing.assert_allclose(curve[:, 1], run, rtol=1e-6)
        assert np.all(curve[:, 2] == 0) and np.all(np.abs(curve[:, 1]) <= 32 * (2 * np.sqrt(2) + 0.01))
    assert (tmp_path / "CircleSquareHideAndSeek-v0" / "curves.png").exists()
    assert "crossq_no_pred" in result.stdout and "base_return" in result.stdout
    # --also draws and summarizes methods of an earlier command without training them
    again = reproduce(tmp_path, 64, "--env", "CircleSquareHideAndSeek-v0", "--methods", "crossq", "--also",
                      "crossq_no_pred", "--eval-every", "32")
    assert again.returncode == 0 and "crossq_no_pred" in again.stdout


@pytest.mark.slow
def test_a_run_folder_moved_elsewhere_resumes_with_its_logs_in_the_new_place(tmp_path):
    from sb3_apple.experiments.training import train_run

    first = tmp_path / "first"
    train_run("crossq", "CircleSquare-v0", 64, first, eval_every=32, eval_episodes=2, checkpoint_every=32,
              overrides={"learning_starts": 32, "batch_size": 2})
    moved = tmp_path / "moved"
    first.rename(moved)
    train_run("crossq", "CircleSquare-v0", 96, moved, eval_every=32, eval_episodes=2, checkpoint_every=32,
              overrides={"learning_starts": 32, "batch_size": 2})
    assert not first.exists()  # nothing was written into the old folder
    assert [step // 32 for step in steps_of(moved / "curve.csv")] == [1, 2, 3]


@pytest.mark.slow
def test_tune_study_continues_in_parallel_and_prints_the_best_preset(tmp_path):
    pytest.importorskip("optuna")
    command = [*CLI, "tune", "--env", "CircleSquare-v0", "--steps", "300",
               "--startup-trials", "1", "--eval-every", "150", "--eval-episodes", "4", "--out", str(tmp_path),
               "--override", "learning_starts=100", "batch_size=2"]
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    first = subprocess.run([*command, "--trials", "2"], capture_output=True, text=True, timeout=600, env=environment)
    assert first.returncode == 0, first.stderr
    assert ": 2 trials" in first.stdout and "AppleCrossQ('CircleSquare-v0', actor_learning_rate=" in first.stdout
    assert "learning_starts=100, batch_size=2)" in first.stdout  # the fixed fields are part of the best preset
    second = subprocess.run([*command, "--trials", "2", "--jobs", "2"], capture_output=True, text=True, timeout=600,
                            env=environment)
    assert second.returncode == 0, second.stderr
    assert ": 4 trials" in second.stdout  # the same study, continued by two processes
    assert (tmp_path / "study.db").exists() and (tmp_path / "study.png").stat().st_size > 0


def test_ours_is_set_beside_the_same_kind_of_paper_curve(tmp_path):
    # CircleSquare's published curves are of training episodes: our training curve is drawn beside them, and the
    # summary says where our evaluation curve stands against the paper's training curve.
    from sb3_apple.experiments.paper import PaperCurves

    paper_dir = tmp_path / "paper" / "CircleSquare-v0" / "crossq"
    paper_dir.mkdir(parents=True)
    (paper_dir / "train_final.csv").write_text("x,y_mean,y_std\n0,0.5,0.1\n1000,0.7,0.1\n")
    (paper_dir / "eval_avg.csv").write_text("x,y_mean,y_std\n0,0.5,0.1\n1000,0.6,0.1\n")
    env_dir = tmp_path / "ours"
    (env_dir / "crossq").mkdir(parents=True)
    for name, value in (("eval_final", 0.9), ("train_final", 0.8), ("eval_avg", 0.7), ("train_avg", 0.6)):
        (env_dir / "crossq" / f"{name}.csv").write_text(f"x,y_mean,y_std\n0,0.5,0\n1000,{value},0\n")
    paper = PaperCurves(tmp_path / "paper")
    final, average = (names for _, names in reproduce_command.curve_panels("accuracy"))
    our_name, (paper_name, _) = reproduce_command.ours_beside_paper(paper, "CircleSquare-v0", env_dir, "crossq", final)
    assert (our_name, paper_name) == ("train_final", "train_final")
    our_name, (paper_name, _) = reproduce_command.ours_beside_paper(paper, "CircleSquare-v0", env_dir, "crossq", average)
    assert (our_name, paper_name) == ("eval_avg", "eval_avg")  # evaluation where the paper has evaluation
    (env_dir / "crossq" / "train_final.csv").unlink()  # ours lacks that kind: the first we have
    assert reproduce_command.ours_beside_paper(paper, "CircleSquare-v0", env_dir, "crossq", final)[0] == "eval_final"
    lines = {line.split()[1]: line for line in
             reproduce_command.summary("CircleSquare-v0", env_dir, ["crossq"], "accuracy", paper)[1:]}
    assert lines["eval_final"].endswith("0.700 (train_final)") and lines["eval_avg"].endswith(" 0.600")


def test_a_second_metric_is_filed_beside_the_papers_and_a_missing_one_is_named(tmp_path, monkeypatch):
    from sb3_apple.experiments.paper import PaperCurves

    run = tmp_path / "TactileMNIST-v0" / "runs" / "sac" / "seed_0"
    run.mkdir(parents=True)
    columns = [f"{prefix}{metric}_{kind}" for prefix in ("", "train_") for metric in ("accuracy", "correct_label_prob")
               for kind in ("final", "avg")]
    (run / "curve.csv").write_text(",".join(["step", *columns]) + "\n1000," + ",".join(["0.5"] * 8) + "\n"
                                   "2000," + ",".join(["0.5", "0.5", "0.2", "0.15", "0.5", "0.5", "0.1", "0.1"]) + "\n")
    env_dir = tmp_path / "TactileMNIST-v0"
    paper = PaperCurves(None)
    accuracy = reproduce_command.aggregate(env_dir, "sac", [0], "accuracy")
    clp = reproduce_command.aggregate(env_dir, "sac", [0], "correct_label_prob")
    assert set(accuracy) == {"eval_final", "eval_avg", "train_final", "train_avg"}
    assert set(clp) == {"eval_final_clp", "eval_avg_clp", "train_final_clp", "train_avg_clp"}
    assert np.loadtxt(clp["eval_final_clp"], delimiter=",", skiprows=1)[-1, 1] == pytest.approx(0.2)
    assert np.loadtxt(accuracy["eval_final"], delimiter=",", skiprows=1)[-1, 1] == pytest.approx(0.5)
    paths = reproduce_command.plot("TactileMNIST-v0", env_dir, ["sac"], "correct_label_prob", paper)
    assert [path.name for path in paths] == ["curves_clp.png", "curves_clp.svg"] and paths[0].stat().st_size > 0
    lines = reproduce_command.summary("TactileMNIST-v0", env_dir, ["sac"], "correct_label_prob", paper)
    assert any("eval_final_clp" in line and "0.200" in line for line in lines)

    # a metric the runs do not log: the error names the ones they do
    monkeypatch.setattr(reproduce_command, "train_run", lambda *args: None)
    with pytest.raises(SystemExit, match=r"--metric error: .*\['accuracy', 'correct_label_prob'\]"):
        reproduce_command.main(["--env", "TactileMNIST-v0", "--methods", "sac", "--steps", "2000", "--out",
                                str(tmp_path), "--metric", "error"])


def test_report_summarizes_runs_in_progress_without_training(tmp_path, monkeypatch, capsys):
    for seed, points in ((0, ["1000,0.5,0.5", "2000,0.7,0.6"]), (1, ["1000,0.3,0.4"])):  # seed 1 is behind
        run = tmp_path / "CircleSquare-v0" / "runs" / "crossq" / f"seed_{seed}"
        run.mkdir(parents=True)
        (run / "curve.csv").write_text("step,accuracy_final,accuracy_avg\n" + "\n".join(points) + "\n")

    def no_training(*args):
        raise AssertionError("--report must not train")

    monkeypatch.setattr(reproduce_command, "train_run", no_training)
    (tmp_path / "paper").mkdir()  # no published curves: the test does not read the shared ones
    base = ["--methods", "crossq", "--seeds", "0", "1", "--out", str(tmp_path), "--paper-curves",
            str(tmp_path / "paper")]
    main(["report", *base])  # the report command: reproduce --report
    curve = np.loadtxt(tmp_path / "CircleSquare-v0" / "crossq" / "eval_final.csv", delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_allclose(curve, [[1000, 0.4, 0.1]])  # the points both seeds have
    assert "crossq" in capsys.readouterr().out

    with pytest.raises(SystemExit):
        reproduce_command.main(base)  # neither --steps nor --report
    assert "--steps is required to train; pass --report" in capsys.readouterr().err


@pytest.mark.slow
def test_env_kwargs_reach_both_envs_and_a_resume_needs_the_same(tmp_path):
    from sb3_apple.common.callbacks import load_checkpoint
    from sb3_apple.crossq import AppleCrossQ
    from sb3_apple.experiments.training import train_run

    out, small = tmp_path / "run", {"learning_starts": 32, "batch_size": 2}
    train_run("crossq", "CircleSquare-v0", 64, out, eval_every=64, eval_episodes=2, checkpoint_every=64,
              overrides=small, env_kwargs={"step_limit": 8})
    header = (out / "curve.csv").read_text().splitlines()[0].split(",")
    assert sorted(c for c in header if c.startswith("accuracy_glance_"))[-1] == "accuracy_glance_07"  # evaluation
    assert load_checkpoint(AppleCrossQ, out / "checkpoint").max_episode_steps == 8  # training
    with pytest.raises(ValueError, match="step_limit"):
        train_run("crossq", "CircleSquare-v0", 96, out, eval_every=64, eval_episodes=2, checkpoint_every=64,
                  overrides=small)
    train_run("crossq", "CircleSquare-v0", 96, out, eval_every=64, eval_episodes=2, checkpoint_every=64,
              overrides=small, env_kwargs={"step_limit": 8})
    assert int((out / "done").read_text()) >= 96


def test_the_help_lists_every_command_without_importing_torch():
    code = "import sys\nfrom sb3_apple.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n" \
           "print('torch' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    for command in ("train", "reproduce", "report", "tune", "video", "glances"):
        assert f"  {command} " in result.stdout
    assert result.stdout.split()[-1] == "False"
    with pytest.raises(SystemExit):
        main(["no-such-command"])


@pytest.mark.slow
def test_video_of_a_saved_model_needs_no_method(tmp_path):
    from sb3_apple import AppleSAC

    AppleSAC("CircleSquare-v0", n_envs=2, seed=0).save(tmp_path / "model")
    command = [*CLI, "video", "--model", str(tmp_path / "model.zip"), "--episodes", "1", "--out", str(tmp_path / "video")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert result.returncode == 0, result.stderr[-3000:]
    assert (tmp_path / "video.gif").stat().st_size > 0 and (tmp_path / "video.mp4").stat().st_size > 0


def test_load_model_opens_a_file_with_the_class_that_saved_it(tmp_path):
    import zipfile

    from sb3_apple import AppleRandomActions, AppleSAC, load_model
    from sb3_apple.experiments.methods import method_of

    AppleRandomActions("CircleSquare-v0", n_envs=2, seed=0).save(tmp_path / "rnd")
    assert type(load_model(tmp_path / "rnd")) is AppleRandomActions and method_of(AppleRandomActions) == "rand_act"
    # A file saved before the class was renamed (it says AppleRND) opens with the class of today.
    with zipfile.ZipFile(tmp_path / "rnd.zip") as source, zipfile.ZipFile(tmp_path / "old.zip", "w") as target:
        for item in source.infolist():
            content = source.read(item.filename)
            if item.filename == "data":
                content = json.dumps({**json.loads(content), "_saved_by": "AppleRND"}).encode()
            target.writestr(item, content)
    assert type(load_model(tmp_path / "old.zip")) is AppleRandomActions
    assert type(AppleRandomActions.load(tmp_path / "old.zip")) is AppleRandomActions
    with pytest.raises(ValueError, match=r"holds an AppleRandomActions model: load it with AppleRandomActions\.load"):
        AppleSAC.load(tmp_path / "old.zip")
    with pytest.raises(FileNotFoundError, match=r"missing\.zip does not exist"):
        load_model(tmp_path / "missing.zip")
    (tmp_path / "foreign.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"foreign\.zip is not a model file"):
        load_model(tmp_path / "foreign.zip")

