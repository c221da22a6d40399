"""The shared backbone of APPLE: per-step observation encoders and a causal temporal model over the episode.

The backbone maps a batch of observation sequences ``o_0..o_{T}`` (shape ``(B, T+1, ...)``) to states ``h_t`` that
depend on ``o_0..o_t`` only. Right padding is harmless: with causal attention, padded steps after ``t`` cannot change
``h_t``, so batches of episodes of different lengths need no attention mask beyond the causal one.
"""

from __future__ import annotations

import functools
import math
from typing import cast, get_args

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib.common.torch_layers import BatchRenorm1d
from torch import nn

from sb3_apple.common.attention import Dropout, attention
from sb3_apple.common.presets import CriticNorm, HiddenNormStatistics
from sb3_apple.common.utils import space_shape

CRITIC_NORMS = get_args(CriticNorm)
HIDDEN_NORM_STATISTICS = get_args(HiddenNormStatistics)
WEIGHT_INITS = ("flax", "torch")
# JAX's variance-scaling "truncated_normal" cuts a standard normal at +-2 and divides by this, its standard deviation,
# so that the kept samples have the requested variance.
_TRUNCATED_NORMAL_STD = 0.87962566103423978
VIT_INITIALIZER_RANGE = 0.02  # the authors' ViT (as Hugging Face's): patch, CLS and position scale
VIT_MIN_PIXELS = 101  # as the authors' code: smaller images (5x5 glimpses) are flattened instead
LAYER_NORM_EPS = 1e-6  # Flax's nn.LayerNorm default, which every LayerNorm of the authors' code keeps (torch: 1e-5)


