"""APPLE (Active Perception Policy Learning) on Stable-Baselines3.

``AppleSAC`` and ``AppleCrossQ`` train an action policy and a predictor with one shared transformer backbone on any
env that follows the active-perception protocol (:mod:`apple_envs`, ap_gym).

The algorithms are imported on first use, so that a command that only needs the envs or the command line's help does
not pay for torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from apple_envs import __version__  # one distribution, one version

if TYPE_CHECKING:
    from sb3_apple.crossq import AppleCrossQ
    from sb3_apple.grid import AppleGrid
    from sb3_apple.ham import HAM
    from sb3_apple.ppo import ApplePPO
    from sb3_apple.rnd import AppleRandomActions, AppleRandomActionsSAC, AppleRND, AppleRNDSAC
    from sb3_apple.loading import load_model
    from sb3_apple.sac import AppleSAC

_ALGORITHMS = {
    "AppleCrossQ": "sb3_apple.crossq",
    "AppleGrid": "sb3_apple.grid",
    "HAM": "sb3_apple.ham",
    "ApplePPO": "sb3_apple.ppo",
    "AppleRandomActions": "sb3_apple.rnd",
    "AppleRandomActionsSAC": "sb3_apple.rnd",
    "AppleRND": "sb3_apple.rnd",
    "AppleRNDSAC": "sb3_apple.rnd",
    "AppleSAC": "sb3_apple.sac",
    "load_model": "sb3_apple.loading",
}


def __getattr__(name: str) -> Any:
    if name in _ALGORITHMS:
        return getattr(importlib.import_module(_ALGORITHMS[name]), name)
    raise AttributeError(f"module 'sb3_apple' has no attribute {name!r}")


__all__ = [
    "HAM",
    "AppleCrossQ",
    "AppleGrid",
    "ApplePPO",
    "AppleRND",
    "AppleRNDSAC",
    "AppleRandomActions",
    "AppleRandomActionsSAC",
    "AppleSAC",
    "__version__",
    "load_model",
]
