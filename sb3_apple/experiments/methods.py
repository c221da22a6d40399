"""The paper's methods by the names of its data folders: algorithm, arguments and the env variant each trains on."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from apple_envs.registration import sparse_id
from sb3_apple.crossq import AppleCrossQ
from sb3_apple.grid import AppleGrid
from sb3_apple.ham import HAM
from sb3_apple.ppo import ApplePPO
from sb3_apple.rnd import AppleRandomActions, AppleRandomActionsSAC
from sb3_apple.sac import AppleSAC


def no_prediction_id(env_id: str) -> str:
    """The NO-PRED ablation's env: HideAndSeek without the prediction."""
    if not env_id.startswith("CircleSquareHideAndSeek-"):
        raise ValueError(f"The *_no_pred methods run on CircleSquareHideAndSeek-v0 only, not {env_id}.")
    return env_id.replace("CircleSquareHideAndSeek-", "CircleSquareHideAndSeekNoPrediction-")


class Method(NamedTuple):
    """One of the paper's methods: the algorithm, its arguments, and the envs it trains and is evaluated on."""

    algorithm: type
    kwargs: dict[str, Any]
    # The env variant it trains on (None: the env itself), and whether it is also evaluated on that variant
    train_env: Callable[[str], str] | None = None
    evaluate_on_train_env: bool = False


# The paper's method names (its data folders)
METHODS: dict[str, Method] = {
    "crossq": Method(AppleCrossQ, {}),
    "sac": Method(AppleSAC, {}),
    "rand_act": Method(AppleRandomActions, {}),
    "rand_act_sac": Method(AppleRandomActionsSAC, {}),  # the paper's text: APPLE-RND on APPLE-SAC's configuration
    "grid_policy": Method(AppleGrid, {}),
    "crossq_lstm": Method(AppleCrossQ, {"backbone": "lstm"}),
    "sac_lstm": Method(AppleSAC, {"backbone": "lstm"}),
    "crossq_pure_rl": Method(AppleCrossQ, {"pure_rl": True}),
    "sac_pure_rl": Method(AppleSAC, {"pure_rl": True}),
    # Evaluated on the dense env: the sparse variants differ in the loss weights only, not in the metrics.
    "crossq_sparse": Method(AppleCrossQ, {}, sparse_id),
    "sac_sparse": Method(AppleSAC, {}, sparse_id),
    # Without a prediction, the policy only acts in the env it was made for.
    "crossq_no_pred": Method(AppleCrossQ, {}, no_prediction_id, True),
    "sac_no_pred": Method(AppleSAC, {}, no_prediction_id, True),
    "ppo": Method(ApplePPO, {}),
    "ppo_lstm": Method(ApplePPO, {"backbone": "lstm"}),
    "ham": Method(HAM, {}),
}


def method_of(algorithm: type) -> str:
    """The paper's name of the method that ``algorithm`` runs with its defaults (``AppleSAC`` -> ``"sac"``)."""
    for name, method in METHODS.items():
        if method.algorithm is algorithm and not method.kwargs and method.train_env is None:
            return name
    raise ValueError(f"{algorithm.__name__} runs none of the paper's methods with its defaults.")
