"""APPLE-RND: the APPLE-SAC configuration with uniformly random control actions."""

import numpy as np

from sb3_apple.common.constructor import APPLE_PARAMETERS_DOC
from sb3_apple.sac.apple_sac import AppleSAC


class AppleRND(AppleSAC):
    __doc__ = (
        """APPLE-RND (``rand_act`` in the paper's data; the random baseline of the CircleSquare, TactileMNIST,
    TactileMNISTVolume, Toolbox and CIFAR10 figures).

    The control action is sampled uniformly at random throughout training and evaluation, so the curve shows what the
    prediction head learns from undirected exploration. The backbone and the prediction head train as in AppleSAC
    (critic and prediction losses); the actor and the temperature do not train. It uses AppleSAC's presets.
    """
        + APPLE_PARAMETERS_DOC
    )

    trains_actor = False

    def _control_actions(
        self, policy_actions: np.ndarray, history: dict[str, np.ndarray], steps: np.ndarray
    ) -> np.ndarray:
        return np.random.uniform(-1.0, 1.0, size=policy_actions.shape).astype(np.float32)
