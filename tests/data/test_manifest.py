"""The manifest lists every shard with its rows and hash, for generate's datasets and the splits."""

import hashlib
import json

from fault_fixtures import manifest
from zstl.schema import keys
from zstl.data.manifest import MANIFEST, dataset_entry, read_manifest, write_manifest
from zstl.data.shards import shard_files


def test_manifest_lists_every_shard_with_rows_and_hash(tiny_dataset):
    info = manifest(tiny_dataset["generated"])
    main = info["datasets"]["main"]
    files = shard_files(tiny_dataset["generated"] / "main")
    assert main["samples"] == 33 and [s["name"] for s in main["shards"]] == [f.name for f in files]
    assert [s["rows"] for s in main["shards"]] == [16, 16, 1]
    assert all(s["sha256"] == hashlib.sha256(f.read_bytes()).hexdigest() for s, f in zip(main["shards"], files))
    assert {k: v["samples"] for k, v in info["datasets"].items()} == info["counts"]
    splits = manifest(tiny_dataset["split"])["datasets"]
    assert [splits[s]["samples"] for s in keys.SPLITS] == [23, 5, 5]


def test_write_manifest_puts_the_schema_version_and_the_info_beside_the_datasets(tmp_path):
    datasets = {"main": dataset_entry([{"name": "shard-00000.parquet", "rows": 3, "sha256": "0" * 64}])}
    write_manifest(tmp_path, datasets, {"source": "main"})
    text = (tmp_path / MANIFEST).read_text()
    assert json.loads(text) == {"schema_version": keys.SCHEMA_VERSION, "source": "main", "datasets": datasets}
    assert text == json.dumps(json.loads(text), indent=2, sort_keys=True) + "\n"
    assert read_manifest(tmp_path / "main") == datasets
