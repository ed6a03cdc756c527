"""The content checks of a read dataset: shapes, nulls, finite values, ranges and unique ids.

Each failure is a ``DataError`` naming the shard and the sample: a variable-length row of
the wrong size, a null, a non-finite float, a value outside its documented range (LiDAR
and actions in [-1, 1], depth in [0, 1], mask 0 or 1), or a sample id that is not unique
within its dataset or across the datasets of its manifest.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from zstl.data.errors import DataError
from zstl.data.manifest import read_manifest
from zstl.data.shards import SHARD_GLOB
from zstl.schema import keys

# documented value ranges of the fixed-shape float columns (inclusive)
RANGES: dict[str, tuple[float, float]] = {
    keys.LIDAR_HISTORY: (-1.0, 1.0),
    keys.LIDAR_FUTURE: (-1.0, 1.0),
    keys.ACTIONS: (-1.0, 1.0),
    keys.DEPTH: (0.0, 1.0),
}
BINARY = (keys.MASK, keys.FREE_CELLS)


def _bad_sample(table: pa.Table, file: Path, row: int, problem: str) -> DataError:
    sample = table.column(keys.SAMPLE_ID)[row].as_py()
    return DataError(f"{file}: sample {sample if sample is not None else f'at row {row}'}: {problem}")


def check_content(table: pa.Table, file: Path) -> None:
    """Every column of ``table`` (one shard) against the schema's shapes and documented ranges."""
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        if col.null_count:
            raise _bad_sample(table, file, _first(col.is_null()), f"{name} is null")
        if isinstance(col, (pa.ListArray, pa.FixedSizeListArray)):
            _check_list(table, file, name, col)


def _first(mask: pa.Array | np.ndarray) -> int:
    return int(np.flatnonzero(np.asarray(mask, dtype=bool))[0])


def _check_list(table: pa.Table, file: Path, name: str, col: pa.Array) -> None:
    lengths = col.value_lengths().to_numpy(zero_copy_only=False) if isinstance(col, pa.ListArray) else None
    if lengths is not None:
        _check_lengths(table, file, name, lengths)
    row_of = _row_of(col, lengths)
    if col.flatten().null_count:
        raise _bad_sample(table, file, row_of(_first(col.flatten().is_null())), f"{name} holds a null value")
    values = col.flatten().to_numpy(zero_copy_only=False)
    bad = _bad_values(name, values)
    if bad is not None:
        index, problem = bad
        raise _bad_sample(table, file, row_of(index), f"{name} {problem} (value {values[index]})")


def _check_lengths(table: pa.Table, file: Path, name: str, lengths: np.ndarray) -> None:
    if name == keys.FREE_CELLS:
        side = np.round(np.sqrt(lengths)).astype(np.int64)
        wrong = (side * side != lengths) | (lengths == 0)
        shape = "an n x n grid"
    else:
        wrong = lengths % keys.PRIMITIVE_WIDTHS[name] != 0
        shape = f"rows of {keys.PRIMITIVE_WIDTHS[name]}"
    if wrong.any():
        row = _first(wrong)
        raise _bad_sample(table, file, row, f"{name} has {lengths[row]} values, which is not {shape}")


def _row_of(col: pa.Array, lengths: np.ndarray | None) -> Callable[[int], int]:
    """Map a flat value index of a list column to its row."""
    if lengths is None:
        return lambda index: index // col.type.list_size
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    return lambda index: int(np.searchsorted(offsets, index, side="right") - 1)


def _bad_values(name: str, values: np.ndarray) -> tuple[int, str] | None:
    """The first value that is not finite or not in ``name``'s documented range, and why."""
    if values.dtype.kind == "f":
        finite = np.isfinite(values)
        if not finite.all():
            return _first(~finite), "is not finite"
    if name in RANGES:
        lo, hi = RANGES[name]
        outside = (values < lo) | (values > hi)
        if outside.any():
            return _first(outside), f"is outside [{lo:g}, {hi:g}]"
    if name in BINARY:
        other = (values != 0) & (values != 1)
        if other.any():
            return _first(other), "is not 0 or 1"
    return None


def check_unique_ids(table: pa.Table, files: Sequence[Path], tables: Sequence[pa.Table]) -> None:
    """No sample id twice in ``table``, the concatenation of ``tables`` (read from ``files``)."""
    ids = table.column(keys.SAMPLE_ID).to_numpy(zero_copy_only=False)
    unique, counts = np.unique(ids, return_counts=True)
    if len(unique) == len(ids):
        return
    duplicate = unique[counts > 1][0]
    rows = np.flatnonzero(ids == duplicate)
    bounds = np.cumsum([len(t) for t in tables])
    where = [str(files[int(np.searchsorted(bounds, r, side="right"))]) for r in rows[:2]]
    raise DataError(f"{where[1]}: sample {duplicate}: the id is also in {where[0]} ({len(ids) - len(unique)} duplicate ids in the dataset)")


def check_disjoint_from_siblings(directory: Path, table: pa.Table) -> None:
    """No sample id of ``directory`` in another dataset of its manifest (e.g. two splits)."""
    ids = set(table.column(keys.SAMPLE_ID).to_pylist())
    for sibling in sorted(read_manifest(directory) or {}):
        other = directory.parent / sibling
        if sibling == directory.name or not other.is_dir():
            continue
        for file in sorted(other.glob(SHARD_GLOB)):
            try:
                shared = ids.intersection(pq.read_table(file, columns=[keys.SAMPLE_ID]).column(0).to_pylist())
            except (pa.ArrowException, OSError) as exc:
                raise DataError(f"corrupt or truncated shard {file}: {exc}") from None
            if shared:
                raise DataError(f"{directory}: sample {min(shared)} is also in {file} ({len(shared)} shared ids): a sample may be in one split only")
