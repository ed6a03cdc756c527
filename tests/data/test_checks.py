"""The content checks: a bad value or a repeated sample id names its shard and its sample."""

import shutil

import pytest

from fault_fixtures import copy_generated, damage, shard_table
from zstl.schema import keys
from zstl.data.errors import DataError
from zstl.data.reader import load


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
