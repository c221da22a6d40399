"""Environment steps per second, single and batched, with random actions, and how long the tactile objects take to
build (the first start, into an empty cache) and to load (a later start, from the cache).

    python benchmarks/env_throughput.py                      # the glimpse and tactile tasks
    python benchmarks/env_throughput.py --env CIFAR10-v0     # needs the CIFAR-10 binaries in $APPLE_DATA_DIR
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time

import gymnasium as gym
import numpy as np

import apple_envs  # noqa: F401  (registers the ids)
from sb3_apple.cli.common import HelpFormatter

DEFAULT_IDS = ["CircleSquare-v0", "CircleSquareHideAndSeek-v0", "TactileMNIST-v0", "TactileMNISTVolume-v0", "Toolbox-v0",
               "MHSB-v0"]
# A later start: a new process that finds the objects in the cache
WARM_START = ("import time, gymnasium as gym, apple_envs.tactile, apple_envs.glimpse; t = time.perf_counter(); "
              "gym.make({!r}); print(time.perf_counter() - t)")


def steps_per_second(env: gym.Env | gym.vector.VectorEnv, num_steps: int) -> float:
    """Env steps per second (summed over sub-envs), with actions sampled before timing."""
    num_envs = getattr(env, "num_envs", 1)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(256)]
    env.reset(seed=0)
    start = time.perf_counter()
    for step in range(num_steps):
        _, _, terminated, truncated, _ = env.step(actions[step % len(actions)])
        if num_envs == 1 and not isinstance(env, gym.vector.VectorEnv) and (terminated or truncated):
            env.reset()
    return num_steps * num_envs / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--env", nargs="+", default=DEFAULT_IDS, help="env ids to time")
    parser.add_argument("--steps", type=int, default=5000, help="steps per measurement (batched: steps of the batch)")
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 4, 16], help="batch sizes to time")
    parser.add_argument("--cache", default=None, help="object cache folder (default: a fresh one, to time the build)")
    args = parser.parse_args()
    os.environ["APPLE_ENVS_CACHE"] = args.cache or tempfile.mkdtemp(prefix="apple_envs_bench_")
    print(f"{'id':<32} {'mode':<14} {'steps/s':>10}")
    for env_id in args.env:
        start = time.perf_counter()
        env = gym.make(env_id)
        first_start = time.perf_counter() - start
        later_start = float(subprocess.run([sys.executable, "-c", WARM_START.format(env_id)], capture_output=True,
                                           text=True, check=True, env=os.environ).stdout)
        print(f"{env_id:<32} {'first start':<14} {first_start:>9.2f}s")
        print(f"{env_id:<32} {'later start':<14} {later_start:>9.2f}s")
        rate = steps_per_second(env, args.steps)
        print(f"{env_id:<32} {'gym.make':<14} {rate:>10.0f}")
        for num_envs in args.n_envs:
            rate = steps_per_second(gym.make_vec(env_id, num_envs=num_envs), max(args.steps // num_envs, 50))
            print(f"{env_id:<32} {f'make_vec x{num_envs}':<14} {rate:>10.0f}")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
