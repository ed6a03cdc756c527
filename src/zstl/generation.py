"""Dataset generation: Parquet shards made in parallel worker processes.

Sample ``i`` is a pure function of ``(seed, dataset, i)`` (``sim.samples.make_sample``)
and shard ``k`` always holds samples ``k*shard_size ..``, so the shards are
byte-identical whatever ``data.workers`` is. ``generate`` builds everything in a
temporary sibling of its output directory and swaps it in, so the directory holds
either the previous datasets or the complete new ones, with a manifest that lists
each shard's rows and SHA-256 (``zstl.data``).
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
from zstl.atomic import replace_dir, write_json as atomic_write_json
from zstl.data import MANIFEST, dataset_entry, rows_to_table, shard_path, write_table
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


@dataclass(frozen=True)
class ShardResult:
    """A written shard: its dataset, its manifest entry and its rows' light columns (for the stats)."""

    dataset: str
    entry: dict[str, Any]
    light: list[dict]


def shard_tasks(params: Params, counts: Mapping[str, int], root: Path) -> list[ShardTask]:
    """Every shard of every dataset (in ``root/<dataset>``), in dataset and index order."""
    size = params.data.shard_size
    return [ShardTask(name, n, root / name, k) for name, n in counts.items() for k in range(-(-n // size))]


def _make_shard(params: Params, task: ShardTask) -> ShardResult:
    """Make and write one shard."""
    first = task.shard * params.data.shard_size
    indices = range(first, min(first + params.data.shard_size, task.count))
    rows = [make_sample(params.data, params.lidar, params.seed, task.dataset, i) for i in indices]
    entry = write_table(rows_to_table(rows), shard_path(task.out_dir, task.shard))
    return ShardResult(task.dataset, entry, [{c: r[c] for c in LIGHT_COLUMNS} for r in rows])


def iter_shards(params: Params, tasks: Sequence[ShardTask], workers: int) -> Iterator[ShardResult]:
    """Write ``tasks`` with ``workers`` processes, yielding the results in task order.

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


@dataclass
class Written:
    """What ``write_datasets`` wrote: each dataset's manifest entry and light rows."""

    manifest: dict[str, dict[str, Any]]
    light: dict[str, list[dict]]


def write_datasets(params: Params, counts: Mapping[str, int], root: Path, workers: int) -> Written:
    """Generate the datasets ``counts`` into ``root/<dataset>`` (no manifest)."""
    shards: dict[str, list[dict]] = {name: [] for name in counts}
    light: dict[str, list[dict]] = {name: [] for name in counts}
    results = iter_shards(params, shard_tasks(params, counts, root), workers)
    for result in progress(results, sum(counts.values()), "generate", "samples", size=lambda r: len(r.light)):
        shards[result.dataset].append(result.entry)
        light[result.dataset].extend(result.light)
    return Written({name: dataset_entry(entries) for name, entries in shards.items()}, light)


def write_dataset(params: Params, dataset: str, count: int, root: Path, workers: int) -> list[dict]:
    """Generate one dataset into ``root/<dataset>``, with its manifest ``root/meta/info.json``;
    return its light rows."""
    written = write_datasets(params, {dataset: count}, root, workers)
    atomic_write_json(root / MANIFEST, {"schema_version": keys.SCHEMA_VERSION, "datasets": written.manifest})
    return written.light[dataset]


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
    """Build the main set and the zero-shot sets, ``meta/info.json`` (the manifest) and
    ``meta/stats.json`` in a temporary sibling of ``out``, then swap it in for ``out``.
    Returns the throughput figures."""
    start = time.perf_counter()
    sizes = dataset_sizes(params)
    counts = {name: n for name, n in sizes.items() if n}
    with replace_dir(out) as build:
        written = write_datasets(params, counts, build, params.data.workers)
        stats = {name: dataset_stats(rows) for name, rows in written.light.items()}
        atomic_write_json(build / "meta" / "stats.json", stats)
        atomic_write_json(build / MANIFEST, {**generation_info(params, sizes), "datasets": written.manifest})
    seconds = time.perf_counter() - start
    total = sum(sizes.values())
    return {
        "samples": total,
        "workers": params.data.workers,
        "seconds": round(seconds, 2),
        "samples_per_second": round(total / max(seconds, 1e-9), 2),
        "diversity_ratio": round(stats[keys.MAIN]["diversity_ratio"], 4) if keys.MAIN in stats else None,
    }
