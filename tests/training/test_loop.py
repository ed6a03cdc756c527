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


def test_autocast_dtype_follows_precision_on_cpu_and_amp_on_cuda(monkeypatch):
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert loop.autocast_dtype(cuda, "fp32", amp=True) == torch.float16
    assert loop.autocast_dtype(cuda, "bf16", amp=False) is None
    assert loop.autocast_dtype(cpu, "bf16", amp=True) == torch.bfloat16
    assert loop.autocast_dtype(cpu, "fp32", amp=True) is None
    monkeypatch.setattr(loop, "cpu_has_fast_bf16", lambda: True)
    assert loop.autocast_dtype(cpu, "auto", amp=False) == torch.bfloat16
    monkeypatch.setattr(loop, "cpu_has_fast_bf16", lambda: False)
    assert loop.autocast_dtype(cpu, "auto", amp=False) is None
    assert [loop.precision_name(d) for d in (None, torch.bfloat16, torch.float16)] == ["fp32", "bf16", "fp16"]


def test_bf16_training_keeps_weights_optimiser_state_and_loss_in_float32():
    from zstl.config import OptimConfig
    from zstl.training.distributed import Context

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(8, 16), torch.nn.ReLU(), torch.nn.Linear(16, 1))
    ctx = Context(rank=0, world_size=1, local_rank=0, local_world_size=1, device=torch.device("cpu"))
    trainer = loop.build_trainer(model, OptimConfig(precision="bf16"), 4, ctx, amp=False)
    assert trainer.precision == "bf16"
    with trainer.autocast():
        out = trainer.model(torch.randn(4, 8))
    assert out.dtype == torch.bfloat16
    loss = (out.float() ** 2).mean()
    loss.backward()
    trainer.optimizer.step()
    state = [s for group in trainer.optimizer.state.values() for s in group.values() if torch.is_tensor(s) and s.dim()]
    assert all(p.dtype == torch.float32 and p.grad.dtype == torch.float32 for p in model.parameters())
    assert state and all(s.dtype == torch.float32 for s in state)
