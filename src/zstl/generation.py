"""Dataset generation: Parquet shards made in parallel worker processes.

Sample ``i`` is a pure function of ``(seed, dataset, i)`` (``sim.samples.make_sample``)
and shard ``k`` always holds samples ``k*shard_size ..``, so the shards are
byte-identical whatever ``data.workers`` is.
"""

from __future__ import annotations

import functools
import json
import multiprocessing as mp
import time
from collections import Counter
from pathlib import Path
from typing import Any, Iterator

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


def _make_shard(params: Params, dataset: str, count: int, out_dir: Path, shard: int) -> list[dict]:
    """Make and write shard ``shard`` of ``dataset``; return its rows' light columns for the stats."""
    first = shard * params.data.shard_size
    indices = range(first, min(first + params.data.shard_size, count))
    rows = [make_sample(params.data, params.lidar, params.seed, dataset, i) for i in indices]
    write_table(rows_to_table(rows), shard_path(out_dir, shard))
    return [{c: r[c] for c in LIGHT_COLUMNS} for r in rows]


def iter_shards(params: Params, dataset: str, count: int, out_dir: Path, workers: int) -> Iterator[list[dict]]:
    """Write the shards of ``dataset`` with ``workers`` processes, yielding each shard's light rows in order.

    Each worker writes whole shards, so no sample crosses a process boundary.
    """
    make = functools.partial(_make_shard, params, dataset, count, out_dir)
    shards = range(-(-count // params.data.shard_size))
    if workers <= 1:
        _init_worker()
        yield from map(make, shards)
        return
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ctx.Pool(min(workers, len(shards)), initializer=_init_worker) as pool:
        yield from pool.imap(make, shards)


def write_dataset(params: Params, dataset: str, count: int, out_dir: Path, workers: int) -> list[dict]:
    """Generate ``dataset`` into ``out_dir`` shards; return the light columns of every row for stats."""
    light: list[dict] = []
    for rows in progress(iter_shards(params, dataset, count, out_dir, workers), count, f"generate {dataset}", "samples", size=len):
        light.extend(rows)
    return light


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
    stats = {}
    for name in DATASETS:
        if sizes[name]:
            stats[name] = dataset_stats(write_dataset(params, name, sizes[name], out / name, params.data.workers))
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


def read_info(out: Path) -> dict[str, Any]:
    return json.loads((Path(out) / "meta" / "info.json").read_text())
