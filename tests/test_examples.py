"""Every example runs as it is (for a few steps)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, *args: str) -> str:
    result = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True, timeout=600,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


@pytest.mark.slow
def test_quickstart_saves_its_model_and_a_second_command_resumes_it(tmp_path):
    arguments = ("--eval-episodes", "4", "--checkpoint-every", "48", "--out", str(tmp_path))
    first = run_example("quickstart.py", "--steps", "96", *arguments)
    assert "final accuracy" in first and f"to {tmp_path / 'model.zip'}" in first
    second = run_example("quickstart.py", "--steps", "128", *arguments)
    assert "Resuming" in second and "from env step 96" in second and (tmp_path / "model.zip").exists()


@pytest.mark.slow
def test_custom_env():
    assert "beacon position error" in run_example("custom_env.py", "--steps", "48", "--eval-episodes", "4")


@pytest.mark.slow
def test_scripted_agents():
    output = run_example("circle_square_scripted.py", "--episodes", "32")
    assert "gradient" in output and "random" in output


def test_ap_gym_interop():
    pytest.importorskip("ap_gym")
    assert "final accuracy" in run_example("ap_gym_interop.py", "--steps", "48", "--eval-episodes", "4")


@pytest.mark.slow
def test_tactile_episode_picture(tmp_path):
    output = run_example("tactile_episode.py", "--out", str(tmp_path / "tactile.png"), "--max-objects", "20")
    assert "wrote" in output and (tmp_path / "tactile.png").stat().st_size > 0


@pytest.mark.slow
def test_train_tactile_mnist_checkpoints_and_resumes(tmp_path):
    common = ["--out", str(tmp_path / "run"), "--eval-every", "32", "--eval-episodes", "2", "--checkpoint-every", "32",
              "--learning-starts", "32", "--buffer-size", "2048", "--max-objects", "20"]
    first = run_example("train_tactile_mnist.py", "--steps", "64", *common)
    assert "final accuracy" in first and (tmp_path / "run" / "checkpoint.json").exists()
    second = run_example("train_tactile_mnist.py", "--steps", "96", *common)
    assert "resuming" in second and "after 96 steps" in second
    assert len((tmp_path / "run" / "eval.csv").read_text().splitlines()) >= 3
