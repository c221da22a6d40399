"""Policy of AppleCrossQ: the shared APPLE policy without target networks, BatchNorm in the critics."""

from typing import Any

from sb3_apple.common.policies import ApplePolicy


class AppleCrossQPolicy(ApplePolicy):
    """:class:`ApplePolicy` without target networks (see its parameters)."""

    def __init__(self, *args: Any, critic_norm: str = "batch_norm", **kwargs: Any):
        super().__init__(*args, critic_norm=critic_norm, **kwargs)  # type: ignore[misc]  # args: SB3's three positional ones
