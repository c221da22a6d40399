"""Policy of ApplePPO: APPLE's backbone (causal transformer or LSTM) with an actor, a value head and a prediction head."""

from typing import Any

from sb3_apple.common.policies import ActorValuePolicy


class ApplePPOPolicy(ActorValuePolicy):
    """:class:`ActorValuePolicy` on APPLE's backbone.

    The transformer's and the ViT's dropout is off (our choice): PPO's probability ratios compare the policy with the one that
    collected the rollout, and dropout noise would make the ratio differ from 1 before any update.
    """

    def __init__(self, *args: Any, backbone_kwargs: dict[str, Any] | None = None, **kwargs: Any):
        backbone_kwargs = dict(backbone_kwargs or {})
        backbone_kwargs.setdefault("temporal_model", "transformer")
        for key in ("transformer_kwargs", "vit_kwargs"):
            backbone_kwargs[key] = {"dropout": 0.0, **(backbone_kwargs.get(key) or {})}
        super().__init__(*args, backbone_kwargs=backbone_kwargs, **kwargs)  # type: ignore[misc]  # args: SB3's three positional ones
