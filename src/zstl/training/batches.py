"""In-memory split datasets and their batches, for training and evaluation.

A split directory is read and decoded once into tensors (``load_split``); batches
are then gathered by index from those tensors (``BatchLoader``), so no epoch decodes
Parquet again and no DataLoader worker copies the arrays. The index order comes
from torch's ``DistributedSampler``: seeded by ``seed + epoch`` and, under
torchrun, split into one disjoint, equally long share per rank.

A batch is a dict:

* ``depth`` (B, 1, 224, 224) float32, or ``depth_features`` (B, 512, 7, 7) when the
  split carries cached ResNet-18 maps (``with_depth_features``);
* ``lidar`` (B, 51, 360): the column named by ``lidar.context``;
* ``instruction`` list[str]; ``actions`` (B, 50, 3); ``mask`` (B, 50); ``start`` (B, 3);
  ``expert_poses`` (B, 51, 3): the expert's rollout from ``start``;
* ``scene`` ``SceneBatch`` of the B scenes; ``category_id`` (B,) long;
* ``group`` (B,) long: one id per (category, task params JSON), the InfoNCE positives;
* ``index`` (B,) long: row indices into the split.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DistributedSampler

from zstl.schema import keys
from zstl.data.reader import load
from zstl.sim.stored import scene_batch
from zstl.sim.geometry import SceneBatch

Batch = dict[str, Any]

_COLUMNS = (
    keys.SAMPLE_ID,
    keys.INSTRUCTION,
    keys.CATEGORY,
    keys.CATEGORY_ID,
    keys.TASK_PARAMS,
    keys.DEPTH,
    keys.ACTIONS,
    keys.MASK,
    keys.START,
    keys.EXPERT_POSES,
    *keys.PRIMITIVE_WIDTHS,
)


@dataclass(frozen=True)
class SplitData:
    """One split, decoded, as tensors indexed by row (N rows)."""

    sample_id: list[str]
    instruction: list[str]
    depth: Tensor | None  # (N, 1, 224, 224); None once replaced by depth_features
    lidar: Tensor  # (N, 51, 360)
    actions: Tensor  # (N, 50, 3)
    mask: Tensor  # (N, 50)
    start: Tensor  # (N, 3)
    expert_poses: Tensor  # (N, 51, 3)
    category_id: Tensor  # (N,) long
    group: Tensor  # (N,) long
    scene: SceneBatch  # N scenes, padded to the split's largest
    depth_features: Tensor | None = None  # (N, 512, 7, 7)

    def __len__(self) -> int:
        return len(self.sample_id)

    def batch(self, index: Tensor) -> Batch:
        """The batch of rows ``index`` (a 1-D long tensor on the split's device)."""
        out: Batch = {
            "lidar": self.lidar[index],
            "instruction": [self.instruction[i] for i in index.tolist()],
            "actions": self.actions[index],
            "mask": self.mask[index],
            "start": self.start[index],
            "expert_poses": self.expert_poses[index],
            "scene": self.scene.index(index),
            "category_id": self.category_id[index],
            "group": self.group[index],
            "index": index,
        }
        if self.depth_features is not None:
            out["depth_features"] = self.depth_features[index]
        else:
            out["depth"] = self.depth[index]
        return out

    def to(self, device: torch.device | str) -> "SplitData":
        """The split with every tensor on ``device`` (on a GPU, batching is then free)."""
        moved = {
            f.name: getattr(self, f.name).to(device)
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), (Tensor, SceneBatch))
        }
        return dataclasses.replace(self, **moved)


def group_ids(categories: Sequence[str], task_params: Sequence[str]) -> np.ndarray:
    """(N,) int64 ids, equal exactly when category and task-params JSON are equal."""
    pairs = np.array([f"{c}\n{p}" for c, p in zip(categories, task_params)])
    return np.unique(pairs, return_inverse=True)[1].astype(np.int64).reshape(-1)


def _tensor(array: np.ndarray, dtype: torch.dtype = torch.float32) -> Tensor:
    # Arrow hands out read-only buffers; copy once here, never per batch.
    return torch.from_numpy(np.require(array, requirements=["C", "W"])).to(dtype)


