"""One resumable training run of a paper method: periodic evaluation into ``curve.csv``, atomic checkpoints."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_apple.common.callbacks import (
    AppleEvalCallback,
    AtomicCheckpointCallback,
    checkpoint_manifest,
    load_checkpoint,
)
from sb3_apple.common.metrics import summarize_episode_metrics
from sb3_apple.common.vec_env import make_active_perception_vec_env
from sb3_apple.experiments.lock import run_lock
from sb3_apple.experiments.methods import METHODS


class CurveCallback(AppleEvalCallback):
    """Evaluation rows that also carry the training-episode metrics (``train_*``) at the same step."""

    def _append_csv(self, step: int, results: dict[str, float]) -> None:
        training = summarize_episode_metrics(list(self.model.episode_metrics))
        # The same columns in every row: NaN until the first training episode has ended.
        train_columns = {f"train_{name}": training.get(name, float("nan")) for name in results
                         if name not in ("return", "base_return")}
        super()._append_csv(step, {**results, **train_columns})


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
    env_kwargs: dict[str, Any] | None = None,
    threads: int = 1,
) -> Path:
    """Train (or resume) one run to ``steps`` env steps; returns its ``curve.csv``.

    ``env_kwargs`` go to ``gym.make_vec`` for the training and the evaluation envs (e.g. ``{"mnist_dir": ...}`` for
    TactileMNIST on MNIST's digits); the run keeps them in ``<out>/env_kwargs.json`` and resumes only with the same.
    """
    with run_lock(out):
        return _train_run(method, env_id, steps, out, seed, schedule_steps, eval_every, eval_episodes,
                          checkpoint_every, overrides, env_kwargs or {}, threads)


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
    env_kwargs: dict[str, Any],
    threads: int,
) -> Path:
    algorithm, method_kwargs, env_variant, evaluate_on_variant = METHODS[method]
    train_env = env_variant(env_id) if env_variant else env_id
    eval_env = train_env if evaluate_on_variant else env_id  # the callback evaluates on its test split, if any
    curve, checkpoint, done = out / "curve.csv", out / "checkpoint", out / "done"
    if done.exists() and finished_steps(done, checkpoint) >= steps:
        return curve  # asking a finished run for more steps continues it from its checkpoint
    check_env_kwargs(out, env_kwargs, resuming=checkpoint_manifest(checkpoint).exists())
    model = load_checkpoint(algorithm, checkpoint, tensorboard_log=str(out / "tb"))  # the logs go where --out points
    if model is not None:
        model.set_env(make_active_perception_vec_env(train_env, model.n_envs, env_kwargs))
        reset = False
    else:
        model = algorithm(
            train_env,
            env_kwargs=env_kwargs,
            schedule_horizon=schedule_steps or steps,
            seed=seed,
            tensorboard_log=str(out / "tb"),
            **method_kwargs,
            **(overrides or {}),
        )
        reset = True
    model.torch_threads = threads  # learn() sets it
    callbacks = [
        CurveCallback(eval_env, eval_every, eval_episodes, env_kwargs=env_kwargs, log_path=curve),
        # On-policy methods keep no buffer between rollouts; a resumed run starts a fresh rollout.
        AtomicCheckpointCallback(checkpoint_every, checkpoint, save_replay_buffer=isinstance(model, OffPolicyAlgorithm)),
    ]
    remaining = steps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=callbacks, reset_num_timesteps=reset, tb_log_name=method)  # ends checkpointed
    done.write_text(f"{model.num_timesteps}\n")
    return curve


def check_env_kwargs(out: Path, env_kwargs: dict[str, Any], resuming: bool) -> None:
    """Record a new run's env kwargs in ``<out>/env_kwargs.json``; refuse to resume a run with other ones (its
    buffer and curve would mix two tasks). Runs from before the file existed were all trained without env kwargs."""
    path = out / "env_kwargs.json"
    if resuming:
        recorded = json.loads(path.read_text()) if path.exists() else {}
        if recorded != json.loads(json.dumps(env_kwargs)):
            raise ValueError(
                f"{out} was trained with env kwargs {recorded}, not {env_kwargs}: pass the same ones "
                "(--env-kwargs) to resume it, or give the new ones their own --out."
            )
    if not resuming or not path.exists():
        temporary = path.with_name(path.name + ".tmp")
        temporary.write_text(json.dumps(env_kwargs, sort_keys=True) + "\n")
        os.replace(temporary, path)


def finished_steps(done: Path, checkpoint: Path) -> float:
    """The env steps that a finished run reached: written in its ``done`` file, for runs finished before that the
    step of their last checkpoint (``inf`` when neither says)."""
    text = done.read_text().strip()
    if text:
        return int(text)
    manifest = checkpoint_manifest(checkpoint)
    return json.loads(manifest.read_text())["step"] if manifest.exists() else math.inf
