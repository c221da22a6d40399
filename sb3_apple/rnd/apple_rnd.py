"""APPLE-RND: the APPLE-CrossQ configuration with uniformly random control actions."""

import numpy as np

from sb3_apple.common.constructor import APPLE_PARAMETERS_DOC
from sb3_apple.crossq.apple_crossq import AppleCrossQ


class AppleRND(AppleCrossQ):
    __doc__ = (
        """APPLE-RND (``rand_act`` in the paper's data; the random baseline of the CircleSquare, TactileMNIST,
    TactileMNISTVolume, Toolbox and CIFAR10 figures).

    The control action is sampled uniformly at random throughout training and evaluation, so the curve shows what the
    prediction head learns from undirected exploration. As in the authors' ``random_act`` config (the CrossQ config
    with ``disable_critic_update`` and an actor coefficient of 0), only the prediction loss trains, the backbone and
    the prediction head, at AppleCrossQ's presets and update schedule; critic, actor and temperature stay as built.
    """
        + APPLE_PARAMETERS_DOC
    )

    trains_actor = False
    trains_critic = False

    def _control_actions(
        self, policy_actions: np.ndarray, history: dict[str, np.ndarray], steps: np.ndarray
    ) -> np.ndarray:
        return np.random.uniform(-1.0, 1.0, size=policy_actions.shape).astype(np.float32)