def load_split(path: str | Path, lidar_context: str) -> SplitData:
    """Read and decode a split directory once; ``lidar_context`` is ``history`` or ``future``."""
    lidar_column = keys.LIDAR_COLUMN[lidar_context]
    data = load(path, columns=[*_COLUMNS, lidar_column])
    n = len(data[keys.SAMPLE_ID])
    return SplitData(
        sample_id=[str(s) for s in data[keys.SAMPLE_ID]],
        instruction=[str(s) for s in data[keys.INSTRUCTION]],
        depth=_tensor(data[keys.DEPTH]).unsqueeze(1),
        lidar=_tensor(data[lidar_column]),
        actions=_tensor(data[keys.ACTIONS]),
        mask=_tensor(data[keys.MASK]),
        start=_tensor(data[keys.START]),
        expert_poses=_tensor(data[keys.EXPERT_POSES]),
        category_id=_tensor(data[keys.CATEGORY_ID], torch.long),
        group=torch.from_numpy(group_ids(data[keys.CATEGORY], data[keys.TASK_PARAMS])),
        scene=scene_batch(data, range(n)),
    )


@torch.no_grad()
def with_depth_features(data: SplitData, feature_map: Callable[[Tensor], Tensor], batch_size: int) -> SplitData:
    """The split with its depth images replaced by cached ``feature_map`` outputs.

    ``feature_map`` is a frozen backbone in eval mode ((B, 1, H, W) -> (B, C, h, w)),
    so its outputs are exact stand-ins for recomputing them every epoch.
    """
    maps = [feature_map(chunk) for chunk in data.depth.split(batch_size)]
    return dataclasses.replace(data, depth=None, depth_features=torch.cat(maps))


def unique_instructions(*splits: SplitData) -> list[str]:
    """The distinct instructions of the splits, sorted (a fixed order for caching)."""
    return sorted({s for split in splits for s in split.instruction})


class BatchLoader:
    """Iterable of batch dicts over a ``SplitData``, by index into its tensors.

    Args:
        data: the split (batches live on its device; see ``SplitData.to``).
        batch_size: rows per batch on this rank; the last batch may be smaller.
        shuffle: a fresh permutation each epoch, seeded by ``seed + epoch``.
        rank / world_size: this process's share (torchrun); every rank gets the same
            number of rows, padded by repetition as in ``DistributedSampler``.

        views / view_prob: (N0,) long, the row of an alternative view of each of the first
            N0 rows, -1 where there is none (``training.mid_task``). The order then runs over
            those N0 rows, and each row that has a view is replaced by it with probability
            ``view_prob``, drawn per row and epoch from ``seed + epoch`` (the same on every rank).

    With ``shuffle``, call ``set_epoch(epoch)`` before each epoch, as with a
    ``DistributedSampler``. Without it (evaluation), batches follow the row order.
    """

    def __init__(
        self,
        data: SplitData,
        batch_size: int,
        *,
        shuffle: bool,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        views: Tensor | None = None,
        view_prob: float = 0.0,
    ) -> None:
        self.data = data
        self.batch_size = batch_size
        self.views, self.view_prob, self.seed, self.epoch = views, view_prob, seed, 0
        rows = range(len(data) if views is None else len(views))
        self.sampler = DistributedSampler(rows, num_replicas=world_size, rank=rank, shuffle=shuffle, seed=seed)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch
        self.sampler.set_epoch(epoch)

    def _with_views(self, order: Tensor) -> Tensor:
        """``order`` (n,) of base rows with each row that has a view replaced by it with ``view_prob``."""
        if self.views is None or self.view_prob <= 0.0:
            return order
        draw = torch.rand(len(self.views), generator=torch.Generator().manual_seed(self.seed + self.epoch))  # (N0,)
        swap = (draw < self.view_prob) & (self.views >= 0)
        return torch.where(swap[order], self.views[order], order)

    def __len__(self) -> int:
        return math.ceil(len(self.sampler) / self.batch_size)

    def __iter__(self) -> Iterator[Batch]:
        order = self._with_views(torch.tensor(list(self.sampler), dtype=torch.long)).to(self.data.lidar.device)
        for index in order.split(self.batch_size):
            yield self.data.batch(index)
