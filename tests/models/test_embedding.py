"""Embedding model: outputs, logit scale, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from zstl.config import EmbeddingConfig, LidarConfig, Params, TextConfig
from zstl.training.losses import contrastive_loss
from zstl.models.embedding import MAX_LOGIT_SCALE, build_embedding_model

B = 3


def _params(learnable_temperature: bool = False, encoder: str = "conv") -> Params:
    return Params(
        text=TextConfig(model="tiny-random-bert"),
        lidar=LidarConfig(channels=4, encoder=encoder),
        embedding=EmbeddingConfig(dim=16, action_hidden=8, learnable_temperature=learnable_temperature),
    )


def _batch() -> dict:
    g = torch.Generator().manual_seed(0)
    mask = torch.ones(B, 50)
    mask[1, 20:] = 0.0
    return {
        "depth": torch.rand(B, 1, 224, 224, generator=g),
        "lidar": torch.rand(B, 51, 360, generator=g) * 2 - 1,
        "instruction": ["go forward one meter", "turn right", "go forward one meter"],
        "actions": torch.rand(B, 50, 3, generator=g) * 2 - 1,
        "mask": mask,
    }


@pytest.mark.parametrize("encoder", ["conv", "bilstm"])
def test_outputs_are_unit_vectors_of_every_modality(encoder):
    torch.manual_seed(0)
    out = build_embedding_model(_params(encoder=encoder)).eval()(_batch())
    assert set(out) == {"text", "depth", "lidar", "action"}
    for emb in out.values():
        assert emb.shape == (B, 16)
        torch.testing.assert_close(emb.norm(dim=-1), torch.ones(B))


def test_fixed_logit_scale_is_a_buffer():
    model = build_embedding_model(_params())
    assert model.logit_scale().item() == pytest.approx(1 / 0.07)
    assert "log_logit_scale" in dict(model.named_buffers())
    assert "log_logit_scale" not in dict(model.named_parameters())


def test_learnable_logit_scale_is_clamped():
    model = build_embedding_model(_params(learnable_temperature=True))
    assert model.log_logit_scale.requires_grad
    assert model.log_logit_scale.item() == pytest.approx(math.log(1 / 0.07))
    with torch.no_grad():
        model.log_logit_scale.fill_(math.log(1000.0))
    assert model.logit_scale().item() == pytest.approx(MAX_LOGIT_SCALE)


def test_every_trainable_parameter_gets_a_gradient():
    torch.manual_seed(0)
    model = build_embedding_model(_params(learnable_temperature=True)).train()
    out = model(_batch())
    loss = contrastive_loss(out, EmbeddingConfig().pairs, model.logit_scale(), groups=torch.tensor([0, 1, 0]))
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert not missing
    assert not any(p.requires_grad for p in model.text.backbone.parameters())  # text.freeze defaults to true
