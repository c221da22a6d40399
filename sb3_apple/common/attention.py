"""Attention and dropout for the backbone, fast on the CPU (the kernels that profiling found slowest there).

:func:`attention` runs torch's fused ``scaled_dot_product_attention`` on other devices and a keys-first kernel with a
hand-written backward pass on the CPU; :func:`dropout` draws its mask from 15-bit lanes of 64-bit random integers.
Both are tested against their textbook forms.
"""

from __future__ import annotations

import functools
import math

import torch
from torch import nn


def dropout(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Inverted dropout, as ``nn.functional.dropout``, with a faster mask on the CPU.

    torch's CPU dropout draws one Bernoulli sample per element (~6 ns each), which made mask generation a tenth of a
    CircleSquare update on the CPU and a fifth with the ViT. Here one 64-bit random integer gives four 15-bit uniforms
    (~0.5 ns per element); the keep probability is quantized to 1/32768 (0.900004 for p = 0.1). Other devices use
    torch's own fused dropout.
    """
    if not training or p == 0.0:
        return x
    if x.device.type != "cpu":
        return nn.functional.dropout(x, p, training=True)
    return x * _keep_mask(x.shape, p, x.device)


def _keep_mask(shape: tuple[int, ...], p: float, device: torch.device) -> torch.Tensor:
    """``1 / (1 - p)`` where an element is kept (probability ``1 - p``), else 0."""
    count = math.prod(shape)
    # random_() on int64 draws from [0, 2^63 - 1]; masking each 16-bit lane to 15 bits keeps all four lanes uniform.
    bits = torch.empty((count + 3) // 4, dtype=torch.int64, device=device).random_()
    uniform15 = bits.view(torch.int16)[:count].view(shape) & 0x7FFF
    return (uniform15 >= round(p * 32768)) * (1.0 / (1.0 - p))


class Dropout(nn.Dropout):
    """``nn.Dropout`` (same arguments) on :func:`dropout`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return dropout(x, self.p, self.training)


@functools.lru_cache(maxsize=64)
def _future_keys(steps: int, device: torch.device) -> torch.Tensor:
    """``(keys, queries)``: True where a key comes after its query, which a causal query must not attend to (never
    modify the result)."""
    with torch.inference_mode(False):  # cached: a cached inference tensor could not be used by autograd later
        return torch.ones(steps, steps, dtype=torch.bool, device=device).tril(-1)


class _KeysFirstAttention(torch.autograd.Function):
    """Attention with dropout on the weights, on ``(N, T, d)`` queries, keys and values, for the CPU.

    The weights are held keys-first, ``(N, keys, queries)``: torch's CPU softmax over a short last dimension (17 keys
    in the ViT) barely vectorizes, and over the keys-first dimension it runs on contiguous query vectors instead.
    The backward pass is written out on contiguous 3-D operands, since autograd's bmm backward on the head-split views
    of a block fell back to one copy per matrix. Together these made a ViT block's attention about 1.8x faster
    (docs/notes/2026-12-16_update_throughput_against_commit_74e3cc5_side_by_side.md).
    """

    @staticmethod
    def forward(ctx, q, k, v, keep_t, causal, scale):  # type: ignore[override]
        scores_t = torch.bmm(k, q.transpose(1, 2)).mul_(scale)
        if causal:
            scores_t.masked_fill_(_future_keys(q.shape[1], q.device), float("-inf"))
        weights_t = scores_t.softmax(dim=1)
        kept_t = weights_t if keep_t is None else weights_t * keep_t
        ctx.save_for_backward(q, k, v, weights_t, kept_t, keep_t)
        ctx.scale = scale
        return torch.bmm(kept_t.transpose(1, 2), v)

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        q, k, v, weights_t, kept_t, keep_t = ctx.saved_tensors
        grad = grad.contiguous()
        grad_weights_t = torch.bmm(v, grad.transpose(1, 2))
        if keep_t is not None:
            grad_weights_t.mul_(keep_t)
        grad_scores_t = torch._softmax_backward_data(grad_weights_t, weights_t, 1, weights_t.dtype).mul_(ctx.scale)
        grad_q = torch.bmm(grad_scores_t.transpose(1, 2), k)
        grad_k = torch.bmm(grad_scores_t, q)
        grad_v = torch.bmm(kept_t, grad)
        return grad_q, grad_k, grad_v, None, None, None


def attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, dropout_p: float, causal: bool, shared_dropout: bool = True
) -> torch.Tensor:
    """Multi-head attention of ``(..., Tq, d)`` queries on ``(..., Tk, d)`` keys and values (leading dimensions:
    batch and heads), dropout on the weights.

    With ``shared_dropout`` (the authors' code: Flax's ``broadcast_dropout=True``), one ``(Tq, Tk)`` keep mask serves
    every batch entry and head; otherwise each weight has its own. On other devices ``scaled_dot_product_attention``
    (torch's fused kernel) runs wherever it can, which is whenever no mask is shared; the CPU runs
    :class:`_KeysFirstAttention`, faster there than torch's unfused path (which SDPA takes with dropout on the CPU).
    ``causal`` needs ``Tq == Tk``.
    """
    *leading, query_steps, dims = q.shape
    key_steps = k.shape[-2]
    if causal and query_steps != key_steps:
        raise ValueError(f"causal attention needs as many queries as keys, got {query_steps} and {key_steps}.")
    use_fused = q.device.type != "cpu" and (dropout_p == 0.0 or not shared_dropout)
    if use_fused:
        return nn.functional.scaled_dot_product_attention(q, k, v, dropout_p=dropout_p, is_causal=causal)
    q, k, v = (x.reshape(-1, x.shape[-2], x.shape[-1]) for x in (q, k, v))
    keep_t = None
    if dropout_p > 0.0:
        # Drawn queries-first and transposed: the same masks as the textbook (queries, keys) layout draws.
        shape = (query_steps, key_steps) if shared_dropout else (len(q), query_steps, key_steps)
        keep_t = _keep_mask(shape, dropout_p, q.device).transpose(-2, -1)
    out = _KeysFirstAttention.apply(q, k, v, keep_t, causal, dims**-0.5)
    return out.reshape(*leading, query_steps, v.shape[-1])
