"""Parquet shards <-> numpy: the schema, the manifest, the verified reader and the split.

A dataset is a directory of ``shard-*.parquet`` files (zstd, with page checksums),
one row per sample, arrays flattened into list columns. The datasets a stage writes
are listed in its manifest, ``meta/info.json`` beside them: each dataset's sample
count and each shard's name, row count and SHA-256.

``load`` returns a dict of numpy arrays with their decoded shapes. It refuses, with a
``DataError`` naming the file, a dataset whose shards do not match the manifest
(missing, extra, wrong row count or hash), a truncated or mis-typed shard, and a
sample whose content is wrong (naming its id): a variable-length row of the wrong
size, a null, a non-finite float, a value outside its documented range (LiDAR and
actions in [-1, 1], depth in [0, 1], mask 0 or 1), or a sample id that is not unique
within its dataset or across the datasets of its manifest.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from zstl.schema import keys
from zstl.core.atomic import write_bytes as atomic_write_bytes
from zstl.core.atomic import write_json as atomic_write_json  # noqa: F401
from zstl.core.errors import UserError
from zstl.core.inputs import read_text
from zstl.sim.geometry import SceneBatch
from zstl.sim.scene import Scene

SHARD_GLOB = "shard-*.parquet"
MANIFEST = Path("meta") / "info.json"
MAX_MANIFEST_BYTES = 64 << 20  # a manifest lists ~150 bytes per shard

# documented value ranges of the fixed-shape float columns (inclusive)
RANGES: dict[str, tuple[float, float]] = {
    keys.LIDAR_HISTORY: (-1.0, 1.0),
    keys.LIDAR_FUTURE: (-1.0, 1.0),
    keys.ACTIONS: (-1.0, 1.0),
    keys.DEPTH: (0.0, 1.0),
}
BINARY = (keys.MASK, keys.FREE_CELLS)


class DataError(UserError, RuntimeError):
    """A dataset file is missing, corrupt or does not match the schema or the manifest."""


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


# ---------------------------------------------------------------- writing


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


def dataset_entry(shards: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A dataset's manifest entry from its shards' entries (in shard order)."""
    return {"samples": sum(s["rows"] for s in shards), "shards": list(shards)}


def manifest_path(directory: Path) -> Path:
    """The manifest that lists the dataset ``directory``: ``meta/info.json`` beside it."""
    return Path(directory).parent / MANIFEST


def write_split(table: pa.Table, indices: np.ndarray, directory: Path, shard_size: int) -> dict[str, Any]:
    """Write the rows ``indices`` of ``table`` as a sharded dataset in ``directory``; return its manifest entry."""
    part = table.take(pa.array(indices, pa.int64()))
    shards = [
        write_table(part.slice(start, shard_size), shard_path(directory, k))
        for k, start in enumerate(range(0, max(len(part), 1), shard_size))
    ]
    return dataset_entry(shards)


# ---------------------------------------------------------------- the manifest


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


def read_manifest(directory: Path) -> dict[str, Any] | None:
    """The ``datasets`` section of the manifest beside ``directory``, or None when there is no manifest."""
    path = manifest_path(directory)
    if not path.is_file():
        return None
    try:
        datasets = json.loads(read_text(path, "manifest", MAX_MANIFEST_BYTES))["datasets"]
        if not isinstance(datasets, dict):
            raise TypeError("'datasets' is not a mapping")
    except (ValueError, KeyError, TypeError) as exc:
        raise DataError(f"manifest {path} is not valid ({exc.__class__.__name__}: {exc}); rerun the stage that wrote it") from None
    return datasets


def listed_shards(directory: Path, files: Sequence[Path], whole: bool) -> dict[str, dict[str, Any]]:
    """The manifest entries of ``files``, by name, after checking that the manifest lists exactly
    them (``whole``: they are all of the directory's shards, so none may be missing)."""
    manifest, datasets = manifest_path(directory), read_manifest(directory)
    if datasets is None:
        raise DataError(
            f"{directory}: no manifest {manifest} lists its shards ({', '.join(f.name for f in files)}): "
            "the dataset is incomplete; rerun the stage that writes it"
        )
    if directory.name not in datasets:
        raise DataError(f"{directory}: not listed in the manifest {manifest}; rerun the stage that writes it")
    try:
        listed = {s["name"]: {"rows": int(s["rows"]), "sha256": str(s["sha256"])} for s in datasets[directory.name]["shards"]}
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"manifest {manifest}: the entry of {directory.name} is not valid ({exc.__class__.__name__}: {exc})") from None
    names = {f.name for f in files}
    problems = [f"missing {', '.join(sorted(set(listed) - names))}"] if whole and set(listed) - names else []
    problems += [f"extra {', '.join(sorted(names - set(listed)))}"] if names - set(listed) else []
    if problems:
        raise DataError(f"{directory}: the shards do not match the manifest {manifest}: {'; '.join(problems)}")
    return {name: listed[name] for name in names}


def _check_sample_count(directory: Path, rows: int) -> None:
    """The dataset's ``samples`` in the manifest must be the rows its shards hold."""
    samples = (read_manifest(directory) or {}).get(directory.name, {}).get("samples")
    if not isinstance(samples, int) or isinstance(samples, bool) or samples != rows:
        raise DataError(
            f"{directory}: the manifest {manifest_path(directory)} says {samples!r} samples, but its shards hold {rows} rows; "
            "rerun the stage that writes it"
        )


# ---------------------------------------------------------------- reading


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
        _check_sample_count(directory, sum(len(t) for t in tables))
    table = pa.concat_tables(tables)
    _check_unique_ids(table, files, tables)
    _check_disjoint_from_siblings(directory, table)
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


# ---------------------------------------------------------------- content checks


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


def _check_unique_ids(table: pa.Table, files: Sequence[Path], tables: Sequence[pa.Table]) -> None:
    ids = table.column(keys.SAMPLE_ID).to_numpy(zero_copy_only=False)
    unique, counts = np.unique(ids, return_counts=True)
    if len(unique) == len(ids):
        return
    duplicate = unique[counts > 1][0]
    rows = np.flatnonzero(ids == duplicate)
    bounds = np.cumsum([len(t) for t in tables])
    where = [str(files[int(np.searchsorted(bounds, r, side="right"))]) for r in rows[:2]]
    raise DataError(f"{where[1]}: sample {duplicate}: the id is also in {where[0]} ({len(ids) - len(unique)} duplicate ids in the dataset)")


def _check_disjoint_from_siblings(directory: Path, table: pa.Table) -> None:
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


# ---------------------------------------------------------------- decoding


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
