"""Write a new active-perception task on the protocol and train AppleCrossQ on it unchanged.

    python examples/custom_env.py --steps 20000

The task, "find the beacon": a beacon sits at a hidden position in the unit square; the agent moves a sensor that
reads a noisy signal strength exp(-d^2 / 0.05) at its position, and predicts the beacon's position (a regression,
scored by the MSE normalized by the variance of a uniform position).
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np

from apple_envs import ActivePerceptionVectorEnv, MSELoss
from sb3_apple import AppleCrossQ
from sb3_apple.common.evaluation import evaluate_active_perception
from sb3_apple.common.vec_env import make_active_perception_vec_env
from sb3_apple.cli.common import HelpFormatter


class BeaconVectorEnv(ActivePerceptionVectorEnv):
    """Find the beacon: locate a hidden point from noisy signal strengths along a sensor path.

    ## Action Space
    ``Dict(action=Box(-1, 1, (2,)), prediction=Box(-inf, inf, (2,)))``: the sensor move (times 0.1) and the
    predicted beacon position.

    ## Observation Space
    ``Dict(signal=Box(-inf, inf, (1,)), sensor_pos=Box(0, 1, (2,)), time_step=Box(-1, 1, ()))``.

    ## Rewards
    ``-1e-3 * ||action||^2`` minus the MSE of the prediction divided by 1/12 (a blind guess costs 1).

    ## Starting State
    Beacon and sensor uniformly in the unit square.

    ## Episode End
    Terminates after ``step_limit`` steps.
    """

    def __init__(self, num_envs: int, step_limit: int = 16, noise: float = 0.05, render_mode: str | None = None):
        observation_space = gym.spaces.Dict(
            {
                "signal": gym.spaces.Box(-np.inf, np.inf, (1,), np.float32),
                "sensor_pos": gym.spaces.Box(0.0, 1.0, (2,), np.float32),
                "time_step": gym.spaces.Box(-1.0, 1.0, (), np.float32),
            }
        )
        super().__init__(
            num_envs,
            observation_space,
            gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
            gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
            gym.spaces.Box(0.0, 1.0, (2,), np.float32),
            MSELoss(target_std=np.sqrt(1 / 12)),
            render_mode,
        )
        self.step_limit, self.noise = step_limit, noise
        self.beacons = np.zeros((num_envs, 2))
        self.sensors = np.zeros((num_envs, 2))
        self.time_steps = np.zeros(num_envs, dtype=np.int64)

    def _reset_envs(self, mask: np.ndarray) -> None:
        for i in np.flatnonzero(mask):
            self.beacons[i], self.sensors[i] = self.env_rngs[i].uniform(0, 1, size=(2, 2))
        self.time_steps[mask] = 0

    def _advance(self, inner_action: np.ndarray, prediction: Any, active: np.ndarray):
        moved = np.clip(self.sensors + 0.1 * inner_action, 0.0, 1.0)
        self.sensors = np.where(active[:, None], moved, self.sensors)
        self.time_steps += active
        terminated = active & (self.time_steps >= self.step_limit)
        return -1e-3 * np.sum(inner_action**2, axis=-1), terminated, np.zeros(self.num_envs, dtype=bool)

    def _observe(self) -> dict[str, np.ndarray]:
        distance_sq = np.sum((self.sensors - self.beacons) ** 2, axis=-1)
        noise = np.array([rng.normal(0.0, self.noise) for rng in self.env_rngs])
        return {
            "signal": (np.exp(-distance_sq / 0.05) + noise)[:, None].astype(np.float32),
            "sensor_pos": self.sensors.astype(np.float32),
            "time_step": (2.0 * self.time_steps / self.step_limit - 1.0).astype(np.float32),
        }

    def _prediction_target(self) -> np.ndarray:
        return self.beacons.copy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--steps", type=int, default=20_000, help="env steps to train for")
    parser.add_argument("--eval-episodes", type=int, default=200, help="evaluation episodes")
    args = parser.parse_args()

    model = AppleCrossQ(BeaconVectorEnv(4), learning_starts=min(5000, args.steps // 2))
    model.learn(args.steps, progress_bar=True)
    results = evaluate_active_perception(
        model, make_active_perception_vec_env(BeaconVectorEnv(16)), args.eval_episodes
    )
    print(f"beacon position error after {args.steps} steps: final {results['error_final']:.3f}, "
          f"average {results['error_avg']:.3f} (a blind guess of the centre: about 0.38)")


if __name__ == "__main__":
    main()
