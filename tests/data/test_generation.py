import dataclasses
import json

import numpy as np
import pytest

from zstl.schema import keys
from zstl.config import params_from_dict
from zstl.data.manifest import MANIFEST
from zstl.data.reader import load
from zstl.data.shards import shard_files
from zstl.data.generation import generate, write_dataset
from zstl.sim import samples
from conftest import tiny_params_dict


def small_params(num_samples: int, **data):
    raw = tiny_params_dict()
    raw["world"].update(num_samples=num_samples, zs_instructions_samples=2, zs_layouts_samples=2, zs_values_samples=2, zs_val_samples=2, shard_size=4, **data)
    return params_from_dict(raw)


def test_same_bytes_whatever_the_worker_count(tmp_path):
    params = params_from_dict(tiny_params_dict())
    params = dataclasses.replace(params, world=dataclasses.replace(params.world, shard_size=7))
    write_dataset(params, keys.MAIN, 16, tmp_path / "w1", workers=1)
    write_dataset(params, keys.MAIN, 16, tmp_path / "w2", workers=2)
    one, two = shard_files(tmp_path / "w1" / keys.MAIN), shard_files(tmp_path / "w2" / keys.MAIN)
    assert [f.name for f in one] == [f.name for f in two] and len(one) == 3
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(one, two))
    assert (tmp_path / "w1" / MANIFEST).read_bytes() == (tmp_path / "w2" / MANIFEST).read_bytes()


def test_seed_changes_the_data(tmp_path):
    raw = tiny_params_dict()
    write_dataset(params_from_dict(raw), keys.MAIN, 4, tmp_path / "a", workers=1)
    raw["seed"] = 1
    write_dataset(params_from_dict(raw), keys.MAIN, 4, tmp_path / "b", workers=1)
    assert shard_files(tmp_path / "a" / keys.MAIN)[0].read_bytes() != shard_files(tmp_path / "b" / keys.MAIN)[0].read_bytes()


def test_generate_is_byte_deterministic_manifest_included(tmp_path):
    params = small_params(6)
    generate(params, tmp_path / "a")
    generate(params, tmp_path / "b")
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert [str(f) for f in files if f.parent.name == "meta"] == ["meta/info.json", "meta/stats.json"]
    assert all((tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes() for f in files)
    assert str(tmp_path) not in (tmp_path / "a" / MANIFEST).read_text()


def test_rerun_replaces_the_folder_and_a_failed_run_leaves_it_intact(tmp_path, monkeypatch):
    out = tmp_path / "generated"
    generate(small_params(10), out)
    generate(small_params(5), out)
    assert len(load(out / keys.MAIN, [keys.SAMPLE_ID])[keys.SAMPLE_ID]) == 5
    assert [f.name for f in shard_files(out / keys.MAIN)] == ["shard-00000.parquet", "shard-00001.parquet"]
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    real = samples.make_sample

    def fail_at_sample_6(data, lidar, seed, dataset, index):
        if index == 6:
            raise KeyboardInterrupt
        return real(data, lidar, seed, dataset, index)

    monkeypatch.setattr("zstl.data.generation.make_sample", fail_at_sample_6)
    with pytest.raises(KeyboardInterrupt):
        generate(small_params(12), out)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["generated"]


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
    zs_v = load(gen / "zs_val", [keys.TEMPLATE_ID])
    assert not set(zs_v[keys.TEMPLATE_ID]) & (set(main[keys.TEMPLATE_ID]) | set(zs_i[keys.TEMPLATE_ID]))
    zs_l = load(gen / "zs_layouts", [keys.FAMILY])
    assert set(zs_l[keys.FAMILY]) == {"cross"} and "cross" not in set(main[keys.FAMILY])
    stats = json.loads((gen / "meta" / "stats.json").read_text())
    assert 0 < stats["main"]["diversity_ratio"] <= 1
    info = json.loads((gen / "meta" / "info.json").read_text())
    assert info["counts"]["main"] == 33 and info["shapes"]["lidar_history"] == [51, 360]


def _values(category: str, task: dict):
    return (task["distance"], task["side"]) if category == "forward_then_turn" else task.get("distance", task.get("angle"))


def test_held_out_values_never_reach_the_main_set_and_make_zs_values(tiny_dataset):
    from zstl.sim.tasks import VALUE_CATEGORIES, task_values

    gen = tiny_dataset["generated"]
    for dataset, held_out in (("main", False), ("zs_values", True)):
        data = load(gen / dataset, [keys.CATEGORY, keys.TASK_PARAMS])
        seen = [(c, _values(c, json.loads(p))) for c, p in zip(data[keys.CATEGORY], data[keys.TASK_PARAMS]) if c in VALUE_CATEGORIES]
        assert seen and all(v in task_values(c, held_out) for c, v in seen)
    zs = load(gen / "zs_values", [keys.CATEGORY])
    assert set(zs[keys.CATEGORY]) == set(VALUE_CATEGORIES)
