"""Depth, LiDAR and action encoders."""

from __future__ import annotations

import pytest
import torch
import torchvision

from zstl.core.errors import UserError
from zstl.models.encoders import ActionEncoder, DepthEncoder, LidarEncoder

SECTORS = 8


@pytest.fixture(scope="module")
def depth_encoder() -> DepthEncoder:
    torch.manual_seed(0)
    return DepthEncoder().eval()


def test_depth_outputs(depth_encoder):
    depth = torch.rand(2, 1, 224, 224)
    with torch.no_grad():
        fmap = depth_encoder.feature_map(depth)
        pooled, tokens = depth_encoder.pooled(fmap), depth_encoder.tokens(fmap)
    assert fmap.shape == (2, 512, 7, 7) and pooled.shape == (2, 512) and tokens.shape == (2, 49, 512)
    # tokens are row-major: token r*7 + c is the feature at row r, column c
    torch.testing.assert_close(tokens[:, 3 * 7 + 5], depth_encoder.norm(fmap[:, :, 3, 5]))
    torch.testing.assert_close(pooled, depth_encoder.norm(fmap.mean(dim=(2, 3))))


def test_depth_features_replace_the_image(depth_encoder):
    fmap = torch.randn(2, 512, 7, 7)
    assert depth_encoder.batch_feature_map({"depth_features": fmap}) is fmap
    depth = torch.rand(2, 1, 224, 224)
    with torch.no_grad():
        torch.testing.assert_close(depth_encoder.batch_feature_map({"depth": depth}), depth_encoder.feature_map(depth))


def test_same_features_needs_equal_backbones_and_autocast(depth_encoder):
    copy = DepthEncoder().eval()
    copy.load_state_dict(depth_encoder.state_dict())
    copy.norm.weight.data += 1.0  # after the backbone: its feature maps are unaffected
    assert depth_encoder.same_features(copy) and copy.same_features(depth_encoder)
    bf16 = DepthEncoder(cpu_bf16=True).eval()
    bf16.load_state_dict(depth_encoder.state_dict())
    assert not depth_encoder.same_features(bf16)
    other = DepthEncoder().eval()
    other.load_state_dict(depth_encoder.state_dict())
    other.backbone.conv1.weight.data[0, 0, 0, 0] += 1e-6
    assert not depth_encoder.same_features(other)
    other.load_state_dict(depth_encoder.state_dict())
    other.backbone.bn1.running_mean[0] += 1e-6  # a BatchNorm buffer
    assert not depth_encoder.same_features(other)


def test_rgb_weights_are_summed_into_one_channel(tmp_path):
    torch.manual_seed(1)
    resnet = torchvision.models.resnet18(weights=None)
    path = tmp_path / "resnet18.pt"
    torch.save(resnet.state_dict(), path)
    enc = DepthEncoder(weights=path)
    torch.testing.assert_close(enc.backbone.conv1.weight, resnet.conv1.weight.sum(dim=1, keepdim=True))
    torch.testing.assert_close(enc.backbone.layer3[1].conv2.weight, resnet.layer3[1].conv2.weight)
    torch.testing.assert_close(enc.backbone.bn1.running_var, resnet.bn1.running_var)


def test_missing_or_wrong_weights_raise(tmp_path):
    with pytest.raises(UserError, match="vision.weights"):
        DepthEncoder(weights=tmp_path / "absent.pt")
    path = tmp_path / "wrong.pt"
    torch.save({"conv1.weight": torch.zeros(64, 1, 7, 7)}, path)
    with pytest.raises(UserError, match="not a ResNet-18 state dict"):
        DepthEncoder(weights=path)


def test_frozen_depth_encoder_stays_in_eval():
    enc = DepthEncoder(freeze=True).train()
    assert not enc.backbone.training and not enc.backbone.bn1.training
    assert not any(p.requires_grad for p in enc.backbone.parameters())
    assert enc.norm.weight.requires_grad


@pytest.mark.parametrize("kind, channels, out_dim", [("conv", 8, 8 * SECTORS), ("bilstm", 6, 12 * SECTORS)])
def test_lidar_shapes(kind, channels, out_dim):
    enc = LidarEncoder(encoder=kind, channels=channels, sectors=SECTORS)
    out = enc(torch.rand(2, 51, 360) * 2 - 1)
    assert enc.out_dim == out_dim and out.shape == (2, 51, out_dim)
    out.sum().backward()
    assert all(p.grad is not None for p in enc.parameters())


def test_conv_lidar_is_rotation_equivariant():
    # Circular padding: turning the scan by one sector (45 rays) turns the sector features.
    torch.manual_seed(0)
    enc = LidarEncoder(encoder="conv", channels=4, sectors=SECTORS)
    scans = torch.rand(1, 3, 360)
    with torch.no_grad():
        out = enc(scans).reshape(1, 3, 4, SECTORS)
        turned = enc(torch.roll(scans, 360 // SECTORS, dims=-1)).reshape(1, 3, 4, SECTORS)
    torch.testing.assert_close(turned, torch.roll(out, 1, dims=-1), atol=1e-5, rtol=1e-5)


def test_lidar_scans_are_encoded_independently():
    enc = LidarEncoder(encoder="bilstm", channels=4, sectors=SECTORS)
    scans = torch.rand(1, 3, 360)
    changed = scans.clone()
    changed[0, 2] = -1.0
    with torch.no_grad():
        a, b = enc(scans), enc(changed)
    torch.testing.assert_close(a[:, :2], b[:, :2])
    assert not torch.allclose(a[:, 2], b[:, 2])


def test_action_encoder_masks_and_order():
    torch.manual_seed(0)
    enc = ActionEncoder(hidden=16)
    actions = torch.rand(2, 50, 3) * 2 - 1
    mask = torch.zeros(2, 50)
    mask[:, :20] = 1.0
    noisy = actions.clone()
    noisy[:, 20:] = torch.rand(2, 30, 3)
    reversed_valid = actions.clone()
    reversed_valid[:, :20] = actions[:, :20].flip(1)
    out = enc(actions, mask)
    assert out.shape == (2, 16)
    torch.testing.assert_close(enc(noisy, mask), out)  # padded steps are ignored
    assert not torch.allclose(enc(reversed_valid, mask), out, atol=1e-4)  # order matters
    assert torch.isfinite(enc(actions, torch.zeros(2, 50))).all()  # all-padded samples


def test_bf16_backbone_returns_float32_close_to_full_precision():
    torch.manual_seed(0)
    enc = DepthEncoder(cpu_bf16=True).eval()
    depth = torch.rand(2, 1, 224, 224)
    with torch.no_grad():
        fast = enc.feature_map(depth)
        enc.cpu_bf16 = False
        full = enc.feature_map(depth)
    assert fast.dtype == torch.float32 and fast.shape == (2, 512, 7, 7)
    assert torch.corrcoef(torch.stack([fast.flatten(), full.flatten()]))[0, 1] > 0.99
