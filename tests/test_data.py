import json

import numpy as np
import pytest

from zstl import keys
from zstl.data import DataError, load, scene_at, shard_files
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
        poses = expert_poses(data[keys.ACTIONS][i].astype(np.float64), data[keys.START][i].astype(np.float64), params.data)
        assert np.allclose(poses, data[keys.EXPERT_POSES][i], atol=1e-4)
        assert np.allclose(data[keys.APPROACH_POSES][i][-1], data[keys.START][i])
        scene = scene_at(data, i, params.data.arena_size)
        assert clearance(scene, data[keys.EXPERT_POSES][i], params.data.collision_substeps) >= params.data.robot_radius
        assert clearance(scene, data[keys.APPROACH_POSES][i], params.data.collision_substeps) >= params.data.robot_radius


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


def test_corrupt_shard_is_rejected_with_its_name(tiny_dataset, tmp_path):
    src = shard_files(tiny_dataset["generated"] / "main")[0]
    bad = tmp_path / "shard-00000.parquet"
    bad.write_bytes(src.read_bytes()[: len(src.read_bytes()) // 2])
    with pytest.raises(DataError, match=str(bad)):
        load(tmp_path)


def test_missing_dataset_and_wrong_schema(tmp_path):
    with pytest.raises(DataError, match="dataset not found"):
        load(tmp_path / "nope")
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"sample_id": ["a"]}), tmp_path / "shard-00000.parquet")
    with pytest.raises(DataError, match="has no column"):
        load(tmp_path)
