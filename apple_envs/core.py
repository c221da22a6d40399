"""The active-perception protocol (interface-compatible with ap_gym 0.7).

An active-perception env acts with ``{"action": <inner action>, "prediction": <prediction>}``. Its reward is
``base_reward - loss(prediction, target)`` and its ``info`` holds ``base_reward`` and
``prediction = {"target", "loss", "metrics"}``, so that an algorithm can recompute the loss term with its current
predictor. Every env exposes ``inner_action_space``, ``prediction_space``, ``prediction_target_space`` and
``loss_fn``; behind ``gym.make``'s wrappers, reach them with ``env.unwrapped`` or ``env.get_wrapper_attr``.

The environments of this package are written once, batched, as an :class:`ActivePerceptionVectorEnv`;
:class:`SingleFromVectorEnv` gives the single-env view that ``gym.make`` returns. Users may also write a single env
directly on :class:`ActivePerceptionEnv`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from apple_envs.losses import LossFn

if TYPE_CHECKING:
    from apple_envs.wrappers import SparseLabelVectorWrapper


class ActivePerceptionActionSpace(gym.spaces.Dict):
    """``Dict(action=<inner action space>, prediction=<prediction space>)``."""

    def __init__(
        self,
        inner_action_space: gym.Space,
        prediction_space: gym.Space,
        seed: int | np.random.Generator | None = None,
    ):
        super().__init__({"action": inner_action_space, "prediction": prediction_space}, seed=seed)

    @property
    def inner_action_space(self) -> gym.spaces.Box:
        inner = self["action"]
        if not isinstance(inner, gym.spaces.Box):
            raise TypeError(f"The inner action space must be a Box (continuous control), got {inner}.")
        return inner

    @property
    def prediction_space(self) -> gym.Space:
        return self["prediction"]


@batch_space.register(ActivePerceptionActionSpace)
def _batch_active_perception_action_space(space: ActivePerceptionActionSpace, n: int = 1) -> ActivePerceptionActionSpace:
    # Without this, batching falls back to the plain Dict rule and the batched space loses its two properties.
    return ActivePerceptionActionSpace(
        batch_space(space.inner_action_space, n), batch_space(space.prediction_space, n)
    )


def empty_prediction_space() -> gym.spaces.Box:
    """The prediction space of tasks without a prediction.

    ap_gym uses ``Tuple(())``, which gymnasium's env checker rejects; a Box with no elements passes it and batches
    like every other prediction.
    """
    return gym.spaces.Box(-1.0, 1.0, (0,), np.float32)


def has_prediction(prediction_space: gym.Space) -> bool:
    """False for tasks without a prediction: an empty Box (ours) or an empty Tuple (ap_gym's)."""
    if isinstance(prediction_space, gym.spaces.Tuple):
        return len(prediction_space) > 0
    return not (isinstance(prediction_space, gym.spaces.Box) and prediction_space.shape == (0,))


def _checked_box_value(key: str, value: Any, space: gym.spaces.Box, batch_shape: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=space.dtype)
    except (TypeError, ValueError) as error:
        raise ValueError(f"The {key!r} part of the action cannot be read as a {space.dtype} array: {error}") from None
    expected_shape = batch_shape + space.shape
    if array.shape != expected_shape:
        raise ValueError(
            f"The {key!r} part of the action has shape {array.shape}, but this env expects {expected_shape}."
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"The {key!r} part of the action contains NaN or inf: {array!r}.")
    return array


def validate_action(
    action: Any, action_space: gym.Space, batch_shape: tuple[int, ...] = ()
) -> tuple[np.ndarray, Any]:
    """Check a full action against a *single* action space and return ``(inner_action, prediction)``.

    Wrong keys, wrong shapes and non-finite values raise ``ValueError`` naming the offending key. An inner action
    outside its bounds is clipped, as ap_gym does.

    :param batch_shape: Leading batch dimensions that the action carries: ``()`` for a single env, ``(num_envs,)``
        for a vector env.
    """
    if not isinstance(action, Mapping) or set(action.keys()) != {"action", "prediction"}:
        keys = sorted(action.keys()) if isinstance(action, Mapping) else type(action).__name__
        raise ValueError(
            f"An active-perception action is a dict with the keys 'action' and 'prediction', got {keys}."
        )
    if not isinstance(action_space, ActivePerceptionActionSpace):
        raise TypeError(f"An active-perception env's action space is an ActivePerceptionActionSpace, got {action_space}.")
    inner_space = action_space.inner_action_space
    inner_action = _checked_box_value("action", action["action"], inner_space, batch_shape)
    inner_action = np.clip(inner_action, inner_space.low, inner_space.high)
    if not has_prediction(action_space.prediction_space):
        # Whatever stands in for "no prediction" (None, (), an empty array) is accepted and normalized.
        return inner_action, np.zeros((*batch_shape, 0), dtype=np.float32)
    prediction_space = action_space.prediction_space
    if not isinstance(prediction_space, gym.spaces.Box):
        raise TypeError(f"A prediction space is a Box (or empty), got {prediction_space}.")
    prediction = _checked_box_value("prediction", action["prediction"], prediction_space, batch_shape)
    return inner_action, prediction


def protocol_action_space(env: Any, name: str = "action_space") -> ActivePerceptionActionSpace:
    """``env.action_space`` (or another of its spaces, by name), checked to be the protocol's."""
    space = getattr(env, name)
    if not isinstance(space, ActivePerceptionActionSpace):
        raise TypeError(f"{type(env).__name__}.{name} must be an ActivePerceptionActionSpace, got {space}.")
    return space


class ProtocolSpaces:
    """The protocol's ``inner_action_space`` and ``prediction_space``, read off the env's action space."""

    @property
    def inner_action_space(self) -> gym.spaces.Box:
        return protocol_action_space(self).inner_action_space

    @property
    def prediction_space(self) -> gym.Space:
        return protocol_action_space(self).prediction_space


class BaseActivePerceptionEnv(ProtocolSpaces, gym.Env, ABC):
    """Attributes that every single active-perception env has."""

    action_space: ActivePerceptionActionSpace
    prediction_target_space: gym.Space
    loss_fn: LossFn


FLOAT32_MAX = float(np.finfo(np.float32).max)


def score_prediction(
    loss_fn: LossFn, prediction: Any, target: Any, batch_shape: tuple[int, ...]
) -> tuple[np.ndarray, dict[str, Any]]:
    """The loss of a prediction and the ``info["prediction"]`` entry that reports it.

    A loss too large for a float32 reward (a squared error of a prediction near 1e20, or larger) raises
    ``ValueError`` instead of becoming an infinite reward: no learner recovers from one, and finite predictions that
    large only come from a diverged predictor.
    """
    loss, metrics = loss_fn.numpy_loss_and_metrics(prediction, target, batch_shape)
    if not np.all(np.abs(np.asarray(loss, dtype=np.float64)) <= FLOAT32_MAX):
        worst = float(np.max(np.abs(np.asarray(prediction, dtype=np.float64)))) if np.size(prediction) else 0.0
        raise ValueError(
            f"The prediction (largest magnitude {worst:.3g}) gives a loss of {np.max(loss):.3g}, beyond what a "
            f"float32 reward can hold ({FLOAT32_MAX:.3g}); the predictor has diverged. Check its learning rate or "
            "bound its output."
        )
    return loss, {"target": target, "loss": loss, "metrics": metrics}


class ActivePerceptionEnv(BaseActivePerceptionEnv, ABC):
    """A single active-perception env written by implementing :meth:`_step` (and ``reset``).

    Subclasses set ``action_space`` (an :class:`ActivePerceptionActionSpace`), ``observation_space``,
    ``prediction_target_space`` and ``loss_fn``.
    """

    @abstractmethod
    def _step(
        self, action: np.ndarray, prediction: Any
    ) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any], Any]:
        """Apply a validated, clipped inner action.

        :return: ``(observation, base_reward, terminated, truncated, info, prediction_target)``, where the target is
            the one that the prediction made together with this action is scored against.
        """

    def step(self, action: dict[str, Any]) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        inner_action, prediction = validate_action(action, self.action_space)
        observation, base_reward, terminated, truncated, info, target = self._step(inner_action, prediction)
        loss, info["prediction"] = score_prediction(self.loss_fn, prediction, target, ())
        info["base_reward"] = float(base_reward)
        return observation, float(base_reward - loss), terminated, truncated, info


