"""APPLE-RND: random actions, the predictor alone learns; on APPLE-CrossQ's configuration (the authors' released
configs) or on APPLE-SAC's (the paper's text)."""

import numpy as np

from sb3_apple.crossq.apple_crossq import AppleCrossQ
from sb3_apple.sac.apple_sac import AppleSAC


class _RandomControl:
    """Uniformly random control actions in training and evaluation; no critic or actor update."""

    trains_actor = False
    trains_critic = False

    def _control_actions(
        self, policy_actions: np.ndarray, history: dict[str, np.ndarray], steps: np.ndarray
    ) -> np.ndarray:
        return np.random.uniform(-1.0, 1.0, size=policy_actions.shape).astype(np.float32)


class AppleRandomActions(_RandomControl, AppleCrossQ):  # type: ignore[misc]  # as AppleCrossQ
    """Random actions, the predictor alone learns: the paper's APPLE-RND (``rand_act`` in its data; the random
    baseline of the CircleSquare, TactileMNIST, TactileMNISTVolume, Toolbox and CIFAR10 figures), also importable by
    that name, ``AppleRND`` ("RND" is not Random Network Distillation here).

    The control action is sampled uniformly at random throughout training and evaluation, so the curve shows what the
    prediction head learns from undirected exploration. As in the authors' ``random_act`` config (the CrossQ config
    with ``disable_critic_update`` and an actor coefficient of 0), only the prediction loss trains, the backbone and
    the prediction head, at AppleCrossQ's presets and update schedule; critic, actor and temperature stay as built.
    :class:`AppleRandomActionsSAC` is the same on APPLE-SAC's configuration, as the paper's text describes the
    baseline.

    Its arguments are :class:`~sb3_apple.AppleCrossQ`'s.
    """


class AppleRandomActionsSAC(_RandomControl, AppleSAC):  # type: ignore[misc]  # as AppleSAC
    """Random actions, the predictor alone learns, on APPLE-SAC's configuration (``rand_act_sac``; also importable as
    ``AppleRNDSAC``), as the paper's text describes its APPLE-RND baseline ("a random policy baseline sharing the same
    configuration as APPLE-SAC"), where the authors' released configs build it on CrossQ's
    (:class:`AppleRandomActions`). Only the prediction loss trains, at AppleSAC's presets, learning-rate schedule and
    update schedule (for images: SAC-ViT's cosine schedule with warm-up and its UTD ramp).

    Its arguments are :class:`~sb3_apple.AppleSAC`'s.
    """


# The paper's names (APPLE-RND).
AppleRND = AppleRandomActions
AppleRNDSAC = AppleRandomActionsSAC
