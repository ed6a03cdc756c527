"""Parquet shards <-> numpy: the schema, atomic shard writing, the reader and the split.

A dataset is a directory of ``shard-*.parquet`` files (zstd), one row per sample,
arrays flattened into fixed-size list columns. ``load`` returns a dict of numpy
arrays with their decoded shapes; it fails with a ``DataError`` naming the file
when a shard is missing, truncated or has the wrong schema.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from zstl import keys
from zstl.errors import UserError
from zstl.sim.geometry import SceneBatch
from zstl.sim.scene import Scene

SHARD_GLOB = "shard-*.parquet"


class DataError(UserError, RuntimeError):
    """A dataset file is missing, corrupt or does not match the schema."""


def _fixed(n: int) -> pa.DataType:
    return pa.list_(pa.float32(), n)


SCHEMA = pa.schema(
    [pa.field(name, pa.string()) for name in keys.STRING_COLUMNS]
    + [pa.field(name, pa.int32()) for name in keys.INT_COLUMNS]
    + [pa.field(name, pa.list_(pa.float32())) for name in keys.PRIMITIVE_WIDTHS]
    + [pa.field(keys.FREE_CELLS, pa.list_(pa.uint8()))]
    + [pa.field(name, _fixed(int(np.prod(shape)))) for name, shape in keys.FIXED_SHAPES.items()]
)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(Path(path), (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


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


def write_table(table: pa.Table, path: Path) -> None:
    """Write one shard atomically: an interrupted write never leaves a complete-looking file."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", row_group_size=max(len(table), 1))
    atomic_write_bytes(Path(path), sink.getvalue().to_pybytes())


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


def read_table(path: str | Path, columns: Sequence[str] | None = None) -> pa.Table:
    """Read and concatenate a dataset's shards, checking every file's schema."""
    tables = [_read_shard(f, columns) for f in shard_files(path)]
    return pa.concat_tables(tables)


def _read_shard(file: Path, columns: Sequence[str] | None) -> pa.Table:
    try:
        schema = pq.read_schema(file)
    except (pa.ArrowException, OSError) as exc:
        raise DataError(f"corrupt or truncated shard {file}: {exc}") from None
    for f in SCHEMA:
        if columns is not None and f.name not in columns:
            continue
        if f.name not in schema.names:
            raise DataError(f"shard {file} has no column {f.name!r} (schema version {keys.SCHEMA_VERSION})")
        if not schema.field(f.name).type.equals(f.type):
            raise DataError(f"shard {file}: column {f.name!r} is {schema.field(f.name).type}, expected {f.type}")
    try:
        return pq.read_table(file, columns=list(columns) if columns is not None else SCHEMA.names)
    except (pa.ArrowException, OSError) as exc:
        raise DataError(f"corrupt or truncated shard {file}: {exc}") from None


def _decode(table: pa.Table, name: str) -> Any:
    col = table.column(name).combine_chunks()
    if name in keys.FIXED_SHAPES:
        return col.flatten().to_numpy(zero_copy_only=False).reshape(len(table), *keys.FIXED_SHAPES[name])
    if name in keys.PRIMITIVE_WIDTHS or name == keys.FREE_CELLS:
        width = keys.PRIMITIVE_WIDTHS.get(name)
        offsets = col.offsets.to_numpy()
        values = col.flatten().to_numpy(zero_copy_only=False)
        rows = [values[a:b] for a, b in zip(offsets[:-1], offsets[1:])]
        if width is None:  # square free-cell grids
            return [r.reshape(int(round(len(r) ** 0.5)), -1).astype(bool) for r in rows]
        return [r.reshape(-1, width).astype(np.float64) for r in rows]
    return col.to_numpy(zero_copy_only=False)


def load(path: str | Path, columns: Sequence[str] | None = None) -> dict[str, Any]:
    """Load a dataset as a dict of arrays with decoded shapes.

    Fixed-shape columns become ``(N, *shape)`` float32 arrays (see ``keys.FIXED_SHAPES``),
    strings and integers 1-D arrays, and scene primitives lists of ``(n_i, width)`` arrays.
    """
    table = read_table(path, columns)
    return {name: _decode(table, name) for name in table.column_names}


def scene_at(data: dict[str, Any], i: int, arena_size: float) -> Scene:
    """Rebuild sample ``i``'s ``Scene`` from loaded columns."""
    return Scene(
        family=str(data[keys.FAMILY][i]),
        segments=data[keys.SEGMENTS][i],
        boxes=data[keys.BOXES][i],
        circles=data[keys.CIRCLES][i],
        wall_boxes=int(data[keys.WALL_BOXES][i]),
        free=data[keys.FREE_CELLS][i],
        arena_size=arena_size,
    )


def scene_batch(data: dict[str, Any], indices: Iterable[int]) -> SceneBatch:
    """Padded ``SceneBatch`` of the given samples."""
    idx = list(indices)
    return SceneBatch.from_arrays(
        [data[keys.SEGMENTS][i] for i in idx], [data[keys.BOXES][i] for i in idx], [data[keys.CIRCLES][i] for i in idx]
    )


def split_indices(n: int, fractions: Sequence[float], seed: int) -> list[np.ndarray]:
    """Fixed seeded random split of ``range(n)``; sizes are rounded, the last part takes the rest."""
    order = np.random.default_rng(seed).permutation(n)
    sizes = [int(round(f * n)) for f in fractions[:-1]]
    bounds = np.cumsum([0, *sizes])
    parts = [order[a:b] for a, b in zip(bounds[:-1], bounds[1:])] + [order[bounds[-1] :]]
    return [np.sort(p) for p in parts]


def write_split(table: pa.Table, indices: np.ndarray, directory: Path, shard_size: int) -> None:
    """Write the rows ``indices`` of ``table`` as a sharded dataset in ``directory``."""
    part = table.take(pa.array(indices, pa.int64()))
    for k, start in enumerate(range(0, max(len(part), 1), shard_size)):
        write_table(part.slice(start, shard_size), shard_path(directory, k))
