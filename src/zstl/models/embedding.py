"""Embedding mode: four encoders projected into one L2-normalised space (CLIP-style).

Text (mean pooling), depth (pooled ResNet-18), LiDAR (mean over scans) and actions
(masked mean over steps) are each projected to ``embedding.dim`` and normalised. The
model owns the InfoNCE logit scale, as in open_clip: a fixed 1/tau buffer, or a
learnable log-scale initialised at log(1/tau) whose scale is clamped at 100.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zstl.config import Params
from zstl.schema.modalities import MODALITIES
from zstl.models.encoders import ActionEncoder, DepthEncoder, LidarEncoder, Projection
from zstl.models.encoders import build_depth_encoder, build_lidar_encoder
from zstl.models.text import TextEncoder, build_text_encoder

MAX_LOGIT_SCALE = 100.0


class EmbeddingModel(nn.Module):
    """forward(batch) -> {"text", "depth", "lidar", "action"}: (B, dim) unit vectors each."""

    def __init__(
        self,
        text: TextEncoder,
        depth: DepthEncoder,
        lidar: LidarEncoder,
        action: ActionEncoder,
        *,
        dim: int,
        tau: float,
        learnable_temperature: bool = False,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        self.text, self.depth, self.lidar, self.action = text, depth, lidar, action
        in_dims = {"text": text.out_dim, "depth": depth.out_dim, "lidar": lidar.out_dim, "action": action.out_dim}
        self.proj = nn.ModuleDict({m: Projection(in_dims[m], dim, dropout) for m in MODALITIES})
        log_scale = torch.tensor(math.log(1.0 / tau))
        if learnable_temperature:
            self.log_logit_scale = nn.Parameter(log_scale)
        else:
            self.register_buffer("log_logit_scale", log_scale)
        self.learnable_temperature = learnable_temperature

    def logit_scale(self) -> Tensor:
        """1/tau; when learnt, clamped at ``MAX_LOGIT_SCALE`` (no gradient beyond it)."""
        scale = self.log_logit_scale.exp()
        return scale.clamp(max=MAX_LOGIT_SCALE) if self.learnable_temperature else scale

    def features(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """Pooled, LayerNormed encoder outputs before projection."""
        return {
            "text": self.text(batch["instruction"]),  # (B, H)
            "depth": self.depth.pooled(self.depth.batch_feature_map(batch)),  # (B, 512)
            "lidar": self.lidar(batch["lidar"]).mean(dim=1),  # (B, T, F) -> (B, F)
            "action": self.action(batch["actions"], batch["mask"]),  # (B, hidden)
        }

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        return {m: F.normalize(self.proj[m](f), dim=-1) for m, f in self.features(batch).items()}


def build_embedding_model(params: Params, *, text: TextEncoder | None = None) -> EmbeddingModel:
    """The embedding model of ``params``; ``text`` replaces the encoder named by ``text.model``."""
    cfg = params.embedding
    return EmbeddingModel(
        text if text is not None else build_text_encoder(params.text, pooling="mean"),
        build_depth_encoder(params.vision),
        build_lidar_encoder(params.lidar),
        ActionEncoder(cfg.action_hidden),
        dim=cfg.dim,
        tau=params.tau,
        learnable_temperature=cfg.learnable_temperature,
        dropout=cfg.dropout,
    )
