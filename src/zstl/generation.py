"""Dataset generation: Parquet shards made in parallel worker processes.

Sample ``i`` is a pure function of ``(seed, dataset, i)`` (``sim.samples.make_sample``)
and shard ``k`` always holds samples ``k*shard_size ..``, so the shards are
byte-identical whatever ``data.workers`` is.
"""

from __future__ import annotations

import functools
import multiprocessing as mp
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
import torch

from zstl import keys
from zstl.config import Params, to_dict
from zstl.data import atomic_write_json, rows_to_table, shard_path, write_table
from zstl.progress import progress
from zstl.sim.instructions import CATEGORIES
from zstl.sim.samples import make_sample

DATASETS = (keys.MAIN, keys.ZS_INSTRUCTIONS, keys.ZS_LAYOUTS)


def dataset_sizes(params: Params) -> dict[str, int]:
    d = params.data
    return {keys.MAIN: d.num_samples, keys.ZS_INSTRUCTIONS: d.zs_instructions_samples, keys.ZS_LAYOUTS: d.zs_layouts_samples}


def _init_worker() -> None:
    torch.set_num_threads(1)


LIGHT_COLUMNS = (keys.CATEGORY, keys.INSTRUCTION, keys.TEMPLATE_ID, keys.FAMILY, keys.MASK)


@dataclass(frozen=True)
class ShardTask:
    """Shard ``shard`` of a dataset of ``count`` samples, written into ``out_dir``."""

    dataset: str
    count: int
    out_dir: Path
    shard: int


def shard_tasks(params: Params, counts: Mapping[str, int], out_dirs: Mapping[str, Path]) -> list[ShardTask]:
    """Every shard of every dataset, largest datasets' shards first in index order."""
    size = params.data.shard_size
    return [ShardTask(name, n, out_dirs[name], k) for name, n in counts.items() for k in range(-(-n // size))]


def _make_shard(params: Params, task: ShardTask) -> tuple[str, list[dict]]:
    """Make and write one shard; return its dataset and its rows' light columns for the stats."""
    first = task.shard * params.data.shard_size
    indices = range(first, min(first + params.data.shard_size, task.count))
    rows = [make_sample(params.data, params.lidar, params.seed, task.dataset, i) for i in indices]
    write_table(rows_to_table(rows), shard_path(task.out_dir, task.shard))
    return task.dataset, [{c: r[c] for c in LIGHT_COLUMNS} for r in rows]


def iter_shards(params: Params, tasks: Sequence[ShardTask], workers: int) -> Iterator[tuple[str, list[dict]]]:
    """Write ``tasks`` with ``workers`` processes, yielding each shard's light rows in task order.

    One pool serves all datasets and each worker writes whole shards, so the cores
    stay busy and no sample crosses a process boundary.
    """
    make = functools.partial(_make_shard, params)
    if workers <= 1 or len(tasks) <= 1:
        _init_worker()
        yield from map(make, tasks)
        return
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ctx.Pool(min(workers, len(tasks)), initializer=_init_worker) as pool:
        yield from pool.imap(make, tasks)


def write_datasets(params: Params, counts: Mapping[str, int], out_dirs: Mapping[str, Path], workers: int) -> dict[str, list[dict]]:
    """Generate the datasets ``counts`` into their ``out_dirs``; return each one's light rows for the stats."""
    light: dict[str, list[dict]] = {name: [] for name in counts}
    shards = iter_shards(params, shard_tasks(params, counts, out_dirs), workers)
    for name, rows in progress(shards, sum(counts.values()), "generate", "samples", size=lambda item: len(item[1])):
        light[name].extend(rows)
    return light


def write_dataset(params: Params, dataset: str, count: int, out_dir: Path, workers: int) -> list[dict]:
    """Generate one dataset into ``out_dir`` shards; return its light rows."""
    return write_datasets(params, {dataset: count}, {dataset: out_dir}, workers)[dataset]


def dataset_stats(rows: list[dict]) -> dict[str, Any]:
    """Per-category and per-family counts, diversity ratio and instruction-length histogram."""
    instructions = [r[keys.INSTRUCTION] for r in rows]
    lengths = Counter(len(s.split()) for s in instructions)
    unique = len(set(instructions))
    return {
        "samples": len(rows),
        "per_category": {c: sum(r[keys.CATEGORY] == c for r in rows) for c in CATEGORIES},
        "per_family": dict(sorted(Counter(r[keys.FAMILY] for r in rows).items())),
        "unique_instructions": unique,
        "diversity_ratio": unique / max(len(rows), 1),
        "unique_templates": len({r[keys.TEMPLATE_ID] for r in rows}),
        "instruction_length_histogram": {str(n): lengths[n] for n in sorted(lengths)},
        "mean_valid_steps": float(np.mean([r[keys.MASK].sum() for r in rows])) if rows else 0.0,
    }


def generation_info(params: Params, sizes: dict[str, int]) -> dict[str, Any]:
    """Deterministic description of the data: ``info.json`` is part of the DVC output."""
    return {
        "schema_version": keys.SCHEMA_VERSION,
        "counts": sizes,
        "shapes": {k: list(v) for k, v in keys.FIXED_SHAPES.items()},
        "primitive_widths": keys.PRIMITIVE_WIDTHS,
        "normalisation": {
            "lidar": f"range_m = (value + 1) * {params.lidar.max_range} / 2",
            "lidar_max_range_m": params.lidar.max_range,
            "depth": f"depth_m = value * {params.data.camera.max_depth}",
            "depth_max_m": params.data.camera.max_depth,
            "actions": f"v_mps = v * {params.data.v_max}, omega_radps = omega * {params.data.w_max}",
        },
        "params": {
            "seed": params.seed,
            "data": to_dict(params.data),
            "lidar": {"num_rays": params.lidar.num_rays, "max_range": params.lidar.max_range},
        },
    }


def generate(params: Params, out: Path) -> dict[str, Any]:
    """Write the main set and the zero-shot sets under ``out``, then ``meta/info.json`` and
    ``meta/stats.json``. Returns the throughput figures."""
    start = time.perf_counter()
    sizes = dataset_sizes(params)
    counts = {name: n for name, n in sizes.items() if n}
    light = write_datasets(params, counts, {name: out / name for name in counts}, params.data.workers)
    stats = {name: dataset_stats(rows) for name, rows in light.items()}
    seconds = time.perf_counter() - start
    atomic_write_json(out / "meta" / "stats.json", stats)
    atomic_write_json(out / "meta" / "info.json", generation_info(params, sizes))
    total = sum(sizes.values())
    return {
        "samples": total,
        "workers": params.data.workers,
        "seconds": round(seconds, 2),
        "samples_per_second": round(total / max(seconds, 1e-9), 2),
        "diversity_ratio": round(stats[keys.MAIN]["diversity_ratio"], 4) if keys.MAIN in stats else None,
    }
