"""Memory SAC for any POMDP: AppleSAC against SB3's plain SAC on Pendulum-v1 without its angular velocity.

    python benchmarks/pomdp_pendulum.py --steps 10000 --seeds 0 1

Both see only (cos theta, sin theta), so the velocity must be inferred from the history. AppleSAC gets the protocol
from `apple_envs.ActivePerceptionWrapper` with an empty prediction, i.e. it is a transformer-memory SAC; SB3's SAC
gets the same masked observation without memory. Both use their own defaults except AppleSAC's batch (episodes) and
learning start, given here. For scale, two references: a uniformly random policy and SB3's SAC on the full
observation (velocity included). Prints the mean evaluation return over 10 episodes per seed, and the wall time.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers import TransformObservation
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from apple_envs import ActivePerceptionWrapper
from sb3_apple import AppleSAC
from sb3_apple.common.evaluation import evaluate_active_perception
from sb3_apple.common.vec_env import make_active_perception_vec_env
from sb3_apple.cli.common import HelpFormatter


def masked_pendulum() -> gym.Env:
    """Pendulum-v1 observing (cos theta, sin theta) only."""
    return TransformObservation(gym.make("Pendulum-v1"), lambda o: o[:2], gym.spaces.Box(-1.0, 1.0, (2,), np.float32))


def run_apple_sac(steps: int, seed: int, episodes: int, batch_size: int, learning_starts: int) -> float:
    model = AppleSAC(ActivePerceptionWrapper(masked_pendulum()), seed=seed, batch_size=batch_size,
                     learning_starts=learning_starts, initial_utd=1.0, final_utd=1.0, torch_threads=torch.get_num_threads())
    model.learn(steps)
    env = make_active_perception_vec_env(ActivePerceptionWrapper(masked_pendulum()))
    return evaluate_active_perception(model, env, episodes)["return"]


def run_sb3_sac(steps: int, seed: int, episodes: int, learning_starts: int, masked: bool = True) -> float:
    make_env = masked_pendulum if masked else lambda: gym.make("Pendulum-v1")
    model = SAC("MlpPolicy", make_env(), seed=seed, learning_starts=learning_starts)
    model.learn(steps)
    return float(evaluate_policy(model, Monitor(make_env()), n_eval_episodes=episodes)[0])


def run_random(seed: int, episodes: int) -> float:
    env = gym.make("Pendulum-v1")
    env.action_space.seed(seed)
    returns = []
    for episode in range(episodes):
        env.reset(seed=seed * episodes + episode)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


METHODS = {
    "apple_sac": "AppleSAC (memory)",
    "sac": "SB3 SAC (no memory)",
    "random": "random policy",
    "sac_full": "SB3 SAC (full obs.)",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--steps", type=int, default=10_000, help="env steps per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of every method")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes")
    parser.add_argument("--batch-size", type=int, default=2, help="AppleSAC batch, in 200-step episodes")
    parser.add_argument("--learning-starts", type=int, default=1000, help="random steps before updates")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS), help="what to train")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"masked Pendulum-v1, {args.steps} steps, evaluation return over {args.episodes} episodes")
    runs = {
        "apple_sac": lambda seed: run_apple_sac(args.steps, seed, args.episodes, args.batch_size, args.learning_starts),
        "sac": lambda seed: run_sb3_sac(args.steps, seed, args.episodes, args.learning_starts),
        "random": lambda seed: run_random(seed, args.episodes),
        "sac_full": lambda seed: run_sb3_sac(args.steps, seed, args.episodes, args.learning_starts, masked=False),
    }
    for agent in args.methods:
        name, start = METHODS[agent], time.perf_counter()
        returns = [runs[agent](seed) for seed in args.seeds]
        minutes = (time.perf_counter() - start) / 60
        print(f"{name:<22} return {np.mean(returns):8.1f} +- {np.std(returns):6.1f} "
              f"(seeds {args.seeds}, {minutes:.1f} min)", flush=True)


if __name__ == "__main__":
    main()
