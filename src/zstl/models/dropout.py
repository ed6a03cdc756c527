"""Dropout with a cheaper random mask on the CPU.

``torch.nn.Dropout`` draws its CPU mask with ``bernoulli_``, one Mersenne Twister draw
and a float comparison per element: about 10 ms for the decoder's (16, 50, 2048)
feed-forward activations on two cores, more than that layer's matrix products in
bfloat16. ``Dropout`` here draws 64-bit words instead and compares each of their four
16-bit lanes with the threshold, so one draw covers four elements. The drop
probability is ``p`` rounded to a multiple of 1/65536; the kept elements are scaled by
1 / (1 - p), as in ``nn.Dropout``. Elsewhere than the CPU it is ``F.dropout``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

LANES = 4  # 16-bit lanes per 64-bit word
LEVELS = 1 << 16


def keep_mask(shape: torch.Size | tuple[int, ...], p: float, *, device: torch.device | str = "cpu") -> Tensor:
    """A boolean mask of ``shape``, each element True with probability 1 - p (p to 1/65536).

    Draws from torch's default generator for ``device``, so ``torch.manual_seed`` fixes it.
    """
    drops = round(p * LEVELS)  # of the 65536 lane values, this many drop
    if drops >= LEVELS:
        return torch.zeros(shape, dtype=torch.bool, device=device)
    count = math.prod(shape)
    words = torch.empty(-(-count // LANES), dtype=torch.int64, device=device).random_(-(2**63), 2**63 - 1)
    lanes = words.view(torch.int16)[:count].view(shape)  # uniform over [-32768, 32767]
    return lanes >= drops - LEVELS // 2


def dropout(x: Tensor, p: float, training: bool) -> Tensor:
    """``F.dropout(x, p, training)`` with the mask of ``keep_mask`` on the CPU."""
    if not training or p == 0.0:
        return x
    if x.device.type != "cpu" or p >= 1.0:
        return F.dropout(x, p, training)
    return torch.where(keep_mask(x.shape, p, device=x.device), x * (1.0 / (1.0 - p)), 0.0)


class Dropout(nn.Module):
    """``nn.Dropout`` with ``dropout``'s mask; no parameters, so state dicts are unchanged."""

    def __init__(self, p: float = 0.5) -> None:
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"dropout probability must be in [0, 1], got {p}")
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        return dropout(x, self.p, self.training)

    def extra_repr(self) -> str:
        return f"p={self.p}"
