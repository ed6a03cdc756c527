import dataclasses

from zstl import keys
from zstl.config import params_from_dict
from zstl.data import shard_files
from zstl.generation import write_dataset
from conftest import tiny_params_dict


def test_same_bytes_whatever_the_worker_count(tmp_path):
    params = params_from_dict(tiny_params_dict())
    params = dataclasses.replace(params, data=dataclasses.replace(params.data, shard_size=7))
    write_dataset(params, keys.MAIN, 16, tmp_path / "w1", workers=1)
    write_dataset(params, keys.MAIN, 16, tmp_path / "w2", workers=2)
    one, two = shard_files(tmp_path / "w1"), shard_files(tmp_path / "w2")
    assert [f.name for f in one] == [f.name for f in two] and len(one) == 3
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(one, two))


def test_seed_changes_the_data(tmp_path):
    raw = tiny_params_dict()
    write_dataset(params_from_dict(raw), keys.MAIN, 4, tmp_path / "a", workers=1)
    raw["seed"] = 1
    write_dataset(params_from_dict(raw), keys.MAIN, 4, tmp_path / "b", workers=1)
    assert shard_files(tmp_path / "a")[0].read_bytes() != shard_files(tmp_path / "b")[0].read_bytes()
