"""Evaluation and checkpointing for APPLE algorithms (SB3 callbacks)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import save_to_pkl

from sb3_apple.common.algorithm import record_episode_metrics, summarize_episode_metrics
from sb3_apple.common.vec_env import ActivePerceptionVecEnv, make_active_perception_vec_env


def evaluation_env_id(env_id: str) -> str:
    """The held-out ``-test-vN`` twin of an id when one is registered, else the id itself."""
    name, version = env_id.rsplit("-v", 1)
    if name.endswith("-train"):
        name = name[: -len("-train")]
    candidate = f"{name}-test-v{version}"
    return candidate if candidate in gym.registry else env_id


def evaluate_active_perception(
    model: Any, env: ActivePerceptionVecEnv, num_episodes: int, deterministic: bool = False, seed: int | None = None
) -> dict[str, float]:
    """Run ``num_episodes`` whole episodes and summarize their prediction metrics.

    The policy acts without dropout and with running normalization statistics; by default it samples its actions, as
    the authors' evaluation does (their curves are measured so); ``deterministic=True`` takes the mean action instead.
    With a ``seed``, the envs are reset with it and the actions are sampled from a torch generator state of their own
    seeded with it, so that the evaluation repeats exactly and leaves the training's random streams untouched.

    :return: ``<metric>_final``, ``<metric>_avg`` and ``<metric>_glance_<k>`` per metric, plus ``return`` (the
        env's reward, loss included) and ``base_return`` (the base reward only, e.g. HideAndSeek's score).
    """
    if seed is None:
        return _run_evaluation(model, env, num_episodes, deterministic)
    env.seed(seed)
    devices = [model.device] if model.device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(seed)
        return _run_evaluation(model, env, num_episodes, deterministic)


def _run_evaluation(model: Any, env: ActivePerceptionVecEnv, num_episodes: int, deterministic: bool) -> dict[str, float]:
    episodes: list[dict[str, np.ndarray]] = []
    returns: list[float] = []
    base_returns: list[float] = []
    running: list[list[dict[str, float]]] = [[] for _ in range(env.num_envs)]
    running_base = np.zeros(env.num_envs)
    observation = env.reset()
    state, episode_start = None, np.ones(env.num_envs, dtype=bool)
    while len(returns) < num_episodes:
        action, state = model.predict(observation, state, episode_start, deterministic)
        observation, _, dones, infos = env.step(action)
        record_episode_metrics(running, episodes, infos, dones)
        running_base += [info["base_reward"] for info in infos]
        for i in np.flatnonzero(dones):
            returns.append(infos[i]["episode"]["r"])
            base_returns.append(float(running_base[i]))
            running_base[i] = 0.0
        episode_start = dones
    summary = summarize_episode_metrics(episodes[:num_episodes])
    summary["return"] = float(np.mean(returns[:num_episodes]))
    summary["base_return"] = float(np.mean(base_returns[:num_episodes]))
    return summary


class AppleEvalCallback(BaseCallback):
    """Evaluate every ``eval_freq`` env steps on the ``-test`` env (if one exists) and log under ``eval/``.

    :param eval_env: An env id (its ``-test-v0`` twin is used when registered) or an env.
    :param eval_freq: Env steps (summed over training envs) between evaluations.
    :param num_episodes: Episodes per evaluation.
    :param n_envs: Parallel evaluation envs when ``eval_env`` is an id.
    :param deterministic: Act with the mean action; the default samples actions, the authors' evaluation protocol.
    :param log_path: Optional CSV file that receives one row per evaluation.
    :param seed: Seeds each evaluation (envs and action sampling) from this and the env step, so that same-seed runs
        evaluate alike; default: the model's seed (an unseeded model evaluates unseeded).
    """

    def __init__(
        self,
        eval_env: Any,
        eval_freq: int = 10_000,
        num_episodes: int = 100,
        n_envs: int = 16,
        deterministic: bool = False,
        log_path: str | os.PathLike | None = None,
        seed: int | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        env_id = evaluation_env_id(eval_env) if isinstance(eval_env, str) else eval_env
        self.eval_env = make_active_perception_vec_env(env_id, n_envs)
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
        seed = None
        if run_seed is not None:
            seed = int(np.random.SeedSequence([run_seed, self.model.num_timesteps]).generate_state(1)[0])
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
    """Every ``save_freq`` env steps, atomically write ``<path>.zip`` (and the replay buffer, if asked).

    Each file is written to a temporary name and renamed into place, so that a killed run never leaves a truncated
    checkpoint; ``AppleSAC.load(path)`` plus ``load_replay_buffer`` and ``learn(..., reset_num_timesteps=False)``
    resume it.

    :param save_freq: Env steps between checkpoints.
    :param path: Checkpoint path without suffix.
    :param save_replay_buffer: Also write ``<path>_replay_buffer.pkl``.
    """

    def __init__(self, save_freq: int, path: str | os.PathLike, save_replay_buffer: bool = False, verbose: int = 0):
        super().__init__(verbose)
        self.save_freq = save_freq
        self.path = Path(path)
        self.save_replay_buffer = save_replay_buffer
        self._next_save: int | None = None

    def _on_step(self) -> bool:
        if self._next_save is None:
            self._next_save = (self.num_timesteps // self.save_freq + 1) * self.save_freq
        if self.num_timesteps >= self._next_save:
            self._next_save += self.save_freq
            self.save()
        return True

    def save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.save_replay_buffer:
            buffer_path = self.path.with_name(self.path.name + "_replay_buffer.pkl")
            temporary = buffer_path.with_name(buffer_path.name + ".tmp")
            save_to_pkl(temporary, self.model.replay_buffer)
            os.replace(temporary, buffer_path)
        self.model.save(self.path)  # AppleSAC/AppleCrossQ.save is atomic itself
