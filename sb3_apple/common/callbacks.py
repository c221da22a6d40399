"""Evaluation and checkpointing for APPLE algorithms (SB3 callbacks)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_apple.common.evaluation import evaluate_active_perception, evaluation_env_id
from sb3_apple.common.save_util import current_class_name
from sb3_apple.common.utils import episode_seed
from sb3_apple.common.vec_env import make_active_perception_vec_env

if TYPE_CHECKING:
    from sb3_apple.common.base import ActivePerceptionBase


class AppleEvalCallback(BaseCallback):
    """Evaluate every ``eval_freq`` env steps on the ``-test`` env (if one exists) and log under ``eval/``.

    :param eval_env: An env id (its ``-test-v0`` twin is used when registered) or an env.
    :param eval_freq: Env steps (summed over training envs) between evaluations.
    :param num_episodes: Episodes per evaluation.
    :param n_envs: Parallel evaluation envs when ``eval_env`` is an id.
    :param env_kwargs: Arguments of ``gym.make_vec`` when ``eval_env`` is an id (e.g. ``{"mnist_dir": ...}``).
    :param deterministic: Act with the mean action; the default samples actions, the authors' evaluation protocol.
    :param log_path: Optional CSV file that receives one row per evaluation.
    :param seed: Seeds each evaluation (envs and action sampling) from this and the env step, so that same-seed runs
        evaluate alike; default: the model's seed (an unseeded model evaluates unseeded).
    """

    model: ActivePerceptionBase  # type: ignore[assignment]  # one of this package's algorithms

    def __init__(
        self,
        eval_env: Any,
        eval_freq: int = 10_000,
        num_episodes: int = 100,
        n_envs: int = 16,
        env_kwargs: dict[str, Any] | None = None,
        deterministic: bool = False,
        log_path: str | os.PathLike | None = None,
        seed: int | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        env_id = evaluation_env_id(eval_env) if isinstance(eval_env, str) else eval_env
        self.eval_env = make_active_perception_vec_env(env_id, n_envs, env_kwargs)
        self.eval_freq = eval_freq
        self.num_episodes = num_episodes
        self.deterministic = deterministic
        self.log_path = Path(log_path) if log_path else None
        self.seed = seed
        self.last_results: dict[str, float] = {}
        self._next_eval: int | None = None

    def _init_callback(self) -> None:
        # A resumed run starts at its checkpoint's step: rows written after it (or any, for a run started afresh in
        # the same folder) would be repeated.
        if self.log_path is not None:
            truncate_csv(self.log_path, self.model.num_timesteps)

    def _on_step(self) -> bool:
        if self._next_eval is None:
            self._next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        if self.num_timesteps >= self._next_eval:
            self._next_eval += self.eval_freq
            self.evaluate()
        return True

    def evaluate(self) -> dict[str, float]:
        run_seed = self.model.seed if self.seed is None else self.seed
        # One seed per (run seed, env step): every evaluation differs from the others, and repeats across runs.
        seed = None if run_seed is None else episode_seed(run_seed, self.model.num_timesteps)
        self.last_results = evaluate_active_perception(
            self.model, self.eval_env, self.num_episodes, self.deterministic, seed
        )
        for name, value in self.last_results.items():
            if "_glance_" not in name or name.startswith(("accuracy", "correct_label_prob", "error")):
                self.logger.record(f"eval/{name}", value)
        if self.log_path is not None:
            self._append_csv(self.num_timesteps, self.last_results)
        if self.verbose:
            headline = {k: round(v, 3) for k, v in self.last_results.items() if k.endswith(("_final", "_avg"))}
            print(f"eval @ {self.num_timesteps}: {headline}")
        return self.last_results

    def _append_csv(self, step: int, results: dict[str, float]) -> None:
        assert self.log_path is not None
        new_file = not self.log_path.exists()
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with self.log_path.open("a") as file:
            if new_file:
                file.write(",".join(["step", *results]) + "\n")
            file.write(",".join([str(step), *(f"{v:.6g}" for v in results.values())]) + "\n")
            file.flush()
            os.fsync(file.fileno())


def truncate_csv(path: Path, last_step: int) -> None:
    """Drop the rows of a CSV whose first column (the env step) is after ``last_step``, atomically."""
    if not path.exists():
        return
    lines = path.read_text().splitlines()
    kept = lines[:1] + [line for line in lines[1:] if line and int(float(line.split(",", 1)[0])) <= last_step]
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text("\n".join(kept) + "\n")
    os.replace(temporary, path)


class AtomicCheckpointCallback(BaseCallback):
    """Every ``save_freq`` env steps, write a checkpoint that is one unit: the model and (if asked) its replay buffer
    under names stamped with the step, then ``<path>.json``, a manifest naming both, renamed into place last.

    A run killed at any point leaves the previous manifest and the pair it names intact (older pairs are deleted only
    after the new manifest is in place), so :func:`load_checkpoint` never sees a model and a buffer of different
    steps; it and ``learn(..., reset_num_timesteps=False)`` resume the run.

    A resumed run gives the same curve as one never stopped: checkpoints are written between an update round and the
    next env step, with the random generators' states, at the first step after ``save_freq`` where every sub-env's
    episode has ended (within one episode's worth of steps; otherwise at once, and the running episodes are dropped),
    and the run then restarts its envs from seeds of (seed, step) as a resumed run does (``restart_episodes()``). A
    run that reaches its ``total_timesteps`` writes its final state as the last checkpoint.

    :param save_freq: Env steps between checkpoints.
    :param path: Checkpoint path without suffix: ``<path>.json``, ``<path>-<step>.zip`` and, with the buffer,
        ``<path>-<step>_replay_buffer.npz``.
    :param save_replay_buffer: Also write the replay buffer (off-policy algorithms).
    """

    model: ActivePerceptionBase  # type: ignore[assignment]  # one of this package's algorithms

    def __init__(self, save_freq: int, path: str | os.PathLike, save_replay_buffer: bool = False, verbose: int = 0):
        super().__init__(verbose)
        self.save_freq = save_freq
        self.path = Path(path)
        self.save_replay_buffer = save_replay_buffer
        self._next_save = 0

    def _on_training_start(self) -> None:
        self._next_save = (self.num_timesteps // self.save_freq + 1) * self.save_freq

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        # Here the last env step has been stored and its updates made: the state a resumed run starts from.
        if self.num_timesteps < self._next_save:
            return
        overdue = self.num_timesteps >= self._next_save + (self.model.max_episode_steps + 1) * self.model.n_envs
        if self.model.between_episodes() or overdue:
            self._checkpoint()

    def _on_training_end(self) -> None:
        # A finished run keeps its final state, to be extended later; a stopped one resumes from its last checkpoint.
        if self.num_timesteps >= self.model._total_timesteps:
            self._checkpoint()

    def _checkpoint(self) -> None:
        self.save()
        self.model.restart_episodes()
        self._next_save = (self.num_timesteps // self.save_freq + 1) * self.save_freq

    def save(self) -> None:
        save_checkpoint(self.model, self.path, self.save_replay_buffer)


def checkpoint_manifest(path: str | os.PathLike) -> Path:
    """The manifest ``<path>.json`` of the checkpoint at ``path`` (which has no suffix of its own)."""
    path = Path(path)
    return path.with_name(path.name + ".json")


def save_checkpoint(model: Any, path: str | os.PathLike, save_replay_buffer: bool = False) -> Path:
    """Write the checkpoint unit that :class:`AtomicCheckpointCallback` describes; returns the manifest's path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    step = model.num_timesteps
    stem = f"{path.name}-{step}"
    manifest = {"step": step, "algorithm": type(model).__name__, "model": f"{stem}.zip", "replay_buffer": None}
    model.save(path.with_name(stem))  # atomic itself
    if save_replay_buffer:
        manifest["replay_buffer"] = model.save_replay_buffer(path.with_name(f"{stem}_replay_buffer")).name
    manifest_path = checkpoint_manifest(path)
    temporary = manifest_path.with_name(manifest_path.name + ".tmp")
    with temporary.open("w") as file:
        json.dump(manifest, file)
        file.flush()
        os.fsync(file.fileno())
    os.replace(temporary, manifest_path)
    kept = {manifest["model"], manifest["replay_buffer"]}
    ours = re.compile(rf"{re.escape(path.name)}-\d+(\.zip|_replay_buffer\.npz)(\.tmp)?")
    for old in path.parent.iterdir():
        if ours.fullmatch(old.name) and old.name not in kept:
            old.unlink()
    return manifest_path


def load_checkpoint(algorithm: type[ActivePerceptionBase], path: str | os.PathLike, **load_kwargs: Any) -> Any | None:
    """The model (and replay buffer) of the checkpoint whose manifest is ``<path>.json``, or None if there is none.

    :param algorithm: The class to load with (``AppleSAC``, ...); a checkpoint of another class raises ``ValueError``.
    :param load_kwargs: Arguments of ``load`` (``env``, ``device``, ``tensorboard_log``, ...); without ``env``, give
        the model one with ``set_env`` before ``learn``.
    """
    path = Path(path)
    manifest_path = checkpoint_manifest(path)
    if not manifest_path.exists():
        return None
    try:
        manifest = json.loads(manifest_path.read_text())
        model_file, buffer_file, step = manifest["model"], manifest["replay_buffer"], int(manifest["step"])
    except (ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{manifest_path} is not a checkpoint manifest ({error}); delete it to start afresh.") from error
    if manifest.get("algorithm") is not None and current_class_name(manifest["algorithm"]) != algorithm.__name__:
        raise ValueError(f"{manifest_path} is a checkpoint of {manifest['algorithm']}, not of {algorithm.__name__}.")
    model = algorithm.load(path.with_name(model_file), **load_kwargs)
    if model.num_timesteps != step:
        raise ValueError(f"{path.with_name(model_file)} is at step {model.num_timesteps}, its manifest says {step}.")
    if buffer_file is not None:
        model.load_replay_buffer(path.with_name(buffer_file))
    return model
