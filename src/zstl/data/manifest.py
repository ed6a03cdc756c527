"""The manifest of a stage's datasets, ``meta/info.json`` beside them: its writer and its reader.

The manifest lists each dataset's sample count and each shard's name, row count and
SHA-256, with the schema version and what the writing stage adds (``info``). The reader
refuses a manifest that is not valid JSON of that form, or that does not list exactly
a dataset's shards or its sample count.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from zstl.core.atomic import write_json
from zstl.core.inputs import read_text
from zstl.data.errors import DataError
from zstl.schema import keys

MANIFEST = Path("meta") / "info.json"
MAX_MANIFEST_BYTES = 64 << 20  # a manifest lists ~150 bytes per shard


def manifest_path(directory: Path) -> Path:
    """The manifest that lists the dataset ``directory``: ``meta/info.json`` beside it."""
    return Path(directory).parent / MANIFEST


def dataset_entry(shards: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A dataset's manifest entry from its shards' entries (in shard order)."""
    return {"samples": sum(s["rows"] for s in shards), "shards": list(shards)}


def write_manifest(root: Path, datasets: Mapping[str, dict[str, Any]], info: Mapping[str, Any] | None = None) -> None:
    """Write ``root/meta/info.json``: the schema version, ``info`` and the datasets' entries (by name)."""
    write_json(Path(root) / MANIFEST, {"schema_version": keys.SCHEMA_VERSION, **(info or {}), "datasets": dict(datasets)})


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


def check_sample_count(directory: Path, rows: int) -> None:
    """The dataset's ``samples`` in the manifest must be the rows its shards hold."""
    samples = (read_manifest(directory) or {}).get(directory.name, {}).get("samples")
    if not isinstance(samples, int) or isinstance(samples, bool) or samples != rows:
        raise DataError(
            f"{directory}: the manifest {manifest_path(directory)} says {samples!r} samples, but its shards hold {rows} rows; "
            "rerun the stage that writes it"
        )
