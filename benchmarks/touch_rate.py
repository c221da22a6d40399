"""How often a policy's touches reach the object, beside uniform random touches, on a tactile env's test split.

    python benchmarks/touch_rate.py --model runs/sac.zip --method sac --env TactileMNIST-v0 --episodes 96

A step counts as a touch when its sensor image differs from the sensor's empty image (nothing pressed) by more than
a threshold, given as a fraction of the image's range (0.02 of 255 is 5 grey levels). Both policies run the same
episodes: the env is seeded alike for each, and which object an episode shows does not depend on the actions. Prints
the touch rate per threshold for the model (actions sampled, as in evaluation) and for random actions, the share of
steps each leaves the sensor at the edge of its range, and the mean and spread of the model's actions. Use it when
a trained policy's predictor does not beat random touches: it tells whether the policy touches the object at all,
and whether it has drifted into a side of the plate.

It also prints the model's prediction loss (the env's, read as base reward less reward) on the steps that touch and
on those that do not, under random touches and under the model's own: while the predictor is still near uniform,
this says whether the reward could have taught the policy to seek or avoid the object.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from sb3_apple.common.evaluation import evaluation_env_id
from sb3_apple.common.vec_env import make_active_perception_vec_env
from sb3_apple.cli.common import HelpFormatter
from sb3_apple.experiments.methods import METHODS

THRESHOLDS = (0.02, 0.04, 0.08, 0.16)
EDGE = 0.999  # |sensor_pos| in x or y at which the sensor stands at the edge of its range (1 is the limit itself)


class TouchStatistics(NamedTuple):
    """What :func:`touch_rates` measured over its episodes."""

    rates: np.ndarray  # the touch rate at each of THRESHOLDS
    actions: np.ndarray  # the actions taken, (steps, action_dims)
    loss_touching: float  # the mean prediction loss on the steps that touch (at the lowest threshold)
    loss_not_touching: float  # ... and on those that do not
    at_edge: float  # the share of steps whose sensor stands at the edge of its range in x or y


def touch_rates(
    env_id: str, model: Any | None, episodes: int, num_envs: int = 16, seed: int = 0, random_actions: bool = False
) -> TouchStatistics:
    """Run ``episodes`` whole episodes with the model's sampled actions (uniform random ones with ``random_actions``
    or without a model) and its predictions (zeros without a model), and measure its touches."""
    vector_env = gym.make_vec(env_id, num_envs=num_envs)
    sensor = getattr(vector_env.unwrapped, "sensor", None)
    if sensor is None:
        vector_env.close()
        raise SystemExit(f"{env_id} has no tactile sensor (its vector env has no .sensor): touch rates need one.")
    empty_image = np.asarray(sensor.empty_image)
    image_range = 255.0 if empty_image.dtype == np.uint8 else 1.0
    empty = empty_image.astype(np.float32)
    action_space, prediction_space = (vector_env.single_action_space[key] for key in ("action", "prediction"))
    generator = np.random.default_rng(seed)
    env = make_active_perception_vec_env(vector_env)
    env.seed(seed)
    observation = env.reset()
    state, episode_start = None, np.ones(num_envs, dtype=bool)
    deviations, edges, actions, losses, finished = [], [], [], [], 0
    while finished < episodes:
        images = observation["sensor_img"].astype(np.float32)
        deviations.append(np.abs(images - empty).reshape(num_envs, -1).max(axis=1) / image_range)
        edges.append(np.abs(observation["sensor_pos"][:, :2]).max(axis=1) >= EDGE)
        if model is None:
            action = {"prediction": np.zeros((num_envs, *prediction_space.shape), dtype=np.float32)}
        else:
            action, state = model.predict(observation, state, episode_start, deterministic=False)
            action = dict(action)
        if model is None or random_actions:
            uniform = generator.uniform(action_space.low, action_space.high, (num_envs, *action_space.shape))
            action["action"] = uniform.astype(np.float32)
        actions.append(np.asarray(action["action"]))
        observation, reward, dones, infos = env.step(action)
        losses.append(np.array([info["base_reward"] for info in infos]) - reward)
        episode_start = dones
        finished += int(dones.sum())
    env.close()
    deviation, loss = np.concatenate(deviations), np.concatenate(losses)
    touched = deviation > THRESHOLDS[0]
    return TouchStatistics(np.array([(deviation > threshold).mean() for threshold in THRESHOLDS]),
                           np.concatenate(actions), float(loss[touched].mean()), float(loss[~touched].mean()),
                           float(np.concatenate(edges).mean()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--model", type=Path, required=True, help="a saved model (.zip)")
    parser.add_argument("--method", choices=sorted(METHODS), default="sac", help="the method that saved the model")
    parser.add_argument("--env", default="TactileMNIST-v0", help="env id (run on its -test split if any)")
    parser.add_argument("--episodes", type=int, default=96, help="episodes per policy")
    parser.add_argument("--seed", type=int, default=0, help="env seed, the same for both policies")
    args = parser.parse_args()

    model = METHODS[args.method].algorithm.load(args.model)
    env_id = evaluation_env_id(args.env)
    print(f"{env_id}, {args.episodes} episodes each; touch = image differs from the empty one by more than")
    print(f"{'policy':<10} " + " ".join(f"{threshold:>6.2f}" for threshold in THRESHOLDS)
          + f"   at edge   {args.method}'s prediction loss: touching / not")
    results = {name: touch_rates(env_id, model, args.episodes, seed=args.seed, random_actions=name == "random")
               for name in ("random", args.method)}
    for name, result in results.items():
        print(f"{name:<10} " + " ".join(f"{rate:>6.3f}" for rate in result.rates)
              + f"   {result.at_edge:>7.3f}   {result.loss_touching:.3f} / {result.loss_not_touching:.3f}")
    actions = results[args.method].actions
    print(f"{args.method} actions: mean {np.round(actions.mean(axis=0), 3)}, std {np.round(actions.std(axis=0), 3)} "
          f"(uniform on [-1, 1]: std 0.577)")


if __name__ == "__main__":
    main()