@functools.lru_cache(maxsize=64)
def sinusoidal_encoding(steps: int, dims: int, device: torch.device) -> torch.Tensor:
    """The sine/cosine positional encoding of Vaswani et al. for positions ``0..steps-1``, shape ``(steps, dims)``.

    Cached: it is the same in every forward pass, and building it costs a dozen small ops (never modify the result).
    """
    with torch.inference_mode(False):  # a cached inference tensor could not be used by autograd later
        positions = torch.arange(steps, device=device, dtype=torch.float32)
        exponents = torch.arange(0, dims, 2, device=device, dtype=torch.float32) * (-math.log(10000.0) / dims)
        angles = positions[:, None] * torch.exp(exponents)
        encoding = torch.zeros(steps, dims, device=device)
        encoding[:, 0::2] = torch.sin(angles)
        encoding[:, 1::2] = torch.cos(angles)[:, : dims // 2]
        return encoding


def variance_scaling_(tensor: torch.Tensor, scale: float, fan_in: int) -> torch.Tensor:
    """JAX's ``variance_scaling(scale, "fan_in", "truncated_normal")`` in place: a normal cut at two standard
    deviations, with variance ``scale / fan_in`` after the cut."""
    std = math.sqrt(scale / fan_in) / _TRUNCATED_NORMAL_STD
    with torch.no_grad():
        return nn.init.trunc_normal_(tensor, 0.0, std, -2.0 * std, 2.0 * std)


def flax_initialize(module: nn.Module) -> nn.Module:
    """Re-initialize ``module`` as the authors' Flax code does: every linear layer (and the ViT's patch projection)
    LeCun-normal (``variance_scaling(1, fan_in, truncated_normal)``) with zero biases, and the ViT's patch, CLS and
    position parameters as in their ``vision_transformer.py`` (scale ``0.02^2`` over their fan-in, where a ``(1, T,
    D)`` parameter has fan-in ``T``). Norm layers keep torch's ones/zeros, which are Flax's too; LSTMs keep torch's
    initialisation (see docs/fidelity.md)."""
    for layer in module.modules():
        if isinstance(layer, (nn.Linear, nn.Conv2d)):
            variance_scaling_(layer.weight, 1.0, math.prod(layer.weight.shape[1:]))
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
    # The ViT's own initialisations replace the generic one of its patch projection.
    for vit in (layer for layer in module.modules() if isinstance(layer, ViTEncoder)):
        patch = vit.patchify
        variance_scaling_(patch.weight, VIT_INITIALIZER_RANGE**2, math.prod(patch.weight.shape[1:]))
        if patch.bias is not None:
            nn.init.zeros_(patch.bias)
        variance_scaling_(vit.cls_token, VIT_INITIALIZER_RANGE**2, vit.cls_token.shape[-2])
        variance_scaling_(vit.position_embedding, VIT_INITIALIZER_RANGE**2, vit.position_embedding.shape[-2])
    return module


def uses_vision_encoder(space: gym.Space, patch_size: int = 8) -> bool:
    """Whether an observation is an image for the ViT: channels-last, at least 101 pixels, divisible into patches."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 3:
        return False
    height, width, _ = space.shape
    return height * width >= VIT_MIN_PIXELS and height % patch_size == 0 and width % patch_size == 0


class ViTEncoder(nn.Module):
    """A small Vision Transformer for tactile images: patches, a CLS token, learned positions, pre-LN blocks.

    :param image_shape: ``(H, W, C)`` of the (channels-last) input.
    :param patch_size: Side length of the square patches.
    :param width: Token width, which is also the output dimension (the CLS token).
    :param num_layers: Transformer blocks.
    :param num_heads: Attention heads.
    :param dropout: Dropout in the blocks.
    :param scale_uint8: Divide the input by 255 (the images are stored and fed as uint8).
    :param shared_attention_dropout: See :class:`PreLNBlock`.
    :param eval_attention_dropout: See :class:`PreLNBlock`.
    """

    def __init__(
        self,
        image_shape: tuple[int, ...],
        patch_size: int = 8,
        width: int = 32,
        num_layers: int = 4,
        num_heads: int = 8,
        dropout: float = 0.1,
        scale_uint8: bool = True,
        shared_attention_dropout: bool = True,
        eval_attention_dropout: bool = False,
    ):
        super().__init__()
        height, width_px, channels = image_shape
        self.scale = 1.0 / 255.0 if scale_uint8 else 1.0
        self.patchify = nn.Conv2d(channels, width, kernel_size=patch_size, stride=patch_size)
        num_patches = (height // patch_size) * (width_px // patch_size)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, width))
        self.position_embedding = nn.Parameter(torch.randn(1, num_patches + 1, width) * 0.02)
        self.blocks = nn.Sequential(
            *(
                PreLNBlock(width, num_heads, width, dropout, False, shared_attention_dropout, eval_attention_dropout)
                for _ in range(num_layers)
            )
        )
        self.output_dim = width

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``(N, H, W, C)`` images -> ``(N, width)`` CLS embeddings."""
        x = images.permute(0, 3, 1, 2).to(torch.float32) * self.scale
        tokens = self.patchify(x).flatten(2).transpose(1, 2)
        tokens = torch.cat([self.cls_token.expand(len(tokens), -1, -1), tokens], dim=1) + self.position_embedding
        for block in self.blocks[:-1]:
            tokens = block(tokens)
        # The CLS token is the only output: the last block computes it alone (from every token's keys and values).
        return self.blocks[-1](tokens, num_outputs=1)[:, 0]


class ObservationEncoder(nn.Module):
    """Embeds each key of a Dict observation on its own and concatenates the embeddings.

    Images large enough for patches go through a :class:`ViTEncoder`; everything else (small glimpses, positions,
    ``time_step``) is flattened.

    :param observation_space: The single-step Dict observation space.
    :param vit_kwargs: Arguments of :class:`ViTEncoder`.
    :param use_vision_encoder: False flattens images too (HAM has no image encoder).
    """

    def __init__(self, observation_space: gym.spaces.Dict, vit_kwargs: dict | None = None, use_vision_encoder: bool = True):
        super().__init__()
        self.keys = sorted(observation_space.spaces)
        self.vision_encoders = nn.ModuleDict()
        self.output_dim = 0
        for key in self.keys:
            space = observation_space[key]
            if use_vision_encoder and uses_vision_encoder(space):
                encoder = ViTEncoder(space_shape(space), scale_uint8=space.dtype == np.uint8, **(vit_kwargs or {}))
                self.vision_encoders[key] = encoder
                self.output_dim += encoder.output_dim
            else:
                self.output_dim += int(np.prod(space_shape(space)))

    @property
    def has_vision(self) -> bool:
        return len(self.vision_encoders) > 0

    def forward(self, observations: dict[str, torch.Tensor], batch_dims: int) -> torch.Tensor:
        """Observations with ``batch_dims`` leading dimensions -> ``(*batch, output_dim)``."""
        embeddings = []
        for key in self.keys:
            value = observations[key]
            batch_shape = value.shape[:batch_dims]
            if key in self.vision_encoders:
                flat = self.vision_encoders[key](value.reshape(-1, *value.shape[batch_dims:]))
            else:
                flat = value.reshape(-1, int(np.prod(value.shape[batch_dims:], dtype=np.int64))).to(torch.float32)
            embeddings.append(flat.reshape(*batch_shape, -1))
        return torch.cat(embeddings, dim=-1)


class PreLNBlock(nn.Module):
    """A pre-LN transformer block on ``scaled_dot_product_attention`` (one fused attention call per block).

    Equivalent to ``nn.TransformerEncoderLayer(norm_first=True, activation="relu", layer_norm_eps=1e-6)``, with less
    per-call overhead, which dominates at the small sizes of APPLE's models.

    :param width: Token width.
    :param num_heads: Attention heads.
    :param feedforward_dim: Hidden width of the MLP.
    :param dropout: Dropout on attention weights, the attention output and the MLP.
    :param causal: Whether a token attends to earlier tokens only.
    :param shared_attention_dropout: One attention-dropout mask for all batch entries and heads (the authors' code),
        else one per weight; see :func:`attention`.
    :param eval_attention_dropout: Keep the dropout on the attention weights in evaluation mode too, as the authors'
        code does (their attention block leaves out its evaluation flag; docs/fidelity.md): their policy acts and is
        evaluated with it. The residual and MLP dropouts stop in evaluation mode either way. Off by default: acting
        and evaluation without noise, and with the incremental cache (see :meth:`Backbone.draws_eval_dropout`).
    """

    def __init__(
        self,
        width: int,
        num_heads: int,
        feedforward_dim: int,
        dropout: float,
        causal: bool,
        shared_attention_dropout: bool = True,
        eval_attention_dropout: bool = False,
    ):
        super().__init__()
        if width % num_heads != 0:
            raise ValueError(f"width={width} must be divisible by num_heads={num_heads}.")
        self.num_heads, self.dropout, self.causal = num_heads, dropout, causal
        self.shared_attention_dropout = shared_attention_dropout
        self.eval_attention_dropout = eval_attention_dropout
        self.attention_norm = nn.LayerNorm(width, eps=LAYER_NORM_EPS)
        self.qkv = nn.Linear(width, 3 * width)
        self.attention_output = nn.Linear(width, width)
        self.mlp_norm = nn.LayerNorm(width, eps=LAYER_NORM_EPS)
        self.mlp = nn.Sequential(
            nn.Linear(width, feedforward_dim),
            nn.ReLU(),
            Dropout(dropout),
            nn.Linear(feedforward_dim, width),
            Dropout(dropout),
        )
        self.output_dropout = Dropout(dropout)

    def forward(self, x: torch.Tensor, num_outputs: int | None = None) -> torch.Tensor:
        """``(B, T, width)`` -> ``(B, T, width)``; with ``num_outputs``, only the first ``num_outputs`` tokens'
        outputs (``(B, num_outputs, width)``), which attend to all ``T`` tokens: the same values, without computing
        the rest (the ViT's last block, whose CLS token is its only output)."""
        batch, steps, width = x.shape
        head_dim = width // self.num_heads
        # One copy into (3, batch * heads, steps, head_dim): every attention operand is then a contiguous 3-D tensor.
        q, k, v = (
            self.qkv(self.attention_norm(x))
            .reshape(batch, steps, 3, self.num_heads, head_dim)
            .permute(2, 0, 3, 1, 4)
            .reshape(3, batch * self.num_heads, steps, head_dim)
        )
        if num_outputs is not None:
            q, x = q[:, :num_outputs], x[:, :num_outputs]
        attention_dropout = self.dropout if self.training or self.eval_attention_dropout else 0.0
        attended = attention(q, k, v, attention_dropout, self.causal, self.shared_attention_dropout)
        outputs = x.shape[1]
        attended = attended.view(batch, self.num_heads, outputs, head_dim).transpose(1, 2).reshape(batch, outputs, width)
        x = x + self.output_dropout(self.attention_output(attended))
        return x + self.mlp(self.mlp_norm(x))

    def step(self, x: torch.Tensor, keys: torch.Tensor, values: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        """The block at one new position per sequence, attending to the cached earlier ones (acting, eval mode).

        :param x: ``(N, width)``, the token at position ``steps[i]`` of sequence ``i``.
        :param keys: ``(N, heads, T, d)`` cache, updated in place at ``steps``; positions after ``steps`` are ignored.
        :param values: The same for the values.
        :param steps: ``(N,)`` positions.
        """
        batch, width = x.shape
        q, k, v = self.qkv(self.attention_norm(x)).reshape(batch, 3, self.num_heads, width // self.num_heads).unbind(1)
        rows = torch.arange(batch, device=x.device)
        keys[rows, :, steps], values[rows, :, steps] = k, v
        scores = (q[:, :, None] * (q.shape[-1] ** -0.5)) @ keys.transpose(-2, -1)  # (N, heads, 1, T)
        future = torch.arange(keys.shape[2], device=x.device)[None] > steps[:, None]
        scores = scores.masked_fill(future[:, None, None], float("-inf"))
        attended = (scores.softmax(dim=-1) @ values).reshape(batch, width)
        x = x + self.attention_output(attended)
        return x + self.mlp(self.mlp_norm(x))


class CausalTransformer(nn.Module):
    """A causal transformer over the steps of an episode (:class:`PreLNBlock`).

    :param input_dim: Width of the per-step embeddings.
    :param model_dim: Width of the model; inputs are mapped to it and scaled by ``sqrt(model_dim)``.
    :param num_layers: Transformer blocks.
    :param num_heads: Attention heads.
    :param feedforward_dim: Hidden width of the blocks' MLP.
    :param dropout: Dropout on the inputs, in attention and in the MLP.
    :param shared_attention_dropout: See :class:`PreLNBlock`.
    :param eval_attention_dropout: See :class:`PreLNBlock`.
    """

    def __init__(
        self,
        input_dim: int,
        model_dim: int = 128,
        num_layers: int = 3,
        num_heads: int = 8,
        feedforward_dim: int = 64,
        dropout: float = 0.1,
        shared_attention_dropout: bool = True,
        eval_attention_dropout: bool = False,
    ):
        super().__init__()
        self.model_dim, self.num_heads = model_dim, num_heads
        self.input_projection = nn.Linear(input_dim, model_dim)
        self.input_dropout = Dropout(dropout)
        self.blocks = nn.Sequential(
            *(
                PreLNBlock(
                    model_dim, num_heads, feedforward_dim, dropout, True, shared_attention_dropout, eval_attention_dropout
                )
                for _ in range(num_layers)
            )
        )
        self.output_dim = model_dim

    def forward(self, embeddings: torch.Tensor) -> torch.Tensor:
        """``(B, T, input_dim)`` -> ``(B, T, model_dim)``; position ``t`` sees positions ``0..t`` only."""
        x = self.input_projection(embeddings) * math.sqrt(self.model_dim)
        x = self.input_dropout(x + sinusoidal_encoding(embeddings.shape[1], self.model_dim, embeddings.device))
        return self.blocks(x)

    def new_cache(self, num_sequences: int, max_steps: int, device: torch.device) -> list[torch.Tensor]:
        """Empty keys and values of every block, ``(N, heads, max_steps, d)`` each, for :meth:`step`."""
        shape = (num_sequences, self.num_heads, max_steps, self.model_dim // self.num_heads)
        return [torch.zeros(shape, device=device) for _ in range(2 * len(self.blocks))]

    def step(self, embedding: torch.Tensor, cache: list[torch.Tensor], steps: torch.Tensor) -> torch.Tensor:
        """``(N, input_dim)`` embeddings at positions ``steps`` -> their states ``(N, model_dim)``, equal to
        :meth:`forward` over the whole sequences, from the keys and values that earlier calls left in ``cache``."""
        x = self.input_projection(embedding) * math.sqrt(self.model_dim)
        x = x + sinusoidal_encoding(cache[0].shape[2], self.model_dim, embedding.device)[steps]
        for index, block in enumerate(self.blocks):
            x = cast(PreLNBlock, block).step(x, cache[2 * index], cache[2 * index + 1], steps)
        return x


class LSTMTemporalModel(nn.Module):
    """An LSTM over the steps of an episode, as the paper's LSTM ablation (causal by construction).

    The paper gives no hyperparameters for it; ours: one layer of width 128 (the transformer's width), trained with
    the preset of the algorithm it replaces the transformer in.

    :param input_dim: Width of the per-step embeddings.
    :param hidden_dim: LSTM width (128, the transformer's width, by default).
    :param num_layers: Stacked LSTM layers.
    """

    def __init__(self, input_dim: int, hidden_dim: int = 128, num_layers: int = 1):
        super().__init__()
        self.lstm = nn.LSTM(input_dim, hidden_dim, num_layers, batch_first=True)
        self.output_dim = hidden_dim

    def forward(self, embeddings: torch.Tensor) -> torch.Tensor:
        return self.lstm(embeddings)[0]

    def new_cache(self, num_sequences: int, max_steps: int, device: torch.device) -> list[torch.Tensor]:
        """The LSTM's carry ``(h, c)``, ``(layers, N, hidden)`` each, for :meth:`step`."""
        shape = (self.lstm.num_layers, num_sequences, self.lstm.hidden_size)
        return [torch.zeros(shape, device=device), torch.zeros(shape, device=device)]

    def step(self, embedding: torch.Tensor, cache: list[torch.Tensor], steps: torch.Tensor) -> torch.Tensor:
        """One step of every sequence; a sequence at step 0 starts from a zero carry. ``cache`` is updated."""
        starting = (steps == 0)[None, :, None]
        carry = tuple(torch.where(starting, 0.0, state) for state in cache)
        output, (hidden, cell) = self.lstm(embedding[:, None], carry)
        cache[0].copy_(hidden)
        cache[1].copy_(cell)
        return output[:, 0]


class Backbone(nn.Module):
    """Per-step encoder followed by a temporal model: ``o_0..o_t -> h_t`` for every ``t`` at once.

    :param observation_space: The single-step Dict observation space.
    :param temporal_model: ``"transformer"`` (the paper's) or ``"lstm"`` (its ablation).
    :param transformer_kwargs: Arguments of :class:`CausalTransformer`.
    :param lstm_kwargs: Arguments of :class:`LSTMTemporalModel`.
    :param vit_kwargs: Arguments of :class:`ViTEncoder`.
    :param use_vision_encoder: False flattens images instead of encoding them with the ViT.
    :param embedding_dims: Widths of a ReLU MLP between the per-step encoder and the temporal model (HAM's glimpse
        network); empty for none, as APPLE has.
    """

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        temporal_model: str = "transformer",
        transformer_kwargs: dict | None = None,
        lstm_kwargs: dict | None = None,
        vit_kwargs: dict | None = None,
        use_vision_encoder: bool = True,
        embedding_dims: tuple[int, ...] = (),
    ):
        super().__init__()
        self.encoder = ObservationEncoder(observation_space, vit_kwargs, use_vision_encoder)
        layers, width = [], self.encoder.output_dim
        for hidden in embedding_dims:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        self.embedding = nn.Sequential(*layers)
        self.temporal: CausalTransformer | LSTMTemporalModel
        if temporal_model == "transformer":
            self.temporal = CausalTransformer(width, **(transformer_kwargs or {}))
        elif temporal_model == "lstm":
            self.temporal = LSTMTemporalModel(width, **(lstm_kwargs or {}))
        else:
            raise ValueError(f"temporal_model must be 'transformer' or 'lstm', got {temporal_model!r}.")
        self.output_dim = self.temporal.output_dim
        # Read at every acting step (draws_eval_dropout): walking all modules there cost 0.24 ms on the ViT backbone.
        self._attention_blocks = tuple(module for module in self.modules() if isinstance(module, PreLNBlock))

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Observation sequences ``(B, T, ...)`` per key -> states ``(B, T, output_dim)``."""
        return self.temporal(self.embedding(self.encoder(observations, batch_dims=2)))

    @property
    def draws_eval_dropout(self) -> bool:
        """Whether evaluation mode still draws attention dropout (``eval_attention_dropout``, the authors' acting).

        Then every pass draws new masks for every earlier step as well, as their code, which re-encodes its whole
        memory at each env step, does; cached keys and values would keep the old ones, so :meth:`step` refuses and
        acting recomputes the episode (:meth:`~sb3_apple.common.history.EpisodeHistory.latest_states`).
        """
        return any(block.eval_attention_dropout for block in self._attention_blocks)

    def new_cache(self, num_sequences: int, max_steps: int, device: torch.device) -> list[torch.Tensor]:
        """What :meth:`step` keeps of the earlier steps (the transformer's keys and values, the LSTM's carry)."""
        return self.temporal.new_cache(num_sequences, max_steps, device)

    def step(
        self, observation: dict[str, torch.Tensor], cache: list[torch.Tensor], steps: torch.Tensor
    ) -> torch.Tensor:
        """The state ``h_t`` of one new observation ``(N, ...)`` per sequence, at step ``steps[i]``, without
        recomputing the earlier steps: acting costs the same at every step. Evaluation mode only (no dropout); equal
        to ``forward`` over the whole sequences within float tolerance (tested)."""
        if self.training:
            raise RuntimeError("Backbone.step is for acting: call it in evaluation mode (set_training_mode(False)).")
        if self.draws_eval_dropout:
            raise RuntimeError(
                "Backbone.step caches the earlier steps, but eval_attention_dropout draws new masks for them at every "
                "pass: call the backbone on the whole episode instead (EpisodeHistory.latest_states does)."
            )
        return self.temporal.step(self.embedding(self.encoder(observation, batch_dims=1)), cache, steps)


class QNetwork(nn.Module):
    """``Q(h, a)``: normalized inputs, two hidden layers (with a residual connection by default), ReLU, a scalar output.

    As in the authors' critic, ``h`` and ``a`` are normalized apart (``input_norm``), and their concatenation once more
    by a norm of the hidden layers' kind (their ``DenseQFunctionBackbone`` normalizes its input); the residual adds
    the concatenation from before that second norm.

    :param state_dim: Width of ``h``.
    :param action_dim: Width of ``a``.
    :param hidden_dim: Width of the hidden layers.
    :param norm: Of the hidden layers and the joined input: ``"batch_norm"`` (torch's, running-average decay 0.99),
        ``"batch_renorm"`` (sb3-contrib's BatchRenorm1d, the same decay), ``"layer_norm"`` or ``"none"``.
    :param renorm_warmup_steps: Steps during which BatchRenorm behaves as BatchNorm.
    :param input_norm: Of ``h`` and ``a`` (one of ``norm``'s choices; ``None``: the same as ``norm``).
    :param skip_connection: Add the (zero-padded) input to the second hidden layer, as the authors' transformer
        critics do; their LSTM critics have none.
    :param hidden_norm_statistics: What the hidden layers' batch norms normalize by outside training (in the actor
        loss): ``"batch"``, the batch at hand, as in the authors' critic (its ``DenseQFunctionBackbone`` calls those
        norms without the evaluation flag), leaving the running statistics as they were; or ``"running"``, the
        running statistics (torch's convention, which the input norms follow in either case).
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        hidden_dim: int = 256,
        norm: str = "batch_norm",
        renorm_warmup_steps: int = 100_000,
        input_norm: str | None = None,
        skip_connection: bool = True,
        hidden_norm_statistics: str = "batch",
    ):
        super().__init__()
        input_norm = norm if input_norm is None else input_norm
        for name, value in (("norm", norm), ("input_norm", input_norm)):
            if value not in CRITIC_NORMS:
                raise ValueError(f"{name} must be one of {CRITIC_NORMS}, got {value!r}.")
        if hidden_norm_statistics not in HIDDEN_NORM_STATISTICS:
            raise ValueError(
                f"hidden_norm_statistics must be one of {HIDDEN_NORM_STATISTICS}, got {hidden_norm_statistics!r}."
            )
        self.hidden_norm_statistics = hidden_norm_statistics

        def make_norm(kind: str, width: int) -> nn.Module:
            if kind == "batch_norm":  # torch's momentum 0.01 is a running-average decay of 0.99
                return nn.BatchNorm1d(width, momentum=0.01)
            if kind == "batch_renorm":
                return BatchRenorm1d(width, momentum=0.01, warmup_steps=renorm_warmup_steps)
            if kind == "layer_norm":
                return nn.LayerNorm(width, eps=LAYER_NORM_EPS)
            return nn.Identity()

        self.input_dim = state_dim + action_dim
        self.hidden_dim = hidden_dim
        self.skip_connection = skip_connection
        self.state_norm, self.action_norm = make_norm(input_norm, state_dim), make_norm(input_norm, action_dim)
        self.join_norm = make_norm(norm, self.input_dim)
        self.hidden1, self.norm1 = nn.Linear(self.input_dim, hidden_dim), make_norm(norm, hidden_dim)
        self.hidden2, self.norm2 = nn.Linear(hidden_dim, hidden_dim), make_norm(norm, hidden_dim)
        self.output = nn.Linear(hidden_dim, 1)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``(N, state_dim), (N, action_dim)`` -> ``(N,)``."""
        x = torch.cat([self.state_norm(state), self.action_norm(action)], dim=-1)
        hidden = torch.relu(self._hidden_norm(self.norm1, self.hidden1(self.join_norm(x))))
        hidden = self._hidden_norm(self.norm2, self.hidden2(hidden))
        if self.skip_connection:
            # The residual is the input, zero-padded or cut to the hidden width (as in the authors' critic).
            hidden = hidden + nn.functional.pad(x, (0, max(0, self.hidden_dim - self.input_dim)))[:, : self.hidden_dim]
        return self.output(torch.relu(hidden))[:, 0]

    def _hidden_norm(self, norm: nn.Module, x: torch.Tensor) -> torch.Tensor:
        if self.training or self.hidden_norm_statistics == "running":
            return norm(x)
        statistics = dict(norm.named_buffers(recurse=False))
        if not statistics:  # LayerNorm, none: nothing that differs between the modes
            return norm(x)
        # Training-mode normalization by this batch, updating copies of the running statistics that are then
        # dropped, as the authors' actor loss drops those updates (copies: autograd keeps what the pass read).
        for name, buffer in statistics.items():
            setattr(norm, name, buffer.clone())
        norm.train(True)
        try:
            return norm(x)
        finally:
            norm.train(False)
            for name, buffer in statistics.items():
                setattr(norm, name, buffer)
