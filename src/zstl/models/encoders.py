"""Depth, LiDAR and action encoders, and the projection into a shared space.

Each encoder ends in LayerNorm (the paper normalises every encoder output before its
projection); ``Projection`` then applies dropout and a linear map. The embedding and
trajectory models use the same encoder classes under the same attribute names
(``depth``, ``lidar``, ``action``), so trained encoder weights carry over from one to
the other.

* Depth: torchvision ResNet-18 with a 1-channel ``conv1``; dual output, the pooled
  512 vector (embedding mode) or the (512, 7, 7) map as 49 tokens (trajectory mode).
* LiDAR: a per-scan encoder over the rays of each of the 51 scans, then average
  pooling into angular sectors; ``conv`` (two circular 1-D convolutions) or ``bilstm``.
* Action: a per-step MLP, mean-pooled over the valid steps.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any, Mapping

import torch
import torchvision
from torch import Tensor, nn

from zstl.schema import keys
from zstl.config import LidarConfig, VisionConfig
from zstl.core.errors import UserError
from zstl.core.inputs import load_tensors, read_bytes
from zstl.models.dropout import Dropout

RESNET_CHANNELS = 512
RESNET_STRIDE = 32
MAX_WEIGHTS_BYTES = 1 << 30  # ResNet-18's weights are 45 MB in float32


class Projection(nn.Module):
    """Dropout then a linear map into the shared space, on the last dimension."""

    def __init__(self, in_dim: int, out_dim: int, dropout: float = 0.1) -> None:
        super().__init__()
        self.dropout = Dropout(dropout)
        self.linear = nn.Linear(in_dim, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.linear(self.dropout(x))


def _load_resnet_weights(resnet: nn.Module, path: str | Path) -> None:
    """Load a ResNet-18 state dict; a 3-channel ``conv1`` is summed over its input channels.

    Summing keeps the response to a grey image, which is a depth image copied to RGB.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(
            f"vision.weights: no such file {path}; set vision.weights to null (random init) "
            "or to a local ResNet-18 state-dict file"
        )
    state = load_tensors(read_bytes(path, "vision.weights", MAX_WEIGHTS_BYTES), f"vision.weights {path}", "a ResNet-18 state dict")
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise UserError(f"vision.weights {path} is not a ResNet-18 state dict: it holds a {type(state).__name__} of other values")
    state = dict(state)
    if state.get("conv1.weight") is not None and state["conv1.weight"].shape[1] != 1:
        state["conv1.weight"] = state["conv1.weight"].sum(dim=1, keepdim=True)
    missing, unexpected = resnet.load_state_dict(state, strict=False)
    missing = [k for k in missing if not k.startswith("fc.")]
    if missing or unexpected:
        raise UserError(
            f"vision.weights {path} is not a ResNet-18 state dict: missing {missing[:5]}, unexpected {unexpected[:5]}"
        )


def resnet18_trunk(weights: str | Path | None = None) -> nn.Sequential:
    """ResNet-18 without its pooling and classifier, on 1-channel input: (B,1,H,W) -> (B,512,H/32,W/32)."""
    resnet = torchvision.models.resnet18(weights=None)
    resnet.conv1 = nn.Conv2d(1, 64, kernel_size=7, stride=2, padding=3, bias=False)
    if weights is not None:
        _load_resnet_weights(resnet, weights)
    names = ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4")
    return nn.Sequential(OrderedDict((n, getattr(resnet, n)) for n in names))


class DepthEncoder(nn.Module):
    """ResNet-18 depth encoder with a pooled and a token output.

    ``feature_map`` is the backbone alone, so a training stage can cache its output;
    ``batch_feature_map`` takes a batch's precomputed ``depth_features`` when present.
    A frozen encoder keeps its backbone (BatchNorm included) in eval mode.
    """

    out_dim = RESNET_CHANNELS

    def __init__(self, *, weights: str | Path | None = None, freeze: bool = False, cpu_bf16: bool = False) -> None:
        super().__init__()
        self.backbone = resnet18_trunk(weights).to(memory_format=torch.channels_last)
        self.norm = nn.LayerNorm(RESNET_CHANNELS)
        self.freeze = freeze
        self.cpu_bf16 = cpu_bf16
        if freeze:
            self.backbone.requires_grad_(False)
            self.backbone.eval()

    def train(self, mode: bool = True) -> "DepthEncoder":
        super().train(mode)
        if self.freeze:
            self.backbone.eval()
        return self

    def feature_map(self, depth: Tensor) -> Tensor:
        """(B, 1, 224, 224) -> (B, 512, 7, 7) float32.

        On a CPU with bfloat16 matrix units and ``cpu_bf16``, the backbone runs under
        bfloat16 autocast (about 10x faster with AMX); its output is cast back to float32,
        so everything after the backbone stays in full precision.
        """
        depth = depth.contiguous(memory_format=torch.channels_last)
        if self.cpu_bf16 and depth.device.type == "cpu":
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return self.backbone(depth).float()
        return self.backbone(depth)

    def cast_for_inference(self) -> None:
        """Cast a bfloat16 backbone's convolution weights to bfloat16 once, for repeated inference.

        Autocast keeps no cast of weights that need no gradient, so it casts them again at every
        call (about 8 ms a plan on 2 cores). The cast is the one autocast makes: the features
        are the same bit for bit. The encoder is for inference only afterwards.
        """
        if not self.cpu_bf16:
            return
        for conv in self.backbone.modules():
            if isinstance(conv, nn.Conv2d):
                conv.weight = nn.Parameter(conv.weight.detach().to(torch.bfloat16), requires_grad=False)

    def same_features(self, other: "DepthEncoder") -> bool:
        """Whether ``other.feature_map`` gives this encoder's feature maps bit for bit: the same
        backbone weights and buffers, and the same autocast (a trajectory model whose frozen
        backbone came from the embedding model shares it)."""
        mine, theirs = self.backbone.state_dict(), other.backbone.state_dict()
        return (
            self.cpu_bf16 == other.cpu_bf16
            and mine.keys() == theirs.keys()
            and all(a.dtype == theirs[k].dtype and torch.equal(a, theirs[k]) for k, a in mine.items())
        )

    def batch_feature_map(self, batch: Mapping[str, Any]) -> Tensor:
        if "depth_features" in batch:
            return batch["depth_features"]
        return self.feature_map(batch["depth"])

    def pooled(self, fmap: Tensor) -> Tensor:
        """Global average pooling: (B, 512, h, w) -> (B, 512)."""
        return self.norm(fmap.mean(dim=(2, 3)))

    def tokens(self, fmap: Tensor) -> Tensor:
        """Spatial tokens in row-major order: (B, 512, h, w) -> (B, h*w, 512)."""
        return self.norm(fmap.flatten(2).transpose(1, 2))


