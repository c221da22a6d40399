"""Policy of AppleSAC: the shared APPLE policy with Polyak-averaged target copies of backbone and critics."""

from typing import Any

from sb3_apple.common.policies import ApplePolicy


class AppleSACPolicy(ApplePolicy):
    """:class:`ApplePolicy` with target networks (see its parameters)."""

    def __init__(self, *args: Any, use_target_networks: bool = True, **kwargs: Any):
        super().__init__(*args, use_target_networks=use_target_networks, **kwargs)  # type: ignore[misc]  # args: SB3's three positional ones
