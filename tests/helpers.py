"""What several test files share: small model settings, parameter snapshots, sample spaces."""


import gymnasium as gym
import numpy as np
import torch

import apple_envs  # noqa: F401
from sb3_apple import AppleCrossQ, AppleSAC
from sb3_apple.common.prediction import TargetLayout

ALGORITHMS = [AppleCrossQ, AppleSAC]


SMALL = dict(learning_starts=64, batch_size=4, n_envs=2, seed=0)


def snapshot(model) -> dict[str, list[torch.Tensor]]:
    """The parameters of the networks that training moves, to tell afterwards which of them it moved."""
    policy = model.policy
    parts = {"backbone": policy.backbone, "prediction_head": policy.prediction_head}
    if getattr(model, "trains_critic", True) and hasattr(policy, "critics"):
        parts["critics"] = policy.critics
    if getattr(model, "trains_actor", True) and hasattr(policy, "actor_head"):
        parts["actor_head"] = policy.actor_head
    return {name: [p.detach().clone() for p in module.parameters()] for name, module in parts.items()}


def assert_trained(model, before: dict[str, list[torch.Tensor]]) -> None:
    """Every network of ``before`` moved: the updates ran and reached it (a counter alone would not say so)."""
    for name, parameters in before.items():
        now = list(getattr(model.policy, name).parameters())
        assert any(not torch.equal(a, b) for a, b in zip(parameters, now, strict=True)), f"{name} did not move"


TACTILE_SPACE = gym.spaces.Dict(
    {
        "sensor_img": gym.spaces.Box(0, 255, (32, 32, 3), np.uint8),
        "sensor_pos": gym.spaces.Box(-1, 1, (3,), np.float32),
        "time_step": gym.spaces.Box(-1, 1, (), np.float32),
    }
)


def random_sequences(space: gym.spaces.Dict, batch: int, steps: int, seed: int = 0) -> dict[str, torch.Tensor]:
    space.seed(seed)
    samples = [[space.sample() for _ in range(steps)] for _ in range(batch)]
    return {key: torch.as_tensor(np.array([[s[key] for s in row] for row in samples])) for key in space.spaces}


def tactile_layout() -> TargetLayout:
    from apple_envs import CrossEntropyLoss

    return TargetLayout(gym.spaces.Box(-np.inf, np.inf, (10,)), gym.spaces.Discrete(10), CrossEntropyLoss(10))
