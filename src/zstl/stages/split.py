"""Stage ``split``: the fixed seeded random train/val/test split of the main set.

The main set is read through ``zstl.data.reader.read_table``, so a dataset that does not
match its manifest, or holds a bad sample or a repeated sample id, stops here; the
splits take disjoint rows, so no id lands in two of them. The splits and their manifest
(``meta/info.json``) are built in a temporary sibling of ``--out`` and swapped in.
"""

from __future__ import annotations

from pathlib import Path

from zstl.schema import keys
from zstl.core.atomic import replace_dir, write_json
from zstl.config import ConfigError, load_params
from zstl.data.manifest import write_manifest
from zstl.data.reader import read_table
from zstl.data.splits import split_indices, write_split


def run(params_path: Path, data: Path, out: Path, metrics: Path) -> dict:
    params = load_params(params_path)
    table = read_table(data)
    fractions = (params.split.train, params.split.val, params.split.test)
    parts = split_indices(len(table), fractions, params.seed)
    empty = [name for name, idx in zip(keys.SPLITS, parts) if len(idx) == 0]
    if empty:
        raise ConfigError(
            f"split: {', '.join(empty)} would hold no sample of the {len(table)} in {data}; training needs train and val "
            f"and evaluate needs test: raise split.{empty[0]} or world.num_samples"
        )
    with replace_dir(out) as build:
        manifest = {name: write_split(table, idx, build / name, params.world.shard_size) for name, idx in zip(keys.SPLITS, parts)}
        write_manifest(build, manifest, {"source": data.name})
    sizes = {name: int(len(idx)) for name, idx in zip(keys.SPLITS, parts)}
    write_json(metrics, {"total": len(table), **sizes})
    print("split: " + ", ".join(f"{k} {v}" for k, v in sizes.items()))
    return sizes
