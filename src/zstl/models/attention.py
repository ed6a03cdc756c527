"""Multi-head attention in training, with the attention weights dropped out by ``models.dropout``.

``nn.MultiheadAttention`` draws its attention-weight dropout with ``bernoulli_`` on the
CPU (see ``zstl.models.dropout``). ``attend`` computes the same attention from the
module's own weights, so state dicts are unchanged: the input projections, softmax of
the scaled scores, dropout of the weights, the weighted values and the output projection.
In eval mode, or off the CPU, it calls the module itself.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zstl.models.dropout import dropout


def _heads(x: Tensor, weight: Tensor, bias: Tensor | None, heads: int) -> Tensor:
    """(B, L, d) -> (B, heads, L, d / heads), after the input projection."""
    batch, length, _ = x.shape
    return F.linear(x, weight, bias).view(batch, length, heads, -1).transpose(1, 2)


def attend(mha: nn.MultiheadAttention, query: Tensor, key: Tensor, value: Tensor) -> Tensor:
    """``mha(query, key, value, need_weights=False)[0]`` for a batch-first module without masks.

    query (B, Lq, d), key and value (B, Lk, d) -> (B, Lq, d).
    """
    if not (mha.training and mha.dropout > 0.0 and query.device.type == "cpu"):
        return mha(query, key, value, need_weights=False)[0]
    weights = mha.in_proj_weight.chunk(3)
    biases = mha.in_proj_bias.chunk(3) if mha.in_proj_bias is not None else (None, None, None)
    q, k, v = (_heads(x, w, b, mha.num_heads) for x, w, b in zip((query, key, value), weights, biases))
    scores = q @ k.transpose(-2, -1) * q.shape[-1] ** -0.5  # (B, h, Lq, Lk)
    attended = dropout(torch.softmax(scores, dim=-1), mha.dropout, True) @ v  # (B, h, Lq, d / h)
    return mha.out_proj(attended.transpose(1, 2).flatten(2))
