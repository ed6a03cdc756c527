"""The verified reader: a dataset's shards -> numpy arrays with their decoded shapes.

``load`` returns a dict of numpy arrays. It refuses, with a ``DataError`` naming the
file, a dataset whose shards do not match the manifest (missing, extra, wrong row count
or hash), a truncated or mis-typed shard, and a sample whose content is wrong
(``data.checks``). ``verify`` checks only the shards' hashes against the manifest.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from zstl.data.checks import check_content, check_disjoint_from_siblings, check_unique_ids
from zstl.data.errors import DataError
from zstl.data.manifest import check_sample_count, listed_shards, manifest_path
from zstl.data.shards import SCHEMA, sha256, shard_files
from zstl.schema import keys


def read_table(path: str | Path, columns: Sequence[str] | None = None) -> pa.Table:
    """Read and concatenate a dataset's shards (or one shard), verified against the manifest,
    the schema and the content checks. ``columns``: only these (the sample ids are always read)."""
    path = Path(path)
    files = shard_files(path)
    directory = path if path.is_dir() else path.parent
    listed = listed_shards(directory, files, whole=path.is_dir())
    wanted = list(SCHEMA.names if columns is None else dict.fromkeys([keys.SAMPLE_ID, *columns]))
    tables = [_read_shard(f, wanted, listed[f.name]) for f in files]
    if path.is_dir():
        check_sample_count(directory, sum(len(t) for t in tables))
    table = pa.concat_tables(tables)
    check_unique_ids(table, files, tables)
    check_disjoint_from_siblings(directory, table)
    return table if columns is None or keys.SAMPLE_ID in columns else table.drop_columns([keys.SAMPLE_ID])


def verified_bytes(file: Path, entry: dict[str, Any]) -> bytes:
    """The bytes of shard ``file`` after checking them against its manifest ``entry``'s SHA-256."""
    data = file.read_bytes()
    digest = sha256(data)
    if digest != entry["sha256"]:
        raise DataError(
            f"{file}: SHA-256 {digest[:12]}... differs from the manifest {manifest_path(file.parent)} "
            f"({entry['sha256'][:12]}...): the file changed after it was written"
        )
    return data


def verify(path: str | Path) -> int:
    """Check a dataset directory's shards against its manifest (names and SHA-256, not the
    content); return the bytes hashed."""
    path = Path(path)
    files = shard_files(path)
    listed = listed_shards(path, files, whole=True)
    return sum(len(verified_bytes(f, listed[f.name])) for f in files)


def _read_shard(file: Path, columns: list[str], entry: dict[str, Any]) -> pa.Table:
    """One shard, checked against its manifest ``entry``, the schema and the content checks."""
    data = verified_bytes(file, entry)
    try:
        shard = pq.ParquetFile(pa.BufferReader(data), page_checksum_verification=True)
        _check_schema(file, shard.schema_arrow, columns)
        table = shard.read(columns=columns)
    except (pa.ArrowException, OSError) as exc:
        raise DataError(f"corrupt or truncated shard {file}: {exc}") from None
    if len(table) != entry["rows"]:
        raise DataError(f"{file}: {len(table)} rows, the manifest {manifest_path(file.parent)} says {entry['rows']}")
    check_content(table, file)
    return table


def _check_schema(file: Path, schema: pa.Schema, columns: Sequence[str]) -> None:
    for name in columns:
        expected = SCHEMA.field(name).type
        if name not in schema.names:
            raise DataError(f"shard {file} has no column {name!r} (schema version {keys.SCHEMA_VERSION})")
        if not schema.field(name).type.equals(expected):
            raise DataError(f"shard {file}: column {name!r} is {schema.field(name).type}, expected {expected}")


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
    """Load a dataset (or one of its shards) as a dict of arrays with decoded shapes, after
    ``read_table``'s checks.

    Fixed-shape columns become ``(N, *shape)`` float32 arrays (see ``keys.FIXED_SHAPES``),
    strings and integers 1-D arrays, and scene primitives lists of ``(n_i, width)`` arrays.
    """
    table = read_table(path, columns)
    return {name: _decode(table, name) for name in table.column_names}
