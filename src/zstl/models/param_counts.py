"""``zstl info``: parameter counts of both models, per component.

The models are built on the ``meta`` device from architectures only (no weights
loaded, no memory used), once with the configured ``text.model`` and once with
``bert-base-uncased`` (the paper's text encoder) for comparison. Counts depend on
the architecture, not on the tokenizer, so the shipped MiniLM tokenizer serves both.
"""

from __future__ import annotations

from collections import defaultdict

import torch
from torch import nn
from transformers import AutoModel

from zstl.config import Params
from zstl.models.embedding import build_embedding_model
from zstl.models.text import BERT_BASE, TextEncoder, minilm_tokenizer, text_backbone_config
from zstl.models.trajectory import build_trajectory_model


def parameter_counts(model: nn.Module) -> dict[str, tuple[int, int]]:
    """(total, trainable) parameters per top-level component, plus ``"all"``."""
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for name, p in model.named_parameters():
        for key in (name.split(".")[0], "all"):
            counts[key][0] += p.numel()
            counts[key][1] += p.numel() if p.requires_grad else 0
    return {k: (v[0], v[1]) for k, v in counts.items()}


def _text_encoder(params: Params, name: str, pooling: str) -> TextEncoder:
    backbone = AutoModel.from_config(text_backbone_config(name))
    cfg = params.text
    return TextEncoder(backbone, minilm_tokenizer(), pooling=pooling, max_length=cfg.max_length, freeze=cfg.freeze)


def model_counts(params: Params, text_model: str) -> dict[str, dict[str, tuple[int, int]]]:
    """Counts of the embedding and trajectory models built with ``text_model``."""
    with torch.device("meta"):
        embedding = build_embedding_model(params, text=_text_encoder(params, text_model, "mean"))
        trajectory = build_trajectory_model(params, text=_text_encoder(params, text_model, "cls"))
    return {"embedding": parameter_counts(embedding), "trajectory": parameter_counts(trajectory)}


def _format_model(title: str, counts: dict[str, tuple[int, int]]) -> list[str]:
    total, trainable = counts["all"]
    lines = [f"  {title:<12} {total:>13,} total  {trainable:>13,} trainable  ({total / 1e6:.1f}M)"]
    lines += [f"    {k:<10} {t:>13,} total  {g:>13,} trainable" for k, (t, g) in counts.items() if k != "all"]
    return lines


def format_info(params: Params) -> str:
    """Parameter counts (total and trainable, per component) for both models and text models."""
    names = dict.fromkeys([params.text.model, BERT_BASE])
    lines = ["Parameter counts"]
    for name in names:
        label = "text.model" if name == params.text.model else "for comparison"
        frozen = "frozen" if params.text.freeze else "trained"
        lines.append(f"text model {name} ({label}, {frozen})")
        for mode, counts in model_counts(params, name).items():
            lines += _format_model(mode, counts)
    return "\n".join(lines)
