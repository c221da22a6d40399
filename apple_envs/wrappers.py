"""Wrappers that change the protocol of an active-perception env without copying the env."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from apple_envs.core import (
    ActivePerceptionActionSpace,
    ActivePerceptionVectorEnv,
    ProtocolSpaces,
    VectorProtocolSpaces,
    empty_prediction_space,
    score_prediction,
    validate_action,
)
from apple_envs.losses import LossFn, WeightedLoss, ZeroLoss


class SparseLabelVectorWrapper(VectorProtocolSpaces, gym.vector.VectorWrapper):
    """The ``-sparse`` variant of a task: the loss weight ``w_t`` is 0 except at the last step of an episode.

    As in ap_gym, the target becomes ``{"target": <label>, "weight": w_t}`` and the loss a :class:`WeightedLoss`, so
    ``reward == base_reward - w_t * loss`` and an algorithm that stores targets recomputes sparse rewards unchanged.
    The metrics still describe every step's prediction.

    :param env: A batched active-perception env.
    """

    def __init__(self, env: ActivePerceptionVectorEnv):
        super().__init__(env)
        self.single_prediction_target_space = gym.spaces.Dict(
            {
                "target": env.single_prediction_target_space,
                "weight": gym.spaces.Box(0.0, 1.0, shape=(), dtype=np.float32),
            }
        )
        self.prediction_target_space = batch_space(self.single_prediction_target_space, env.num_envs)
        self.loss_fn = WeightedLoss(env.loss_fn)

    def step(self, action: dict[str, Any]) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict]:
        observation, _, terminated, truncated, info = self.env.step(action)
        weight = (terminated | truncated).astype(np.float32)
        prediction_info = info["prediction"]
        info["prediction"] = {
            "target": {"target": prediction_info["target"], "weight": weight},
            "loss": prediction_info["loss"] * weight,
            "metrics": prediction_info["metrics"],
        }
        reward = info["base_reward"] - info["prediction"]["loss"]
        return observation, reward, terminated, truncated, info


class ActivePerceptionWrapper(ProtocolSpaces, gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Give any gymnasium env the active-perception protocol, so that AppleSAC/AppleCrossQ train it with their memory.

    Without ``target_fn`` the prediction is empty and the loss 0: the algorithms become a recurrent (transformer or
    LSTM) SAC/CrossQ for partially observed tasks. With ``target_fn``, the label it reads from the env at each step is
    scored by ``loss_fn``.

    The observation becomes a Dict: the env's own (its keys if it is a Dict, else ``observation``) plus ``time_step``
    ``2 t / T - 1`` with ``T = max_episode_steps``. Rewards, termination and truncation are the env's; the reward
    gains the term ``-loss``.

    :param env: The env; it needs a step limit (``max_episode_steps`` or its spec's).
    :param target_fn: ``target_fn(env)`` returns the label of the current step; ``None`` for no prediction.
    :param prediction_space: The prediction's Box (needed with ``target_fn``).
    :param prediction_target_space: The space of the labels (needed with ``target_fn``).
    :param loss_fn: The loss of a prediction against a label (needed with ``target_fn``).
    :param max_episode_steps: The step limit ``T``; default: ``env.spec.max_episode_steps``.
    """

    def __init__(
        self,
        env: gym.Env,
        target_fn: Callable[[gym.Env], Any] | None = None,
        prediction_space: gym.spaces.Box | None = None,
        prediction_target_space: gym.Space | None = None,
        loss_fn: LossFn | None = None,
        max_episode_steps: int | None = None,
    ):
        gym.utils.RecordConstructorArgs.__init__(
            self,
            target_fn=target_fn,
            prediction_space=prediction_space,
            prediction_target_space=prediction_target_space,
            loss_fn=loss_fn,
            max_episode_steps=max_episode_steps,
        )
        super().__init__(env)
        if target_fn is None:
            prediction_space, prediction_target_space, loss_fn = empty_prediction_space(), empty_prediction_space(), ZeroLoss()
        elif prediction_space is None or prediction_target_space is None or loss_fn is None:
            raise ValueError("With a target_fn, pass its prediction_space, prediction_target_space and loss_fn too.")
        step_limit = max_episode_steps or (env.spec.max_episode_steps if env.spec else None)
        if not step_limit:
            raise ValueError(f"{env} has no step limit; pass max_episode_steps=... (time_step needs it).")
        self.step_limit: int = step_limit
        self.target_fn = target_fn
        self.action_space = ActivePerceptionActionSpace(env.action_space, prediction_space)
        self.prediction_target_space = prediction_target_space
        self.loss_fn: LossFn = loss_fn
        inner = env.observation_space
        spaces = dict(inner.spaces) if isinstance(inner, gym.spaces.Dict) else {"observation": inner}
        if "time_step" in spaces:
            raise ValueError(f"{env} already observes a 'time_step'; it needs no ActivePerceptionWrapper.")
        self.observation_space = gym.spaces.Dict({**spaces, "time_step": gym.spaces.Box(-1.0, 1.0, (), np.float32)})
        self._time_step = 0

    def _observation(self, observation: Any) -> dict[str, Any]:
        observation = dict(observation) if isinstance(observation, Mapping) else {"observation": observation}
        observation["time_step"] = np.array(2.0 * self._time_step / self.step_limit - 1.0, dtype=np.float32)
        return observation

    def _target(self) -> Any:
        return self.target_fn(self.env) if self.target_fn is not None else np.zeros(0, np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        observation, info = self.env.reset(seed=seed, options=options)
        self._time_step = 0
        return self._observation(observation), info

    def step(self, action: dict[str, Any]) -> tuple[dict, float, bool, bool, dict]:
        inner_action, prediction = validate_action(action, self.action_space)
        target = self._target()  # the label of the step the prediction was made in
        observation, base_reward, terminated, truncated, info = self.env.step(inner_action)
        self._time_step += 1
        loss, prediction_info = score_prediction(self.loss_fn, prediction, target, ())
        info = {**info, "base_reward": float(base_reward), "prediction": prediction_info}
        return self._observation(observation), float(base_reward - loss), terminated, truncated, info
