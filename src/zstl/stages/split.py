"""Stage ``split``: the fixed seeded random train/val/test split of the main set."""

from __future__ import annotations

from pathlib import Path

from zstl import keys
from zstl.config import load_params
from zstl.data import atomic_write_json, read_table, split_indices, write_split


def run(params_path: Path, data: Path, out: Path, metrics: Path) -> dict:
    params = load_params(params_path)
    table = read_table(data)
    fractions = (params.split.train, params.split.val, params.split.test)
    parts = split_indices(len(table), fractions, params.seed)
    for name, idx in zip(keys.SPLITS, parts):
        write_split(table, idx, out / name, params.data.shard_size)
    sizes = {name: int(len(idx)) for name, idx in zip(keys.SPLITS, parts)}
    atomic_write_json(metrics, {"total": len(table), **sizes})
    print("split: " + ", ".join(f"{k} {v}" for k, v in sizes.items()))
    return sizes
