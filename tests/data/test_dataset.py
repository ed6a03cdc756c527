import hashlib
import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fault_fixtures import copy_generated, damage, flip_bit, manifest, rewrite_shard, shard_table
from zstl.schema import keys
from zstl.data.dataset import DataError, dataset_entry, load, scene_at, shard_files, shard_path, verify, write_table
from zstl.sim.tasks import clearance, expert_poses
from zstl.config import load_params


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


def test_stored_poses_are_the_rollout_of_the_actions(tiny_dataset):
    params = load_params(tiny_dataset["params"])
    data = load(tiny_dataset["generated"] / "main")
    for i in range(0, 33, 4):
        poses = expert_poses(data[keys.ACTIONS][i].astype(np.float64), data[keys.START][i].astype(np.float64), params.world)
        assert np.allclose(poses, data[keys.EXPERT_POSES][i], atol=1e-4)
        assert np.allclose(data[keys.APPROACH_POSES][i][-1], data[keys.START][i])
        scene = scene_at(data, i, params.world.arena_size)
        assert clearance(scene, data[keys.EXPERT_POSES][i], params.world.collision_substeps) >= params.world.robot_radius
        assert clearance(scene, data[keys.APPROACH_POSES][i], params.world.collision_substeps) >= params.world.robot_radius


def test_lidar_protocols_share_the_start_scan(tiny_dataset):
    data = load(tiny_dataset["generated"] / "main", [keys.LIDAR_HISTORY, keys.LIDAR_FUTURE])
    assert np.array_equal(data[keys.LIDAR_HISTORY][:, -1], data[keys.LIDAR_FUTURE][:, 0])


def test_categories_are_balanced_and_zero_shot_sets_hold_out(tiny_dataset):
    gen = tiny_dataset["generated"]
    main = load(gen / "main", [keys.CATEGORY, keys.TEMPLATE_ID, keys.FAMILY])
    counts = {c: int((main[keys.CATEGORY] == c).sum()) for c in set(main[keys.CATEGORY])}
    assert len(counts) == 11 and set(counts.values()) == {3}
    zs_i = load(gen / "zs_instructions", [keys.TEMPLATE_ID])
    assert not set(zs_i[keys.TEMPLATE_ID]) & set(main[keys.TEMPLATE_ID])
    zs_l = load(gen / "zs_layouts", [keys.FAMILY])
    assert set(zs_l[keys.FAMILY]) == {"cross"} and "cross" not in set(main[keys.FAMILY])
    stats = json.loads((gen / "meta" / "stats.json").read_text())
    assert 0 < stats["main"]["diversity_ratio"] <= 1
    info = json.loads((gen / "meta" / "info.json").read_text())
    assert info["counts"]["main"] == 33 and info["shapes"]["lidar_history"] == [51, 360]


def test_split_sizes_and_disjoint(tiny_dataset):
    parts = {s: set(load(tiny_dataset["split"] / s, [keys.SAMPLE_ID])[keys.SAMPLE_ID]) for s in keys.SPLITS}
    assert [len(parts[s]) for s in keys.SPLITS] == [23, 5, 5]
    assert not (parts["train"] & parts["val"]) and not (parts["train"] & parts["test"]) and not (parts["val"] & parts["test"])
    assert len(set.union(*parts.values())) == 33
    assert json.loads((tiny_dataset["root"] / "split.json").read_text())["train"] == 23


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


def test_shards_are_written_with_page_checksums(tiny_dataset):
    meta = pq.ParquetFile(shard_files(tiny_dataset["generated"] / "main")[0]).metadata
    assert meta.num_row_groups == 1
    with pytest.raises(OSError, match="CRC"):  # a flipped bit inside a data page fails the page CRC
        data = bytearray(shard_files(tiny_dataset["generated"] / "main")[0].read_bytes())
        data[len(data) // 2] ^= 1
        pq.ParquetFile(pa.BufferReader(bytes(data)), page_checksum_verification=True).read()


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


BAD_VALUES = [
    (keys.SEGMENTS, [0.0, 1.0, 2.0, 3.0, 4.0], "segments has 5 values, which is not rows of 4"),
    (keys.FREE_CELLS, [1, 0, 1], "free_cells has 3 values, which is not an n x n grid"),
    (keys.START, None, "start is null"),
    (keys.START, [0.0, float("nan"), 0.0], r"start is not finite \(value nan\)"),
    (keys.BOXES, [0.0, 0.0, float("inf"), 1.0, 1.0], "boxes is not finite"),
    (keys.LIDAR_HISTORY, 1.5, r"lidar_history is outside \[-1, 1\]"),
    (keys.DEPTH, -0.25, r"depth is outside \[0, 1\]"),
    (keys.ACTIONS, -2.0, r"actions is outside \[-1, 1\]"),
    (keys.MASK, 2.0, "mask is not 0 or 1"),
]


@pytest.mark.parametrize("column, value, message", BAD_VALUES, ids=[f"{c}-{i}" for i, (c, _, _) in enumerate(BAD_VALUES)])
def test_bad_content_names_the_shard_and_the_sample(tiny_dataset, tmp_path, column, value, message):
    main = copy_generated(tiny_dataset, tmp_path / "generated") / "main"
    sample = shard_table(main, 1).column(keys.SAMPLE_ID)[3].as_py()
    shard = damage(main, column, 3, value, index=1)
    with pytest.raises(DataError, match=f"{shard}: sample {sample}: {message}"):
        load(main)


def test_duplicate_ids_within_a_dataset_and_across_splits_are_refused(tiny_dataset, tmp_path):
    main = copy_generated(tiny_dataset, tmp_path / "generated") / "main"
    first = shard_table(main, 0).column(keys.SAMPLE_ID)[0].as_py()
    shard = damage(main, keys.SAMPLE_ID, 0, first, index=1)
    with pytest.raises(DataError, match=f"{shard}: sample {first}: the id is also in .*shard-00000.parquet"):
        load(main)
    split = tmp_path / "split"
    shutil.copytree(tiny_dataset["split"], split)
    leaked = shard_table(split / "train").column(keys.SAMPLE_ID)[0].as_py()
    damage(split / "test", keys.SAMPLE_ID, 0, leaked)
    with pytest.raises(DataError, match=f"sample {leaked} is also in .*train.*a sample may be in one split only"):
        load(split / "test")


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
