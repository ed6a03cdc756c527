"""The verified reader: decoded shapes, and datasets that do not match their manifest or schema."""

import hashlib
import json
import shutil

import numpy as np
import pyarrow as pa
import pytest

from fault_fixtures import copy_generated, flip_bit, manifest, rewrite_shard, shard_table
from zstl.schema import keys
from zstl.data.errors import DataError
from zstl.data.manifest import dataset_entry
from zstl.data.reader import load, verify
from zstl.data.shards import shard_files, shard_path, write_table


def test_load_restores_shapes(tiny_dataset):
    data = load(tiny_dataset["generated"] / "main")
    n = len(data[keys.SAMPLE_ID])
    assert n == 33
    for name, shape in keys.FIXED_SHAPES.items():
        assert data[name].shape == (n, *shape) and data[name].dtype == np.float32
    assert data[keys.DEPTH].min() >= 0 and data[keys.DEPTH].max() <= 1
    assert data[keys.LIDAR_HISTORY].min() >= -1 and data[keys.LIDAR_HISTORY].max() <= 1
    assert all(b.shape[1] == 5 for b in data[keys.BOXES])
    json.loads(data[keys.TASK_PARAMS][0])


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: (d / "shard-00001.parquet").unlink(), r"do not match the manifest .*: missing shard-00001.parquet"),
        (lambda d: shutil.copy(d / "shard-00000.parquet", d / "shard-00003.parquet"), "extra shard-00003.parquet"),
        (lambda d: flip_bit(d / "shard-00002.parquet"), r"shard-00002.parquet: SHA-256 .* differs from the manifest"),
        (lambda d: (d.parent / "meta" / "info.json").unlink(), r"no manifest .* lists its shards \(shard-00000.parquet"),
    ],
    ids=["missing", "extra", "hash", "no-manifest"],
)
def test_shards_that_do_not_match_the_manifest_are_refused(tiny_dataset, tmp_path, change, message):
    main = copy_generated(tiny_dataset, tmp_path / "generated") / "main"
    change(main)
    with pytest.raises(DataError, match=message):
        load(main)


def test_a_wrong_row_count_is_refused(tiny_dataset, tmp_path):
    generated = copy_generated(tiny_dataset, tmp_path / "generated")
    info = manifest(generated)
    info["datasets"]["main"]["shards"][2]["rows"] = 2
    (generated / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(DataError, match="shard-00002.parquet: 1 rows, the manifest .* says 2"):
        load(generated / "main")


def test_a_truncated_shard_is_rejected_with_its_name(tiny_dataset, tmp_path):
    main = copy_generated(tiny_dataset, tmp_path / "generated") / "main"
    shard = main / "shard-00000.parquet"
    rewrite_shard(main, 0, shard_table(main))
    data = shard.read_bytes()[: shard.stat().st_size // 2]
    info = manifest(main.parent)
    info["datasets"]["main"]["shards"][0]["sha256"] = hashlib.sha256(data).hexdigest()
    shard.write_bytes(data)
    (main.parent / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(DataError, match=f"corrupt or truncated shard {shard}"):
        load(main)


def test_missing_dataset_and_wrong_schema(tmp_path):
    with pytest.raises(DataError, match="dataset not found"):
        load(tmp_path / "nope")
    main = tmp_path / "main"
    entry = write_table(pa.table({"sample_id": ["a"]}), shard_path(main, 0))
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"datasets": {"main": dataset_entry([entry])}}))
    with pytest.raises(DataError, match="has no column"):
        load(main)


def test_verify_hashes_every_shard_without_decoding(tiny_dataset, tmp_path):
    main = copy_generated(tiny_dataset, tmp_path / "generated") / "main"
    assert verify(main) == sum(f.stat().st_size for f in shard_files(main))
    flip_bit(main / "shard-00001.parquet")
    with pytest.raises(DataError, match="shard-00001.parquet: SHA-256"):
        verify(main)
