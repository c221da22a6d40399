"""Env steps per second of acting (``predict``) with the backbone's cache against recomputing the episode.

    python benchmarks/acting_throughput.py                  # Toolbox-v0 (64 steps) and the masked Pendulum (200)
    python benchmarks/acting_throughput.py --episodes 2 --threads 1

Both ways run in the same process, one after the other, on the same envs and the same untrained AppleCrossQ, so the
ratio is measured side by side. Incremental acting steps the backbone once per env step on the transformer's cached
keys and values (O(1) per step); the reference recomputes the backbone over the whole episode so far (O(t) per step,
O(T^2) per episode). The env's own stepping is included, as in training.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers import TransformObservation

import apple_envs  # noqa: F401  (registers the ids)
from apple_envs import ActivePerceptionWrapper
from sb3_apple import AppleCrossQ
from sb3_apple.cli.common import HelpFormatter


def masked_pendulum() -> gym.Env:
    """Pendulum-v1 without its angular velocity (200 steps), as benchmarks/pomdp_pendulum.py."""
    return TransformObservation(gym.make("Pendulum-v1"), lambda o: o[:2], gym.spaces.Box(-1.0, 1.0, (2,), np.float32))


TASKS = {"Toolbox-v0": lambda: "Toolbox-v0", "masked Pendulum-v1": lambda: ActivePerceptionWrapper(masked_pendulum())}


def steps_per_second(model: AppleCrossQ, incremental: bool, episodes: int) -> float:
    model.incremental_acting = incremental
    env = model.env
    observation = env.reset()
    state, finished, steps = None, 0, 0
    start = time.perf_counter()
    while finished < episodes * env.num_envs:
        action, state = model.predict(observation, state)
        observation, _, dones, _ = env.step(action)
        state.start_episodes(dones)
        finished += int(dones.sum())
        steps += env.num_envs
    return steps / (time.perf_counter() - start)


def cpu_model() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--episodes", type=int, default=2, help="episodes per env and way")
    parser.add_argument("--n-envs", type=int, default=4, help="sub-envs acting at once")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"CPU: {cpu_model()}, torch {torch.__version__}, {args.threads} thread(s)")
    for name, make in TASKS.items():
        model = AppleCrossQ(make(), n_envs=args.n_envs, seed=0)
        full = steps_per_second(model, False, args.episodes)
        cached = steps_per_second(model, True, args.episodes)
        print(f"{name:20s} ({model.max_episode_steps:3d} steps): recomputed {full:8.1f} env steps/s, "
              f"cached {cached:8.1f}, ratio {cached / full:5.2f}x")


if __name__ == "__main__":
    main()
