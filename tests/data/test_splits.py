"""The split: the sizes the fractions give, and no sample in two splits."""

import json

import numpy as np

from zstl.schema import keys
from zstl.data.reader import load
from zstl.data.splits import split_indices


def test_split_sizes_and_disjoint(tiny_dataset):
    parts = {s: set(load(tiny_dataset["split"] / s, [keys.SAMPLE_ID])[keys.SAMPLE_ID]) for s in keys.SPLITS}
    assert [len(parts[s]) for s in keys.SPLITS] == [23, 5, 5]
    assert not (parts["train"] & parts["val"]) and not (parts["train"] & parts["test"]) and not (parts["val"] & parts["test"])
    assert len(set.union(*parts.values())) == 33
    assert json.loads((tiny_dataset["root"] / "split.json").read_text())["train"] == 23


def test_split_indices_are_seeded_sorted_and_cover_every_row():
    parts = split_indices(20, (0.7, 0.15, 0.15), seed=3)
    assert [len(p) for p in parts] == [14, 3, 3]
    assert sorted(np.concatenate(parts).tolist()) == list(range(20))
    assert all(np.array_equal(a, b) for a, b in zip(parts, split_indices(20, (0.7, 0.15, 0.15), seed=3)))
    assert all((np.diff(p) > 0).all() for p in parts)
