"""Train one APPLE run with periodic evaluation and atomic checkpoints; restarting the command resumes it.

    python benchmarks/train_curve.py --method crossq --env CircleSquare-v0 --steps 100000 --schedule-steps 250000 \
        --seed 0 --out runs/circle_square_crossq_s0

Writes ``<out>/curve.csv`` (one row per evaluation: the evaluation metrics on the ``-test`` env when one exists, and
``train_*``, the same metrics over the last 100 training episodes), the checkpoint ``<out>/checkpoint.json`` and the
model and replay buffer (off-policy methods) that it names, TensorBoard logs under ``<out>/tb``, and ``<out>/done``
when the run has reached ``--steps``.
"""

from __future__ import annotations

import argparse
import ast
import os
import socket
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from collections.abc import Callable, Iterator

from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from apple_envs.registration import sparse_id
from sb3_apple import HAM, AppleCrossQ, AppleGrid, ApplePPO, AppleRND, AppleSAC
from sb3_apple.common.algorithm import summarize_episode_metrics
from sb3_apple.common.callbacks import AppleEvalCallback, AtomicCheckpointCallback, load_checkpoint
from sb3_apple.common.vec_env import make_active_perception_vec_env

def no_prediction_id(env_id: str) -> str:
    """The NO-PRED ablation's env: HideAndSeek without the prediction."""
    if not env_id.startswith("CircleSquareHideAndSeek-"):
        raise ValueError(f"The *_no_pred methods run on CircleSquareHideAndSeek-v0 only, not {env_id}.")
    return env_id.replace("CircleSquareHideAndSeek-", "CircleSquareHideAndSeekNoPrediction-")


# The paper's method names (its data folders) -> (algorithm, keyword arguments, the env variant it trains on, and
# whether it is also evaluated on that variant; None: the env itself)
METHODS: dict[str, tuple[type, dict[str, Any], Callable[[str], str] | None, bool]] = {
    "crossq": (AppleCrossQ, {}, None, False),
    "sac": (AppleSAC, {}, None, False),
    "rand_act": (AppleRND, {}, None, False),
    "grid_policy": (AppleGrid, {}, None, False),
    "crossq_lstm": (AppleCrossQ, {"backbone": "lstm"}, None, False),
    "sac_lstm": (AppleSAC, {"backbone": "lstm"}, None, False),
    "crossq_pure_rl": (AppleCrossQ, {"pure_rl": True}, None, False),
    "sac_pure_rl": (AppleSAC, {"pure_rl": True}, None, False),
    # Evaluated on the dense env: the sparse variants differ in the loss weights only, not in the metrics.
    "crossq_sparse": (AppleCrossQ, {}, sparse_id, False),
    "sac_sparse": (AppleSAC, {}, sparse_id, False),
    # Without a prediction, the policy only acts in the env it was made for.
    "crossq_no_pred": (AppleCrossQ, {}, no_prediction_id, True),
    "sac_no_pred": (AppleSAC, {}, no_prediction_id, True),
    "ppo": (ApplePPO, {}, None, False),
    "ppo_lstm": (ApplePPO, {"backbone": "lstm"}, None, False),
    "ham": (HAM, {}, None, False),
}


class CurveCallback(AppleEvalCallback):
    """Evaluation rows that also carry the training-episode metrics (``train_*``) at the same step."""

    def _append_csv(self, step: int, results: dict[str, float]) -> None:
        training = summarize_episode_metrics(list(self.model.episode_metrics))
        # The same columns in every row: NaN until the first training episode has ended.
        train_columns = {f"train_{name}": training.get(name, float("nan")) for name in results
                         if name not in ("return", "base_return")}
        super()._append_csv(step, {**results, **train_columns})


