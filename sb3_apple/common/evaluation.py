"""Evaluating a model on an active-perception env (as SB3's ``evaluate_policy`` does for plain envs)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from sb3_apple.common.metrics import record_episode_metrics, summarize_episode_metrics
from sb3_apple.common.vec_env import ActivePerceptionVecEnv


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
    observation: Any = env.reset()  # the Dict observation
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
