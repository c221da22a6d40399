"""Malformed actions for fuzzing an active-perception env, each with the error it must raise.

``tests/test_fuzz.py`` runs them on every registered id, and ``benchmarks/reliability_audit.py`` counts them in the
full audit. A user's own env can be checked the same way::

    env = gym.make_vec("MyTask-v0", num_envs=2)
    env.reset(seed=0)
    for action, message in malformed_actions(env):
        with pytest.raises(ValueError, match=message):
            env.step(action)
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


def _corruptions(name: str, valid: np.ndarray) -> list[tuple[object, str]]:
    """Broken versions of one part (``action`` or ``prediction``) of a valid batched action, with the expected
    message."""
    part = f"'{name}'"
    cases: list[tuple[object, str]] = [
        (np.full_like(valid, np.nan), f"{part}.*NaN"),
        (np.full_like(valid, np.inf), f"{part}.*NaN or inf"),
        (np.full_like(valid, -np.inf), f"{part}.*NaN or inf"),
        (np.where(np.arange(valid.size).reshape(valid.shape) == 0, np.nan, valid), f"{part}.*NaN"),
        (valid[:1], f"{part}.*has shape"),
        (np.concatenate([valid, valid[:1]]), f"{part}.*has shape"),
        (valid[None], f"{part}.*has shape"),
        ("left", f"{part}.*cannot be read"),
        ([["a"] * valid.shape[-1]] * len(valid), f"{part}"),
        ({"x": valid}, f"{part}"),
        (None, f"{part}"),
    ]
    if valid.ndim > 1 and valid.shape[-1] > 1:
        cases.append((valid[..., :-1], f"{part}.*has shape"))
        cases.append((np.concatenate([valid, valid[..., :1]], axis=-1), f"{part}.*has shape"))
    return cases


def malformed_actions(env: gym.vector.VectorEnv) -> list[tuple[object, str]]:
    """(action, regex of the expected ``ValueError``) pairs for a vector active-perception env, built from its own
    valid action. Out-of-range inner actions are not among them: the protocol clips those."""
    valid = env.action_space.sample()
    inner, prediction = np.asarray(valid["action"]), np.asarray(valid["prediction"])
    cases: list[tuple[object, str]] = [
        (inner, "'action' and 'prediction'"),
        ({"action": inner}, "'action' and 'prediction'"),
        ({"prediction": prediction}, "'action' and 'prediction'"),
        ({**valid, "extra": 0}, "'action' and 'prediction'"),
        (None, "'action' and 'prediction'"),
    ]
    cases += [({**valid, "action": broken}, message) for broken, message in _corruptions("action", inner)]
    if prediction.size:  # tasks without a prediction accept whatever stands for none
        cases += [({**valid, "prediction": broken}, message)
                  for broken, message in _corruptions("prediction", prediction)]
    return cases
