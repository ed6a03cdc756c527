"""Dataset generation: Parquet shards made in parallel worker processes.

Sample ``i`` is a pure function of ``(seed, dataset, i)`` (``sim.samples.make_sample``)
and shard ``k`` always holds samples ``k*shard_size ..``, so the shards are
byte-identical whatever ``world.workers`` is. ``generate`` builds everything in a
temporary sibling of its output directory and swaps it in, so the directory holds
either the previous datasets or the complete new ones, with a manifest that lists
each shard's rows and SHA-256 (``zstl.data.manifest``).
"""

from __future__ import annotations

import functools
import multiprocessing as mp
import shutil
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
import torch

from zstl.schema import keys
from zstl.config import Params, to_dict
from zstl.core.atomic import replace_dir, write_json as atomic_write_json
from zstl.data.manifest import dataset_entry, write_manifest
from zstl.data.shards import rows_to_table, shard_path, write_table
from zstl.core.errors import UserError
from zstl.core.progress import progress
from zstl.sim.instructions import CATEGORIES
from zstl.sim.samples import make_sample

DATASETS = (keys.MAIN, keys.ZS_INSTRUCTIONS, keys.ZS_LAYOUTS, keys.ZS_VALUES, keys.ZS_VAL)


def dataset_sizes(params: Params) -> dict[str, int]:
    d = params.world
    return {
        keys.MAIN: d.num_samples,
        keys.ZS_INSTRUCTIONS: d.zs_instructions_samples,
        keys.ZS_LAYOUTS: d.zs_layouts_samples,
        keys.ZS_VALUES: d.zs_values_samples,
        keys.ZS_VAL: d.zs_val_samples,
    }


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


class DatasetStats:
    """The counts behind ``meta/stats.json``, updated shard by shard so that memory does not
    grow with the number of samples (only with the number of distinct instructions)."""

    def __init__(self) -> None:
        self.samples, self.valid_steps = 0, 0.0
        self.categories: Counter[str] = Counter()
        self.families: Counter[str] = Counter()
        self.lengths: Counter[int] = Counter()
        self.instructions: set[str] = set()
        self.templates: set[Any] = set()

    def update(self, rows: Sequence[dict]) -> None:
        for r in rows:
            self.samples += 1
            self.categories[r[keys.CATEGORY]] += 1
            self.families[r[keys.FAMILY]] += 1
            self.lengths[len(r[keys.INSTRUCTION].split())] += 1
            self.instructions.add(r[keys.INSTRUCTION])
            self.templates.add(r[keys.TEMPLATE_ID])
            self.valid_steps += float(np.asarray(r[keys.MASK]).sum())

    def result(self) -> dict[str, Any]:
        """Per-category and per-family counts, diversity ratio and instruction-length histogram."""
        unique = len(self.instructions)
        return {
            "samples": self.samples,
            "per_category": {c: self.categories[c] for c in CATEGORIES},
            "per_family": dict(sorted(self.families.items())),
            "unique_instructions": unique,
            "diversity_ratio": unique / max(self.samples, 1),
            "unique_templates": len(self.templates),
            "instruction_length_histogram": {str(n): self.lengths[n] for n in sorted(self.lengths)},
            "mean_valid_steps": self.valid_steps / self.samples if self.samples else 0.0,
        }


