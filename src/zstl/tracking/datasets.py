"""Datasets as MLflow records them: each named by its split, with DVC's hash as its digest."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from mlflow.entities import Dataset, DatasetInput, InputTag


def dvc_hash(path: Path) -> str:
    """DVC's md5 of a file or directory (``<md5>.dir``), as ``dvc.lock`` records it."""
    from dvc_data.hashfile.build import build
    from dvc_data.hashfile.db import HashFileDB
    from dvc_objects.fs.local import LocalFileSystem

    fs = LocalFileSystem()
    with tempfile.TemporaryDirectory() as scratch:
        _, _, obj = build(HashFileDB(fs, scratch), str(path), fs, "md5", dry_run=True)
    return obj.hash_info.value


def dataset_input(name: str, path: Path, context: str, root: Path) -> DatasetInput:
    """A dataset as MLflow records it: named by its split, digest = its DVC hash, source its
    path as ``dvc.yaml`` names it (relative to the workspace, or else to the repo root)."""
    path, full = Path(path), Path(path).resolve()
    source = full.relative_to(root).as_posix() if path.is_absolute() and full.is_relative_to(root) else path.as_posix()
    files = [p for p in full.rglob("*") if p.is_file()] if full.is_dir() else [full]
    profile = {"files": len(files), "bytes": sum(p.stat().st_size for p in files)}
    dataset = Dataset(name, dvc_hash(full), "local", json.dumps({"uri": source}), profile=json.dumps(profile))
    return DatasetInput(dataset, tags=[InputTag("mlflow.data.context", context)])
