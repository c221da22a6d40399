"""Policy of HAM (Fleer et al. 2020): a glimpse network and an LSTM core with a location policy, a baseline and a
classifier."""

from typing import Any

import torch

from sb3_apple.common.policies import ActorValuePolicy

# HAM's network, as the authors' reproduction configures it: the glimpse network embeds each step's sensor reading
# with the previous location through ReLU layers of 128, 256 and 256 units; the core is an LSTM of 256.
HAM_EMBEDDING_DIMS = (128, 256, 256)
HAM_CORE_DIM = 256


class HAMPolicy(ActorValuePolicy):
    """:class:`ActorValuePolicy` with HAM's network: no image encoder (images are flattened), the glimpse MLP, an
    LSTM core, and SGD with momentum 0.9. The location policy is a tanh-squashed Gaussian (HAM's is a Gaussian
    clipped to the workspace); the baseline is the value head."""

    def __init__(self, *args: Any, backbone_kwargs: dict[str, Any] | None = None,
                 optimizer_class: type[torch.optim.Optimizer] = torch.optim.SGD,
                 optimizer_kwargs: dict[str, Any] | None = None, **kwargs: Any):
        backbone_kwargs = {
            "temporal_model": "lstm",
            "lstm_kwargs": {"hidden_dim": HAM_CORE_DIM},
            "embedding_dims": HAM_EMBEDDING_DIMS,
            "use_vision_encoder": False,
            **(backbone_kwargs or {}),
        }
        optimizer_kwargs = {"momentum": 0.9, **(optimizer_kwargs or {})}
        super().__init__(*args, backbone_kwargs=backbone_kwargs, optimizer_class=optimizer_class,  # type: ignore[misc]
                         optimizer_kwargs=optimizer_kwargs, **kwargs)  # (args: SB3's three positional ones)