class ConvRays(nn.Module):
    """Two 1-D convolutions with circular padding (the scan wraps around): (N, 1, R) -> (N, C, R / stride^2).

    A stride above 1 downsamples the rays; it is what makes the encoder cheap on CPU
    (51 scans per sample), and the features are pooled into a few sectors anyway.
    """

    def __init__(self, channels: int, kernel_size: int = 5, stride: int = 1) -> None:
        super().__init__()
        pad = kernel_size // 2
        self.conv1 = nn.Conv1d(1, channels, kernel_size, stride=stride, padding=pad, padding_mode="circular")
        self.conv2 = nn.Conv1d(channels, channels, kernel_size, stride=stride, padding=pad, padding_mode="circular")
        self.act = nn.ReLU()
        self.out_channels = channels

    def forward(self, scans: Tensor) -> Tensor:
        return self.act(self.conv2(self.act(self.conv1(scans))))


class BiLSTMRays(nn.Module):
    """A 2-layer bidirectional LSTM along the rays of each scan: (N, 1, R) -> (N, 2C, R).

    It runs over the rays, the same per-scan role as ``ConvRays``, so both encoders
    give one token per scan and time is left to the temporal position embeddings and
    the decoder. The sequence starts straight ahead, so states know their bearing.
    """

    def __init__(self, channels: int, layers: int = 2) -> None:
        super().__init__()
        self.lstm = nn.LSTM(1, channels, num_layers=layers, batch_first=True, bidirectional=True)
        self.out_channels = 2 * channels

    def forward(self, scans: Tensor) -> Tensor:
        out, _ = self.lstm(scans.transpose(1, 2))  # (N, R, 2C)
        return out.transpose(1, 2)


class LidarEncoder(nn.Module):
    """Per-scan LiDAR features: (B, T, R) -> (B, T, out_dim), one temporal token per scan.

    Ray features are average-pooled into ``sectors`` equal angular sectors (adaptive
    average pooling) and flattened, so a scan's feature still says in which direction
    the obstacles are; LayerNorm follows. Embedding mode pools over scans itself.
    """

    def __init__(self, *, encoder: str, channels: int, sectors: int = 8, stride: int = 1) -> None:
        super().__init__()
        if encoder not in ("conv", "bilstm"):
            raise ValueError(f"lidar encoder must be 'conv' or 'bilstm', got {encoder!r}")
        self.rays = ConvRays(channels, stride=stride) if encoder == "conv" else BiLSTMRays(channels)
        self.pool = nn.AdaptiveAvgPool1d(sectors)
        self.out_dim = self.rays.out_channels * sectors
        self.norm = nn.LayerNorm(self.out_dim)

    def forward(self, scans: Tensor) -> Tensor:
        b, t, r = scans.shape
        x = self.rays(scans.reshape(b * t, 1, r))  # (B*T, C, R)
        x = self.pool(x).flatten(1)  # (B*T, C*sectors)
        return self.norm(x).reshape(b, t, -1)


class ActionEncoder(nn.Module):
    """Per-step MLP over normalised commands, mean-pooled over valid steps: (B, T, 3) -> (B, hidden).

    A learned per-step embedding is added after the first layer so that the pooled
    vector depends on the order of the commands, not only on their histogram.
    """

    def __init__(self, hidden: int, num_steps: int = keys.HORIZON) -> None:
        super().__init__()
        self.inp = nn.Linear(3, hidden)
        self.step = nn.Embedding(num_steps, hidden)
        self.out = nn.Linear(hidden, hidden)
        self.act = nn.ReLU()
        self.norm = nn.LayerNorm(hidden)
        self.out_dim = hidden

    def forward(self, actions: Tensor, mask: Tensor) -> Tensor:
        steps = actions.shape[1]
        h = self.out(self.act(self.inp(actions) + self.step.weight[:steps]))  # (B, T, hidden)
        m = mask.unsqueeze(-1).to(h.dtype)  # (B, T, 1)
        pooled = (h * m).sum(1) / m.sum(1).clamp_min(1.0)  # an all-padded sample pools to 0
        return self.norm(pooled)


def cpu_has_fast_bf16() -> bool:
    """Whether this CPU has bfloat16 matrix instructions (AMX or AVX-512 BF16)."""
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def build_depth_encoder(cfg: VisionConfig, *, freeze: bool = False) -> DepthEncoder:
    return DepthEncoder(weights=cfg.weights, freeze=freeze, cpu_bf16=cfg.cpu_bf16 and cpu_has_fast_bf16())


def build_lidar_encoder(cfg: LidarConfig) -> LidarEncoder:
    return LidarEncoder(encoder=cfg.encoder, channels=cfg.channels, sectors=cfg.sectors, stride=cfg.stride)
