"""How noisy is a CircleSquareHideAndSeek base-return evaluation? Ours against ap_gym's env, without training.

    python benchmarks/hide_and_seek_noise.py --episodes 16000

For a random policy and for one that never moves, prints the mean base return (the sum of the base reward over a
32-step episode), its standard error and the per-episode standard deviation, for our env and, when ap_gym is installed,
for ap_gym's. Both means should be 0 (squares and circles are equally likely, and the distance term is +d for one and
-d for the other); the per-episode deviation tells how many evaluation episodes a curve needs before differences of
one or two units of base return are real.
"""

from __future__ import annotations

import argparse
import importlib.util

import gymnasium as gym
import numpy as np

import apple_envs  # noqa: F401  (registers the ids)
from sb3_apple.cli.common import HelpFormatter


def base_returns(env: gym.vector.VectorEnv, episodes: int, move: bool, seed: int) -> np.ndarray:
    env.action_space.seed(seed)
    env.reset(seed=seed)
    running, finished = np.zeros(env.num_envs), []
    while len(finished) < episodes:
        action = env.action_space.sample()
        if not move:
            action["action"] = np.zeros_like(action["action"])
        _, _, terminated, truncated, info = env.step(action)
        running += info["base_reward"]
        for index in np.flatnonzero(terminated | truncated):
            finished.append(running[index])
            running[index] = 0.0
    return np.array(finished[:episodes])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--episodes", type=int, default=16_000, help="episodes per policy")
    parser.add_argument("--n-envs", type=int, default=64, help="batched envs")
    args = parser.parse_args()
    envs = {"ours": "apple_envs/CircleSquareHideAndSeek-v0"}
    if importlib.util.find_spec("ap_gym") is not None:
        import ap_gym  # noqa: F401  (registers its ids)

        envs["ap_gym"] = "CircleSquareHideAndSeek-v0"  # importing ap_gym re-registers the plain id as its own
    print(f"{'env':<8} {'policy':<7} {'mean':>7} {'std. error':>10} {'per-episode std':>15}")
    for name, env_id in envs.items():
        env = gym.make_vec(env_id, num_envs=args.n_envs, vectorization_mode="vector_entry_point")
        for policy, move in (("random", True), ("still", False)):
            returns = base_returns(env, args.episodes, move, seed=0 if move else 1)
            error = returns.std() / np.sqrt(len(returns))
            print(f"{name:<8} {policy:<7} {returns.mean():7.2f} {error:10.2f} {returns.std():15.1f}", flush=True)


if __name__ == "__main__":
    main()