@contextmanager
def run_lock(out: Path) -> Iterator[None]:
    """Hold ``<out>/lock`` while a process trains the run, so that a second sweep on the same folder stops with a
    clear error instead of training the same checkpoint twice. A lock left by a dead process on this host is taken
    over; one from another host has to be removed by hand."""
    out.mkdir(parents=True, exist_ok=True)
    lock, owner = out / "lock", f"{socket.gethostname()}:{os.getpid()}"
    try:
        descriptor = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        host, _, pid = lock.read_text().partition(":")
        if host != socket.gethostname() or _process_alive(int(pid or 0)):
            raise RuntimeError(
                f"{out} is being trained by {host}:{pid} (see {lock}); wait for it, or delete the lock if that process "
                "is gone."
            ) from None
        lock.unlink()
        descriptor = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    os.write(descriptor, owner.encode())
    os.close(descriptor)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return pid > 0


def train_run(
    method: str,
    env_id: str,
    steps: int,
    out: Path,
    seed: int = 0,
    schedule_steps: int | None = None,
    eval_every: int = 5000,
    eval_episodes: int = 200,
    checkpoint_every: int = 5000,
    overrides: dict[str, Any] | None = None,
    threads: int = 1,
) -> Path:
    """Train (or resume) one run to ``steps`` env steps; returns its ``curve.csv``."""
    with run_lock(out):
        return _train_run(method, env_id, steps, out, seed, schedule_steps, eval_every, eval_episodes,
                          checkpoint_every, overrides, threads)


def _train_run(
    method: str,
    env_id: str,
    steps: int,
    out: Path,
    seed: int,
    schedule_steps: int | None,
    eval_every: int,
    eval_episodes: int,
    checkpoint_every: int,
    overrides: dict[str, Any] | None,
    threads: int,
) -> Path:
    algorithm, method_kwargs, env_variant, evaluate_on_variant = METHODS[method]
    train_env = env_variant(env_id) if env_variant else env_id
    eval_env = train_env if evaluate_on_variant else env_id
    curve, checkpoint = out / "curve.csv", out / "checkpoint"
    if (out / "done").exists():
        return curve
    model = load_checkpoint(algorithm, checkpoint, tensorboard_log=str(out / "tb"))  # the logs go where --out points
    if model is not None:
        model.set_env(make_active_perception_vec_env(train_env, model.n_envs))
        reset = False
    else:
        model = algorithm(
            train_env,
            schedule_horizon=schedule_steps or steps,
            seed=seed,
            tensorboard_log=str(out / "tb"),
            **method_kwargs,
            **(overrides or {}),
        )
        reset = True
    model.torch_threads = threads  # learn() sets it
    callbacks = [
        CurveCallback(eval_env, eval_every, eval_episodes, log_path=curve),
        # On-policy methods keep no buffer between rollouts; a resumed run starts a fresh rollout.
        AtomicCheckpointCallback(checkpoint_every, checkpoint, save_replay_buffer=isinstance(model, OffPolicyAlgorithm)),
    ]
    remaining = steps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=callbacks, reset_num_timesteps=reset, tb_log_name=method)
    callbacks[1].save()
    (out / "done").touch()
    return curve


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["learning_starts=64", "batch_size=4"]`` -> ``{"learning_starts": 64, "batch_size": 4}``."""
    overrides = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        try:
            overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[key] = value
    return overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", choices=sorted(METHODS), default="crossq")
    parser.add_argument("--env", default="CircleSquare-v0")
    parser.add_argument("--steps", type=int, required=True, help="env steps to train for (in total)")
    parser.add_argument("--schedule-steps", type=int, default=None, help="horizon of the UTD/LR schedules")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--eval-every", type=int, default=5000)
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--checkpoint-every", type=int, default=5000)
    parser.add_argument("--override", nargs="*", default=[], help="preset fields, e.g. learning_starts=1000")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the updates are too small to gain)")
    args = parser.parse_args()
    train_run(
        args.method, args.env, args.steps, args.out, args.seed, args.schedule_steps, args.eval_every,
        args.eval_episodes, args.checkpoint_every, parse_overrides(args.override), args.threads,
    )


if __name__ == "__main__":
    main()
