import numpy as np
import pytest
import torch
from torch.utils.data import DistributedSampler

from zstl.schema import keys
from zstl.training.batches import BatchLoader, group_ids, load_split, unique_instructions, with_depth_features
from zstl.data.reader import load
from zstl.sim.stored import scene_batch
from zstl.sim.geometry import sdf


@pytest.fixture(scope="module")
def train_split(tiny_dataset):
    return load_split(tiny_dataset["split"] / "train", "history")


def test_split_is_decoded_once_into_tensors_of_the_documented_shapes(train_split, tiny_dataset):
    n = len(train_split)
    raw = load(tiny_dataset["split"] / "train")
    assert n == len(raw[keys.SAMPLE_ID]) > 0
    assert train_split.depth.shape == (n, 1, 224, 224) and train_split.depth.dtype == torch.float32
    assert train_split.lidar.shape == (n, 51, 360) and train_split.actions.shape == (n, 50, 3)
    assert train_split.mask.shape == (n, 50) and train_split.start.shape == (n, 3)
    assert train_split.category_id.dtype == torch.long and train_split.group.dtype == torch.long
    assert np.array_equal(train_split.lidar.numpy(), raw[keys.LIDAR_HISTORY])
    future = load_split(tiny_dataset["split"] / "train", "future")
    assert np.array_equal(future.lidar.numpy(), raw[keys.LIDAR_FUTURE])


def test_group_ids_are_equal_exactly_for_equal_category_and_params():
    ids = group_ids(["a", "a", "b", "a"], ['{"x": 1}', '{"x": 1}', '{"x": 1}', '{"x": 2}'])
    assert ids[0] == ids[1] and len(set(ids[1:])) == 3 and ids.dtype == np.int64


def test_batch_rows_match_the_split_and_its_scenes(train_split, tiny_dataset):
    loader = BatchLoader(train_split, 5, shuffle=True, seed=3)
    loader.set_epoch(0)
    batch = next(iter(loader))
    index = batch["index"]
    assert torch.equal(batch["actions"], train_split.actions[index])
    assert batch["instruction"] == [train_split.instruction[i] for i in index.tolist()]
    assert batch["depth"].shape == (5, 1, 224, 224) and "depth_features" not in batch
    # the split's padded scenes give the same SDF as scenes padded per batch
    reference = scene_batch(load(tiny_dataset["split"] / "train"), index.tolist())
    points = torch.rand(5, 64, 2, generator=torch.Generator().manual_seed(0)) * 8.0
    assert torch.allclose(sdf(batch["scene"], points), sdf(reference, points))


def test_loader_is_seeded_and_matches_distributed_sampler(train_split):
    def order(epoch, seed=0, rank=0, world=1):
        loader = BatchLoader(train_split, 4, shuffle=True, seed=seed, rank=rank, world_size=world)
        loader.set_epoch(epoch)
        return torch.cat([b["index"] for b in loader]).tolist()

    n = len(train_split)
    assert sorted(order(0)) == list(range(n))
    assert order(0) == order(0) and order(0) != order(1) and order(0, seed=1) != order(0)
    sampler = DistributedSampler(range(n), num_replicas=2, rank=1, shuffle=True, seed=0)
    sampler.set_epoch(5)
    assert order(5, rank=1, world=2) == list(sampler)
    shares = [order(2, rank=r, world=2) for r in (0, 1)]
    assert len(shares[0]) == len(shares[1]) == -(-n // 2) and set(shares[0]) | set(shares[1]) == set(range(n))
    assert len(BatchLoader(train_split, 4, shuffle=False)) == -(-n // 4)


def test_cached_depth_features_replace_the_images(train_split):
    conv = torch.nn.Conv2d(1, 2, kernel_size=32, stride=32)
    cached = with_depth_features(train_split, conv, batch_size=7)
    assert cached.depth is None and cached.depth_features.shape == (len(train_split), 2, 7, 7)
    loader = BatchLoader(cached, 4, shuffle=False)
    loader.set_epoch(0)
    batch = next(iter(loader))
    with torch.no_grad():
        expected = conv(train_split.depth[:4])
    assert "depth" not in batch and torch.allclose(batch["depth_features"], expected, atol=1e-6)


def test_unique_instructions_are_sorted_and_distinct(train_split):
    instructions = unique_instructions(train_split, train_split)
    assert instructions == sorted(set(train_split.instruction))
