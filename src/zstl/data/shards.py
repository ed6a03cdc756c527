"""Parquet shards: the schema, sample rows -> table, and the shard files of a dataset.

A dataset is a directory of ``shard-*.parquet`` files (zstd, with page checksums), one
row per sample, arrays flattened into list columns. ``write_table`` writes one shard
atomically and returns its manifest entry (name, rows, SHA-256).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from zstl.core.atomic import write_bytes as atomic_write_bytes
from zstl.data.errors import DataError
from zstl.schema import keys

SHARD_GLOB = "shard-*.parquet"


def _fixed(n: int) -> pa.DataType:
    return pa.list_(pa.float32(), n)


SCHEMA = pa.schema(
    [pa.field(name, pa.string()) for name in keys.STRING_COLUMNS]
    + [pa.field(name, pa.int32()) for name in keys.INT_COLUMNS]
    + [pa.field(name, pa.list_(pa.float32())) for name in keys.PRIMITIVE_WIDTHS]
    + [pa.field(keys.FREE_CELLS, pa.list_(pa.uint8()))]
    + [pa.field(name, _fixed(int(np.prod(shape)))) for name, shape in keys.FIXED_SHAPES.items()]
)


def rows_to_table(rows: Sequence[dict]) -> pa.Table:
    """Build a table in ``SCHEMA`` from sample rows (column name -> value)."""
    arrays = []
    for f in SCHEMA:
        values = [r[f.name] for r in rows]
        if pa.types.is_fixed_size_list(f.type):
            flat = np.concatenate([np.asarray(v, dtype=np.float32).ravel() for v in values])
            arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), f.type.list_size))
        elif pa.types.is_list(f.type):
            arrays.append(pa.array([np.asarray(v).ravel() for v in values], type=f.type))
        else:
            arrays.append(pa.array(values, type=f.type))
    return pa.Table.from_arrays(arrays, schema=SCHEMA)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_table(table: pa.Table, path: Path) -> dict[str, Any]:
    """Write one shard atomically; return its manifest entry (name, rows, SHA-256)."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", row_group_size=max(len(table), 1), write_page_checksum=True)
    data = sink.getvalue().to_pybytes()
    atomic_write_bytes(Path(path), data)
    return {"name": Path(path).name, "rows": len(table), "sha256": sha256(data)}


def shard_path(directory: Path, index: int) -> Path:
    return Path(directory) / f"shard-{index:05d}.parquet"


def shard_files(path: str | Path) -> list[Path]:
    """The shards of a dataset directory (sorted), or ``[path]`` for a single file."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise DataError(f"dataset not found: {path} (run `dvc repro generate` first)")
    files = sorted(path.glob(SHARD_GLOB))
    if not files:
        raise DataError(f"no {SHARD_GLOB} files in {path}")
    return files
