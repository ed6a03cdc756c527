"""The training loop's compute: threads and seeds, optimiser, schedule, and one pass of training or validation.

* **Optimisation.** AdamW over the trainable parameters; the schedule is stepped per
  batch: linear warm-up over ``warmup_epochs`` epochs' worth of steps, then cosine
  decay towards 0 at the last step. Optional L2 gradient clipping.
* **Precision.** The forward pass runs under autocast: float16 with a GradScaler on
  CUDA with ``amp``; bfloat16 on a CPU by ``precision`` (``auto``: where the CPU has
  bfloat16 matrix units). Weights, optimiser state and losses stay in float32.
* **Speed.** ``torch.set_num_threads``: ``num_threads`` or the cores this process may
  use divided among the local ranks; frozen text features are cached once per
  instruction before the first epoch.
"""

from __future__ import annotations

import math
import os
import random
import time
from dataclasses import dataclass
from functools import partial
from typing import Any, Iterable, Mapping, Sequence, TypeVar

import numpy as np
import torch
from torch import Tensor, nn

from zstl.config import OptimConfig
from zstl.core.progress import is_terminal, progress
from zstl.models.encoders import cpu_has_fast_bf16
from zstl.models.text import TextEncoder
from zstl.training import distributed
from zstl.training.batches import BatchLoader
from zstl.training.distributed import Context
from zstl.training.objectives import Objective

T = TypeVar("T")


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def configure_threads(num_threads: int | None, local_world_size: int = 1) -> int:
    """``torch.set_num_threads``: ``num_threads``, or this process's cores shared among local ranks.

    More threads than free cores is much slower than fewer (intra-op threads wait on
    each other), so under torchrun the cores are divided among the local ranks.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    threads = num_threads or max(1, cores // local_world_size)
    torch.set_num_threads(threads)
    return threads


def warm_text_cache(text: TextEncoder, instructions: Sequence[str], batch_size: int = 64) -> None:
    """Fill a frozen text encoder's pooled and per-token caches, in a fixed order (no-op when trained)."""
    if not text.freeze:
        return
    with torch.no_grad():
        for start in range(0, len(instructions), batch_size):
            text.features(instructions[start : start + batch_size])
            text.token_states(instructions[start : start + batch_size])


