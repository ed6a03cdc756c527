"""The four input modalities of the models, and the ``a-b`` keys that name a pair of them.

Contrastive terms are weighted per pair in params (``embedding.pairs``,
``trajectory.contrastive_pairs``), keyed ``"text-action"`` and so on.
"""

from __future__ import annotations

import typing
from typing import Literal, Mapping

Modality = Literal["text", "depth", "lidar", "action"]
MODALITIES: tuple[str, ...] = typing.get_args(Modality)


def split_pair(key: str) -> tuple[str, str]:
    """The two modalities of a pair key ``a-b``; ``ValueError`` unless they are two different ones."""
    parts = key.split("-")
    if len(parts) != 2 or parts[0] == parts[1] or not all(p in MODALITIES for p in parts):
        raise ValueError(f"{key!r} must be two different of {list(MODALITIES)} joined by '-'")
    return parts[0], parts[1]


def pair_modalities(pairs: Mapping[str, float]) -> tuple[str, ...]:
    """Modalities named by ``a-b`` pair keys, in ``MODALITIES`` order."""
    named = {m for key in pairs for m in split_pair(key)}
    return tuple(m for m in MODALITIES if m in named)
