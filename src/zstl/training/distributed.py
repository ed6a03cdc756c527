"""torchrun support: process group, device placement, DDP wrapping, gathers.

Without torchrun (no ``WORLD_SIZE`` > 1 in the environment) everything here is the
single-process identity. Under ``torchrun --nproc_per_node=N`` the process group
is initialised from the environment, with gloo on CPU and nccl on CUDA (one GPU per
local rank). Only rank 0 logs and writes files (``Context.is_main``).

The contrastive loss needs every rank's features: ``gather_with_grad`` concatenates
them along the batch and back-propagates into each rank's own part (the backward
of the gather sums the gradients of all ranks' losses), so under DDP's gradient
averaging the update equals that of the global-batch loss.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
import torch.distributed.nn.functional as dist_fn
from torch import Tensor, nn
from torch.nn.parallel import DistributedDataParallel


@dataclass(frozen=True)
class Context:
    """Where this process runs: its rank among ``world_size`` and its device."""

    rank: int
    world_size: int
    local_rank: int
    local_world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def _env_int(name: str, default: int) -> int:
    return int(os.environ.get(name, default))


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` is CUDA when available, else CPU; CUDA means this local rank's GPU."""
    use_cuda = name == "cuda" or (name == "auto" and torch.cuda.is_available())
    return torch.device("cuda", local_rank) if use_cuda else torch.device("cpu")


def setup(device: str) -> Context:
    """Resolve the device and, under torchrun, join the process group."""
    world_size = _env_int("WORLD_SIZE", 1)
    local_rank = _env_int("LOCAL_RANK", 0)
    resolved = resolve_device(device, local_rank)
    if resolved.type == "cuda":
        torch.cuda.set_device(resolved)
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if resolved.type == "cuda" else "gloo")
    return Context(
        rank=_env_int("RANK", 0),
        world_size=world_size,
        local_rank=local_rank,
        local_world_size=_env_int("LOCAL_WORLD_SIZE", world_size),
        device=resolved,
    )


def teardown() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def is_distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def wrap(model: nn.Module, ctx: Context, *, find_unused_parameters: bool = False) -> nn.Module:
    """``model`` in DistributedDataParallel under torchrun, else unchanged."""
    if not ctx.distributed:
        return model
    device_ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=device_ids, find_unused_parameters=find_unused_parameters)


def unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, DistributedDataParallel) else model


def gather_with_grad(x: Tensor) -> Tensor:
    """Concatenate every rank's (B, ...) ``x`` into (world*B, ...), differentiably."""
    if not is_distributed():
        return x
    return torch.cat(dist_fn.all_gather(x), dim=0)


def gather(x: Tensor) -> Tensor:
    """Concatenate every rank's (B, ...) ``x`` into (world*B, ...), without gradient."""
    if not is_distributed():
        return x
    parts = [torch.empty_like(x) for _ in range(dist.get_world_size())]
    dist.all_gather(parts, x.contiguous())
    return torch.cat(parts, dim=0)


def all_reduce_sum(x: Tensor) -> Tensor:
    """The sum of ``x`` over ranks (a copy; ``x`` itself is unchanged)."""
    x = x.clone()
    if is_distributed():
        dist.all_reduce(x)
    return x


def gather_objects(obj: Any) -> list[Any]:
    """Every rank's ``obj`` (picklable), in rank order."""
    if not is_distributed():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def barrier() -> None:
    if is_distributed():
        dist.barrier()
