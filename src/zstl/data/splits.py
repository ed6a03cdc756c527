"""The fixed seeded random split of a dataset, and the writing of each part as a dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyarrow as pa

from zstl.data.manifest import dataset_entry
from zstl.data.shards import shard_path, write_table


def split_indices(n: int, fractions: Sequence[float], seed: int) -> list[np.ndarray]:
    """Fixed seeded random split of ``range(n)``; sizes are rounded, the last part takes the rest."""
    order = np.random.default_rng(seed).permutation(n)
    sizes = [int(round(f * n)) for f in fractions[:-1]]
    bounds = np.cumsum([0, *sizes])
    parts = [order[a:b] for a, b in zip(bounds[:-1], bounds[1:])] + [order[bounds[-1] :]]
    return [np.sort(p) for p in parts]


def write_split(table: pa.Table, indices: np.ndarray, directory: Path, shard_size: int) -> dict[str, Any]:
    """Write the rows ``indices`` of ``table`` as a sharded dataset in ``directory``; return its manifest entry."""
    part = table.take(pa.array(indices, pa.int64()))
    shards = [
        write_table(part.slice(start, shard_size), shard_path(directory, k))
        for k, start in enumerate(range(0, max(len(part), 1), shard_size))
    ]
    return dataset_entry(shards)
