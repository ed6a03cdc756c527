import math

import pytest
import torch

from zstl.training import loop
from zstl.training.distributed import resolve_device, setup


def test_warmup_cosine_ramps_up_then_decays_to_zero():
    factors = [loop.warmup_cosine(s, warmup_steps=4, total_steps=20) for s in range(20)]
    assert factors[:4] == [0.25, 0.5, 0.75, 1.0]
    assert factors[4] == 1.0 and all(a >= b for a, b in zip(factors[4:], factors[5:]))
    assert factors[-1] == pytest.approx(0.5 * (1 + math.cos(math.pi * 15 / 16)))
    assert loop.warmup_cosine(0, warmup_steps=0, total_steps=10) == 1.0


def test_device_auto_is_cpu_without_cuda(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert resolve_device("cpu") == torch.device("cpu")
    if not torch.cuda.is_available():
        assert setup("auto").device == torch.device("cpu") and not setup("auto").distributed
