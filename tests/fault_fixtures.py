"""Helpers that damage datasets on purpose: copies of the tiny dataset with one value, shard or
manifest entry changed, written with a manifest that matches (so only the damage is wrong)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from zstl.data.manifest import MANIFEST, dataset_entry
from zstl.data.shards import shard_files, shard_path, write_table


def copy_generated(tiny_dataset: dict[str, Path], dest: Path) -> Path:
    """A copy of the tiny ``generated/`` folder (datasets and ``meta/``) at ``dest``."""
    shutil.copytree(tiny_dataset["generated"], dest)
    return dest


def shard_table(dataset: Path, index: int = 0) -> pa.Table:
    return pq.read_table(shard_files(dataset)[index])


def with_value(table: pa.Table, name: str, row: int, value: Any) -> pa.Table:
    """``table`` with column ``name`` of ``row`` replaced by ``value`` (None: a null)."""
    col = table.column(name).combine_chunks()
    if isinstance(col, pa.FixedSizeListArray) and value is not None:
        values = col.flatten().to_numpy(zero_copy_only=False).copy().reshape(len(table), -1)
        values[row] = np.broadcast_to(np.asarray(value, dtype=np.float32).ravel(), values[row].shape)
        new = pa.FixedSizeListArray.from_arrays(pa.array(values.ravel(), pa.float32()), col.type.list_size)
    else:
        items = col.to_pylist()
        items[row] = None if value is None else (np.asarray(value).ravel().tolist() if isinstance(col, pa.ListArray) else value)
        new = pa.array(items, type=col.type)
    return table.set_column(table.schema.get_field_index(name), name, new)


def rewrite_shard(dataset: Path, index: int, table: pa.Table) -> Path:
    """Replace shard ``index`` of ``dataset`` by ``table`` and update the manifest to match it."""
    path = shard_path(dataset, index)
    entry = write_table(table, path)
    manifest_file = dataset.parent / MANIFEST
    manifest = json.loads(manifest_file.read_text())
    shards = manifest["datasets"][dataset.name]["shards"]
    shards[[s["name"] for s in shards].index(path.name)] = entry
    manifest["datasets"][dataset.name] = dataset_entry(shards)
    manifest_file.write_text(json.dumps(manifest))
    return path


def damage(dataset: Path, name: str, row: int, value: Any, index: int = 0) -> Path:
    """Set one value of one sample and re-register the shard: returns the shard's path."""
    return rewrite_shard(dataset, index, with_value(shard_table(dataset, index), name, row, value))


def flip_bit(path: Path, offset: int | None = None) -> None:
    """Flip one bit in the middle of ``path`` (or at byte ``offset``)."""
    data = bytearray(path.read_bytes())
    offset = len(data) // 2 if offset is None else offset
    data[offset] ^= 0x10
    path.write_bytes(bytes(data))


def manifest(generated: Path) -> dict[str, Any]:
    return json.loads((generated / MANIFEST).read_text())
