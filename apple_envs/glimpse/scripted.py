"""A scripted CircleSquare agent: it follows the background gradient and predicts by exact Bayesian inference.

It is a reference point, not a learner (like the heuristic of gymnasium's LunarLander): it shows how much a task's
observations can tell, which is what a learned APPLE agent has to discover for itself.
"""

from __future__ import annotations

import numpy as np

from apple_envs.glimpse.circle_square import CircleSquareVectorEnv
from apple_envs.glimpse.glimpse_env import bilinear_glimpses, project_to_unit_disk

OBJECT_VALUE = 0.999
CONSISTENCY_TOLERANCE = 1e-3
PROBABILITY_FLOOR = 1e-3


class CircleSquareScriptedAgent:
    """Acts in a :class:`CircleSquareVectorEnv` with a scripted motion and the Bayes-optimal prediction.

    Prediction: every (label, object centre) pair of the task is a hypothesis with equal prior. A hypothesis stays
    possible while the image it implies reproduces every glimpse seen so far; the predicted class probability is the
    share of possible hypotheses with that label.

    Motion (``policy="gradient"``): climb the background gradient until the glimpse touches the object, then head for
    a corner of the most likely object position, where a square has object pixels and a circle has none.
    ``policy="random"`` moves uniformly at random instead, with the same predictor.

    :param env: The (unwrapped) batched CircleSquare env to act in.
    :param policy: ``"gradient"`` or ``"random"``.
    :param seed: Seed of the random policy.
    """

    def __init__(self, env: CircleSquareVectorEnv, policy: str = "gradient", seed: int | None = None):
        if policy not in ("gradient", "random"):
            raise ValueError(f"policy must be 'gradient' or 'random', got {policy!r}.")
        self.env = env
        self.policy = policy
        self.rng = np.random.default_rng(seed)
        dataset = env.circle_square_images
        all_indices = np.arange(len(dataset))
        self.hypothesis_images, self.hypothesis_labels = dataset.get_batch(all_indices)
        row_col = dataset.object_center(all_indices)
        self.hypothesis_centers = row_col[:, ::-1]  # (x, y) pixels, like the glimpse centres
        self.possible = np.ones((env.num_envs, len(all_indices)), dtype=bool)

    def _update_beliefs(self, observation: dict[str, np.ndarray]) -> None:
        starting = observation["time_step"] <= -1.0
        self.possible[starting] = True
        centers = self.env.to_pixels(observation["glimpse_pos"].astype(np.float64))
        for i in range(self.env.num_envs):
            candidates = np.flatnonzero(self.possible[i])
            expected = bilinear_glimpses(
                self.hypothesis_images[candidates],
                np.broadcast_to(centers[i], (len(candidates), 2)),
                self.env.glimpse_offsets,
            )
            error = np.abs(expected - observation["glimpse"][i]).reshape(len(candidates), -1).max(axis=1)
            self.possible[i, candidates[error > CONSISTENCY_TOLERANCE]] = False

    def _circle_probability(self) -> np.ndarray:
        possible_circles = (self.possible & (self.hypothesis_labels == 1)).sum(axis=1)
        return possible_circles / np.maximum(self.possible.sum(axis=1), 1)

    def _gradient_motion(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        glimpse = observation["glimpse"][..., 0]
        uphill = np.stack(
            [(glimpse[:, :, -1] - glimpse[:, :, 0]).mean(axis=1), (glimpse[:, -1, :] - glimpse[:, 0, :]).mean(axis=1)],
            axis=-1,
        )
        motion = uphill / np.maximum(np.linalg.norm(uphill, axis=-1, keepdims=True), 1e-9)
        on_object = (glimpse >= OBJECT_VALUE).any(axis=(1, 2))
        for i in np.flatnonzero(on_object):
            center = self.hypothesis_centers[self.possible[i]].mean(axis=0)
            # The corner towards the image centre always lies within reach of the glimpse.
            towards_middle = np.sign(self.env.image_center - center + 1e-9)
            corner = center + towards_middle * 0.45 * self.env.circle_square_images.object_size
            target = (corner - self.env.image_center) / self.env.position_limit
            motion[i] = (target - observation["glimpse_pos"][i]) / self.env.max_step_length
        return project_to_unit_disk(motion)

    def act(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The batched action ``{"action", "prediction"}`` for a batched observation."""
        self._update_beliefs(observation)
        p_circle = np.clip(self._circle_probability(), PROBABILITY_FLOOR, 1.0 - PROBABILITY_FLOOR)
        logits = np.log(np.stack([1.0 - p_circle, p_circle], axis=-1)).astype(np.float32)
        if self.policy == "random":
            motion = self.rng.uniform(-1.0, 1.0, size=(self.env.num_envs, 2))
        else:
            motion = self._gradient_motion(observation)
        return {"action": motion.astype(np.float32), "prediction": logits}


def evaluate_agent(
    agent: CircleSquareScriptedAgent, num_episodes: int, seed: int = 0, progress: bool = False
) -> dict[str, float]:
    """Run whole episodes in the agent's env and return the mean final and average accuracy.

    :param num_episodes: Episodes to run (rounded up to a multiple of the env's ``num_envs``).
    :param progress: Show a tqdm progress bar.
    """
    env = agent.env
    rounds = -(-num_episodes // env.num_envs)
    final, average = [], []
    iterator = range(rounds)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=f"{agent.policy} policy", unit="episode", unit_scale=env.num_envs)
    for round_index in iterator:
        observation, _ = env.reset(seed=seed + round_index * env.num_envs)
        accuracies = []
        for _ in range(env.step_limit):
            observation, _, _, _, info = env.step(agent.act(observation))
            accuracies.append(info["prediction"]["metrics"]["accuracy"])
        final.append(accuracies[-1])
        average.append(np.mean(accuracies, axis=0))
    return {"final_accuracy": float(np.mean(final)), "average_accuracy": float(np.mean(average))}