def shard_tasks(params: Params, counts: Mapping[str, int], root: Path) -> list[ShardTask]:
    """Every shard of every dataset (in ``root/<dataset>``), in dataset and index order."""
    size = params.world.shard_size
    return [ShardTask(name, n, root / name, k) for name, n in counts.items() for k in range(-(-n // size))]


def _make_shard(params: Params, task: ShardTask) -> ShardResult:
    """Make and write one shard."""
    first = task.shard * params.world.shard_size
    indices = range(first, min(first + params.world.shard_size, task.count))
    with torch.inference_mode():  # the samples are arrays: no tensor of theirs needs autograd's bookkeeping
        rows = [make_sample(params.world, params.lidar, params.seed, task.dataset, i) for i in indices]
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
    """What ``write_datasets`` wrote: each dataset's manifest entry and stats."""

    manifest: dict[str, dict[str, Any]]
    stats: dict[str, dict[str, Any]]


def write_datasets(params: Params, counts: Mapping[str, int], root: Path, workers: int) -> Written:
    """Generate the datasets ``counts`` into ``root/<dataset>`` (no manifest), shard by shard."""
    shards: dict[str, list[dict]] = {name: [] for name in counts}
    stats = {name: DatasetStats() for name in counts}
    results = iter_shards(params, shard_tasks(params, counts, root), workers)
    for result in progress(results, sum(counts.values()), "generate", "samples", size=lambda r: len(r.light)):
        shards[result.dataset].append(result.entry)
        stats[result.dataset].update(result.light)
    return Written({name: dataset_entry(entries) for name, entries in shards.items()}, {n: st.result() for n, st in stats.items()})


def write_dataset(params: Params, dataset: str, count: int, root: Path, workers: int) -> dict[str, Any]:
    """Generate one dataset into ``root/<dataset>``, with its manifest ``root/meta/info.json``;
    return its stats."""
    written = write_datasets(params, {dataset: count}, root, workers)
    write_manifest(root, written.manifest)
    return written.stats[dataset]


# Measured on the committed params (1,540 samples in 143 MB), with a margin: the estimates
# that ``check_resources`` compares with the free disk and memory before any work starts.
DISK_BYTES_PER_SAMPLE = 100_000
MEMORY_BYTES_PER_SAMPLE = 1_000_000  # a shard's rows, their table and its Parquet bytes, per worker


def available_memory() -> int | None:
    """``MemAvailable`` of ``/proc/meminfo`` in bytes; None where there is none."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_resources(params: Params, total: int, out: Path) -> None:
    """Refuse, before any work, a generation whose estimated disk or memory cannot fit."""
    parent = next(p for p in (Path(out).absolute(), *Path(out).absolute().parents) if p.exists())
    need, free = total * DISK_BYTES_PER_SAMPLE, shutil.disk_usage(parent).free
    if need > free:
        raise UserError(
            f"generate: {total} samples need about {need / 1e9:.1f} GB of disk, and {parent} has {free / 1e9:.1f} GB free; "
            "lower world.num_samples or free some space"
        )
    memory, shard = available_memory(), min(params.world.shard_size, total)
    need = min(params.world.workers, -(-total // max(shard, 1))) * shard * MEMORY_BYTES_PER_SAMPLE
    if memory is not None and need > memory:
        raise UserError(
            f"generate: {params.world.workers} workers building shards of {shard} samples need about {need / 1e9:.1f} GB of memory, "
            f"and {memory / 1e9:.1f} GB is available; lower world.shard_size or world.workers"
        )


def generation_info(params: Params, sizes: dict[str, int]) -> dict[str, Any]:
    """Deterministic description of the data, for the manifest ``info.json`` (part of the DVC output)."""
    return {
        "counts": sizes,
        "shapes": {k: list(v) for k, v in keys.FIXED_SHAPES.items()},
        "primitive_widths": keys.PRIMITIVE_WIDTHS,
        "normalisation": {
            "lidar": f"range_m = (value + 1) * {params.lidar.max_range} / 2",
            "lidar_max_range_m": params.lidar.max_range,
            "depth": f"depth_m = value * {params.world.camera.max_depth}",
            "depth_max_m": params.world.camera.max_depth,
            "actions": f"v_mps = v * {params.world.v_max}, omega_radps = omega * {params.world.w_max}",
        },
        "params": {
            "seed": params.seed,
            "world": to_dict(params.world),
            "lidar": {"num_rays": params.lidar.num_rays, "max_range": params.lidar.max_range},
        },
    }


def generate(params: Params, out: Path) -> tuple[dict[str, Any], dict[str, float]]:
    """Build the main set and the zero-shot sets, ``meta/info.json`` (the manifest) and
    ``meta/stats.json`` in a temporary sibling of ``out``, then swap it in for ``out``.
    Returns the figures (the same for the same params) and the timings (seconds, samples/s)."""
    start = time.perf_counter()
    sizes = dataset_sizes(params)
    counts = {name: n for name, n in sizes.items() if n}
    check_resources(params, sum(sizes.values()), out)
    with replace_dir(out) as build:
        written = write_datasets(params, counts, build, params.world.workers)
        atomic_write_json(build / "meta" / "stats.json", written.stats)
        write_manifest(build, written.manifest, generation_info(params, sizes))
    seconds = time.perf_counter() - start
    total = sum(sizes.values())
    stats = written.stats
    figures = {
        "samples": total,
        "workers": params.world.workers,
        "diversity_ratio": round(stats[keys.MAIN]["diversity_ratio"], 4) if keys.MAIN in stats else None,
    }
    timings = {"seconds": round(seconds, 2), "samples_per_second": round(total / max(seconds, 1e-9), 2)}
    return figures, timings