def warmup_cosine(step: int, *, warmup_steps: int, total_steps: int) -> float:
    """LR factor at ``step`` (from 0): linear warm-up to 1, then cosine towards 0."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    progress_ = (step - warmup_steps) / max(1, total_steps - warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(progress_, 1.0)))


def build_optimizer(model: nn.Module, cfg: OptimConfig) -> torch.optim.AdamW:
    trainable = [p for p in model.parameters() if p.requires_grad]
    fused = all(p.device.type in ("cpu", "cuda") and p.dtype == torch.float32 for p in trainable)
    return torch.optim.AdamW(trainable, lr=cfg.lr, weight_decay=cfg.weight_decay, fused=fused)


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: OptimConfig, steps_per_epoch: int) -> torch.optim.lr_scheduler.LambdaLR:
    factor = partial(warmup_cosine, warmup_steps=cfg.warmup_epochs * steps_per_epoch, total_steps=cfg.epochs * steps_per_epoch)
    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def autocast_dtype(device: torch.device, precision: str, amp: bool) -> torch.dtype | None:
    """The forward pass's autocast dtype on ``device``, or None for float32.

    CUDA: float16 with ``amp``. CPU: bfloat16 for ``precision`` ``bf16``, and for ``auto``
    where the CPU has bfloat16 matrix units (elsewhere bfloat16 is emulated, and slower).
    """
    if device.type == "cuda":
        return torch.float16 if amp else None
    if precision == "bf16" or (precision == "auto" and cpu_has_fast_bf16()):
        return torch.bfloat16
    return None


def precision_name(dtype: torch.dtype | None) -> str:
    return {None: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}[dtype]


@dataclass
class Trainer:
    """The model (DDP-wrapped under torchrun), its optimiser, schedule and scaler, and its autocast dtype."""

    model: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    scaler: torch.amp.GradScaler
    dtype: torch.dtype | None  # autocast dtype; None: float32

    @property
    def module(self) -> nn.Module:
        return distributed.unwrap(self.model)

    @property
    def precision(self) -> str:
        return precision_name(self.dtype)

    def autocast(self) -> torch.autocast:
        device = next(self.module.parameters()).device
        return torch.autocast(device.type, dtype=self.dtype or torch.float32, enabled=self.dtype is not None)


def build_trainer(model: nn.Module, cfg: OptimConfig, steps_per_epoch: int, ctx: Context, *, amp: bool, find_unused: bool = False) -> Trainer:
    """DDP wrapping (under torchrun), AdamW, the warm-up cosine schedule, autocast and the float16 scaler."""
    optimizer = build_optimizer(model, cfg)
    dtype = autocast_dtype(ctx.device, cfg.precision, amp)
    return Trainer(
        model=distributed.wrap(model, ctx, find_unused_parameters=find_unused),
        optimizer=optimizer,
        scheduler=build_scheduler(optimizer, cfg, steps_per_epoch),
        scaler=torch.amp.GradScaler(ctx.device.type, enabled=dtype == torch.float16),
        dtype=dtype,
    )


def progress_bar(iterable: Iterable[T], total: int, desc: str, unit: str, show: bool) -> Iterable[T]:
    """A tqdm bar with ETA on a terminal (rank 0); the bare iterable otherwise."""
    return progress(iterable, total, desc, unit) if show and is_terminal() else iterable


def _float(outputs: Any) -> Any:
    if isinstance(outputs, Tensor):
        return outputs.float()
    if isinstance(outputs, Mapping):
        return {k: _float(v) for k, v in outputs.items()}
    return outputs


def _mean_terms(sums: Tensor, count: Tensor, terms: Sequence[str], prefix: str) -> dict[str, float]:
    totals = distributed.all_reduce_sum(torch.cat([sums, count.reshape(1)]))
    means = (totals[:-1] / totals[-1].clamp_min(1.0)).tolist()
    return {f"{prefix}{t}": m for t, m in zip(terms, means)}


def train_epoch(trainer: Trainer, objective: Objective, loader: BatchLoader, cfg: OptimConfig, show: bool) -> tuple[dict[str, float], float, float]:
    """One pass over ``loader``: per-term means (``train_*``), the last step's lr, and samples/s."""
    trainer.model.train()
    device = loader.data.lidar.device
    sums, count, lr = torch.zeros(len(objective.terms), device=device), torch.zeros((), device=device), cfg.lr
    start = time.perf_counter()
    for batch in progress_bar(loader, len(loader), "  batches", "batch", show):
        with trainer.autocast():
            outputs = trainer.model(batch)
        loss, terms = objective(_float(outputs), batch, trainer.module.logit_scale())
        trainer.optimizer.zero_grad(set_to_none=True)
        trainer.scaler.scale(loss).backward()
        if cfg.grad_clip is not None:
            trainer.scaler.unscale_(trainer.optimizer)
            nn.utils.clip_grad_norm_([p for g in trainer.optimizer.param_groups for p in g["params"]], cfg.grad_clip)
        trainer.scaler.step(trainer.optimizer)
        trainer.scaler.update()
        lr = trainer.optimizer.param_groups[0]["lr"]
        trainer.scheduler.step()
        sums += torch.stack([terms[t] for t in objective.terms]) * len(batch["index"])
        count += len(batch["index"])
    means = _mean_terms(sums, count, objective.terms, "train_")
    samples = distributed.all_reduce_sum(count).item()
    return means, lr, samples / max(time.perf_counter() - start, 1e-9)


@torch.no_grad()
def validate(trainer: Trainer, objective: Objective, loader: BatchLoader) -> dict[str, float]:
    """Per-term means over ``loader`` in eval mode (``val_*``)."""
    model = trainer.module.eval()
    device = loader.data.lidar.device
    sums, count = torch.zeros(len(objective.terms), device=device), torch.zeros((), device=device)
    for batch in loader:
        with trainer.autocast():
            outputs = model(batch)
        _, terms = objective(_float(outputs), batch, model.logit_scale())
        sums += torch.stack([terms[t] for t in objective.terms]) * len(batch["index"])
        count += len(batch["index"])
    return _mean_terms(sums, count, objective.terms, "val_")