class VectorProtocolSpaces(ProtocolSpaces):
    """The protocol's space properties of a batched env, read off its (single) action spaces."""

    @property
    def single_inner_action_space(self) -> gym.spaces.Box:
        return protocol_action_space(self, "single_action_space").inner_action_space

    @property
    def single_prediction_space(self) -> gym.Space:
        return protocol_action_space(self, "single_action_space").prediction_space


class ActivePerceptionVectorEnv(VectorProtocolSpaces, gym.vector.VectorEnv, ABC):
    """A batched active-perception env with gymnasium's NEXT_STEP autoreset.

    Every sub-env draws its randomness from its own generator, seeded with ``seed + i`` (or ``seed[i]``), exactly as
    ``gymnasium.vector.SyncVectorEnv`` seeds its sub-envs. A batched env therefore reproduces the single envs of the
    same seeds step for step.

    Subclasses implement the hooks :meth:`_reset_envs`, :meth:`_advance`, :meth:`_observe` and
    :meth:`_prediction_target`; this class validates actions, scores predictions, builds ``info`` and autoresets.
    """

    # An instance attribute in gymnasium's declaration, so not a ClassVar here
    metadata: dict[str, Any] = {  # noqa: RUF012
        "render_modes": ["rgb_array"],
        "render_fps": 4,
        "autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int,
        single_observation_space: gym.spaces.Dict,
        single_inner_action_space: gym.spaces.Box,
        single_prediction_space: gym.Space,
        single_prediction_target_space: gym.Space,
        loss_fn: LossFn,
        render_mode: str | None = None,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}.")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is not supported; use one of {self.metadata['render_modes']}.")
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space = single_observation_space
        self.observation_space = batch_space(single_observation_space, num_envs)
        self.single_action_space = ActivePerceptionActionSpace(single_inner_action_space, single_prediction_space)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.single_prediction_target_space = single_prediction_target_space
        self.prediction_target_space = batch_space(single_prediction_target_space, num_envs)
        self.loss_fn = loss_fn
        self.env_rngs: list[np.random.Generator] = []  # one per sub-env, from the first reset() on
        self._needs_reset = np.zeros(num_envs, dtype=bool)

    # ----------------------------------------------------------------------------------------------- subclass hooks
    @abstractmethod
    def _reset_envs(self, mask: np.ndarray) -> None:
        """Start new episodes in the sub-envs where ``mask`` is True, drawing from ``self.env_rngs[i]``."""

    @abstractmethod
    def _advance(
        self, inner_action: np.ndarray, prediction: Any, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply the actions of the sub-envs where ``active`` is True (the others are about to autoreset).

        :return: ``(base_reward, terminated, truncated)``, each of shape ``(num_envs,)``.
        """

    @abstractmethod
    def _observe(self) -> dict[str, np.ndarray]:
        """The batched observation of the current state."""

    @abstractmethod
    def _prediction_target(self) -> Any:
        """The batched targets of the current episodes."""

    def _info(self) -> dict[str, Any]:
        """Task-specific entries of ``info``, batched."""
        return {}

    # ---------------------------------------------------------------------------------------------------- protocol
    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ValueError(f"Got {len(seed)} seeds for {self.num_envs} envs.")
            super().reset(seed=seed[0])
            self.env_rngs = [np.random.default_rng(s) for s in seed]
        elif seed is not None:
            super().reset(seed=seed)
            self.env_rngs = [np.random.default_rng(seed + i) for i in range(self.num_envs)]
        elif not self.env_rngs:
            self.env_rngs = [np.random.default_rng(s) for s in np.random.SeedSequence().spawn(self.num_envs)]
        # gymnasium's convention for resetting some sub-envs only (as SyncVectorEnv supports it)
        mask = np.ones(self.num_envs, dtype=bool) if not options or "reset_mask" not in options else options["reset_mask"]
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},), got {mask.shape}.")
        self._reset_envs(mask)
        self._needs_reset[mask] = False
        return self._observe(), self._info()

    def step(
        self, action: dict[str, Any]
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self.env_rngs:
            raise RuntimeError("Call reset() before step().")
        inner_action, prediction = validate_action(action, self.single_action_space, (self.num_envs,))
        # The prediction sent with this action is scored against the target of the episode it was made in, i.e. before
        # any autoreset below replaces the finished episodes.
        target = self._prediction_target()
        resetting = self._needs_reset.copy()
        base_reward, terminated, truncated = self._advance(inner_action, prediction, ~resetting)
        loss, prediction_info = score_prediction(self.loss_fn, prediction, target, (self.num_envs,))
        if resetting.any():
            # NEXT_STEP autoreset: this step only starts the next episode, so it earns nothing.
            base_reward = np.where(resetting, 0.0, base_reward)
            loss = prediction_info["loss"] = np.where(resetting, 0.0, loss)
            terminated, truncated = terminated & ~resetting, truncated & ~resetting
            self._reset_envs(resetting)
        self._needs_reset = terminated | truncated
        info = {**self._info(), "base_reward": base_reward, "prediction": prediction_info}
        return self._observe(), base_reward - loss, terminated, truncated, info


def _first(batched: Any) -> Any:
    """The entry of sub-env 0 of a batched (nested) structure."""
    if isinstance(batched, Mapping):
        return {key: _first(value) for key, value in batched.items()}
    if isinstance(batched, tuple):
        return tuple(_first(value) for value in batched)
    # [0, ...] keeps 0-d arrays (not numpy scalars), which is what the observation spaces of shape () contain.
    return batched[0, ...]


def _batched(single: Any) -> Any:
    """A single-env structure as a batch of one."""
    if isinstance(single, Mapping):
        return {key: _batched(value) for key, value in single.items()}
    if isinstance(single, tuple):
        return tuple(_batched(value) for value in single)
    return np.asarray(single)[None]


class SingleFromVectorEnv(BaseActivePerceptionEnv):
    """The single-env view of an :class:`ActivePerceptionVectorEnv` with one sub-env (what ``gym.make`` returns).

    :param vector_env: The batched env; it must have ``num_envs == 1``.
    """

    def __init__(self, vector_env: ActivePerceptionVectorEnv | SparseLabelVectorWrapper):
        if vector_env.num_envs != 1:
            raise ValueError(f"SingleFromVectorEnv needs a vector env with num_envs=1, got {vector_env.num_envs}.")
        self.vector_env = vector_env
        self.metadata = {key: value for key, value in vector_env.metadata.items() if key != "autoreset_mode"}
        self.render_mode = vector_env.render_mode
        self.observation_space = vector_env.single_observation_space
        self.action_space = protocol_action_space(vector_env, "single_action_space")
        self.prediction_target_space = vector_env.single_prediction_target_space
        self.loss_fn = vector_env.loss_fn

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        observation, info = self.vector_env.reset(seed=seed, options=options)
        return _first(observation), _first(info)

    def step(self, action: dict[str, Any]) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        # Validate against the single shapes first, so that the error message names the shapes the user sees.
        inner_action, prediction = validate_action(action, self.action_space)
        batched_action = {"action": inner_action[None], "prediction": _batched(prediction)}
        observation, reward, terminated, truncated, info = self.vector_env.step(batched_action)
        info = _first(info)
        info["base_reward"] = float(info["base_reward"])
        return _first(observation), float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self) -> np.ndarray | None:
        frames: np.ndarray | None = self.vector_env.render()  # type: ignore[assignment]  # our batched frames
        return None if frames is None else frames[0]

    def close(self) -> None:
        self.vector_env.close()
