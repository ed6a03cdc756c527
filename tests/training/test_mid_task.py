import math

import numpy as np
import pytest
import torch

from conftest import tiny_params_dict
from train_fixtures import tiny_train_params, trained, write_params  # noqa: F401
from zstl.config import params_from_dict
from zstl.data.reader import load
from zstl.schema import keys
from zstl.sim.geometry import sdf
from zstl.sim.instructions import PERCEPTION_CATEGORIES
from zstl.sim.sensors import depth_image, lidar_scans
from zstl.sim.stored import scene_at
from zstl.stages import train_trajectory
from zstl.training.batches import BatchLoader, load_split
from zstl.training.mid_task import training_views, view_steps, with_mid_task_views



@pytest.fixture(scope="module")
def views(tiny_dataset):
    path = tiny_dataset["split"] / "train"
    params = params_from_dict(tiny_params_dict())
    return load_split(path, "history"), with_mid_task_views(load_split(path, "history"), path, params.world, "history", 0), load(path)


def test_view_steps_fall_inside_perception_tasks_only():
    mask = np.zeros((5, 50))
    for row, length in enumerate([30, 30, 1, 50, 2]):
        mask[row, :length] = 1.0
    categories = ["go_around", "forward", "approach", "take_opening", "follow_corridor"]
    steps = view_steps(mask, categories, seed=3)
    assert steps[1] == 0 and steps[2] == 0  # a word-determined task; a task of one step
    assert 1 <= steps[0] < 30 and 1 <= steps[3] < 50 and steps[4] == 1
    assert np.array_equal(steps, view_steps(mask, categories, seed=3))
    many = view_steps(np.ones((400, 50)), ["approach"] * 400, seed=0)
    assert many.min() == 1 and many.max() == 49 and len(np.unique(many)) > 40


def test_all_categories_view_the_word_tasks_too_and_keep_the_perception_steps():
    mask = np.zeros((5, 50))
    for row, length in enumerate([30, 30, 1, 18, 0]):
        mask[row, :length] = 1.0
    categories = ["go_around", "forward", "turn_left", "turn_around", "stop"]
    perception, every = view_steps(mask, categories, 3), view_steps(mask, categories, 3, "all")
    assert perception[0] == every[0] and perception[1:].sum() == 0
    assert 1 <= every[1] < 30 and 1 <= every[3] < 18
    assert every[2] == 0 and every[4] == 0  # one step, or none: nothing to be part-way through
    with pytest.raises(KeyError):
        view_steps(mask, categories, 3, "some")


def test_each_view_continues_its_expert_from_the_pose_it_reached(views):
    base, mid, raw = views
    n, world = len(base), params_from_dict(tiny_params_dict()).world
    rows = np.flatnonzero(mid.views.numpy() >= 0)
    assert len(rows) > 0 and len(mid.data) == n + len(rows)
    assert set(raw[keys.CATEGORY][rows]) <= set(PERCEPTION_CATEGORIES)
    assert all(raw[keys.CATEGORY][i] not in PERCEPTION_CATEGORIES for i in np.flatnonzero(mid.views.numpy() < 0))
    for i in rows:
        j = int(mid.views[i])
        k = int(mid.data.sample_id[j].rsplit("@", 1)[1])
        length = int(base.mask[i].sum())
        assert mid.data.sample_id[j] == f"{base.sample_id[i]}@{k}" and 1 <= k < length
        assert mid.data.instruction[j] == base.instruction[i] and mid.data.group[j] == base.group[i]
        pose = base.expert_poses[i, k]
        assert torch.equal(mid.data.start[j], pose) and torch.equal(mid.data.expert_poses[j, 0], pose)
        assert torch.equal(mid.data.actions[j, : length - k], base.actions[i, k:length])
        assert mid.data.actions[j, length - k :].abs().sum() == 0 and mid.data.mask[j].sum() == length - k
        scene = scene_at(raw, i, world.arena_size)
        # the last scan of the view's history is the scan the robot takes at that pose
        here = lidar_scans(scene, pose.double().numpy()[None], 360, params_from_dict(tiny_params_dict()).lidar.max_range)
        assert np.allclose(mid.data.lidar[j, -1].numpy(), here[0], atol=1e-3)
        assert torch.equal(mid.data.lidar[j, : keys.NUM_SCANS - k], base.lidar[i, k:])
        assert np.array_equal(mid.data.depth[j, 0].numpy(), depth_image(scene, pose.double().numpy(), world.camera))
        points = torch.rand(1, 32, 2, generator=torch.Generator().manual_seed(int(i))) * 8.0
        assert torch.equal(sdf(mid.data.scene.index([j]), points), sdf(base.scene.index([int(i)]), points))
    assert torch.equal(mid.data.actions[:n], base.actions) and mid.data.sample_id[:n] == base.sample_id


def test_views_of_every_category_extend_the_perception_views(views, tiny_dataset):
    path = tiny_dataset["split"] / "train"
    base, perception, raw = views
    every = with_mid_task_views(base, path, params_from_dict(tiny_params_dict()).world, "history", 0, "all")
    lengths = base.mask.sum(dim=1).numpy()
    assert np.array_equal(np.flatnonzero(every.views.numpy() >= 0), np.flatnonzero(lengths >= 2))
    assert set(raw[keys.CATEGORY][every.views.numpy() >= 0]) - set(PERCEPTION_CATEGORIES)  # word tasks viewed too
    for i in np.flatnonzero(perception.views.numpy() >= 0):  # the perception rows keep their views
        j, m = int(perception.views[i]), int(every.views[i])
        assert perception.data.sample_id[j] == every.data.sample_id[m]
        assert torch.equal(perception.data.lidar[j], every.data.lidar[m]) and torch.equal(perception.data.actions[j], every.data.actions[m])


def test_a_future_lidar_view_holds_the_scans_along_the_rest_of_the_path(views, tiny_dataset):
    path = tiny_dataset["split"] / "train"
    base = load_split(path, "future")
    mid = with_mid_task_views(base, path, params_from_dict(tiny_params_dict()).world, "future", 0)
    history = views[1]
    assert torch.equal(mid.views, history.views) and torch.equal(mid.data.depth, history.data.depth)
    for i in np.flatnonzero(mid.views.numpy() >= 0):
        j = int(mid.views[i])
        k = int(mid.data.sample_id[j].rsplit("@", 1)[1])
        assert torch.equal(mid.data.lidar[j, : keys.NUM_SCANS - k], base.lidar[i, k:])
        assert torch.equal(mid.data.lidar[j, keys.NUM_SCANS - k :], base.lidar[i, -1].expand(k, -1))
        # the history view's current scan is the future view's first: both are taken at the pose reached
        assert torch.equal(history.data.lidar[j, -1], mid.data.lidar[j, 0])


def test_the_loader_swaps_rows_for_their_views_with_the_given_probability(views):
    base, mid, _ = views

    def order(p, epoch=0, data=mid.data, extra=True):
        kwargs = {"views": mid.views, "view_prob": p} if extra else {}
        loader = BatchLoader(data, 4, shuffle=True, seed=1, **kwargs)
        loader.set_epoch(epoch)
        return torch.cat([b["index"] for b in loader])

    plain = order(0.0, data=base, extra=False)
    assert torch.equal(order(0.0), plain)  # no swap: the order of the split without views
    everything = order(1.0)
    has = mid.views[plain] >= 0
    assert torch.equal(everything[has], mid.views[plain][has]) and torch.equal(everything[~has], plain[~has])
    half = [order(0.5, epoch) for epoch in range(6)]
    swapped = torch.stack([(h >= len(base)).float().sum() for h in half]) / has.sum()
    assert torch.equal(half[0], order(0.5, 0)) and not all(torch.equal(half[0], h) for h in half[1:])
    assert 0.2 < float(swapped.mean()) < 0.8


def test_train_trajectory_trains_on_mid_task_views(trained, tmp_path, monkeypatch, capsys):  # noqa: F811
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    raw = tiny_train_params(trajectory={"epochs": 1, "mid_task": 0.5})
    params = write_params(tmp_path / "params.yaml", raw)
    split = trained["split"]
    state = train_trajectory.run(params, split / "train", split / "val", tmp_path / "out", tmp_path / "t.csv", trained["embedding"])
    assert state.epoch == 1 and math.isfinite(state.history[0]["val_total"])
    assert "mid-task views, each shown with probability 0.5" in capsys.readouterr().out


def test_the_stage_views_follow_the_params(views, tiny_dataset):
    path = tiny_dataset["split"] / "train"
    base, perception, _ = views
    raw = tiny_params_dict()
    raw["seed"] = 0  # the views fixture's seed
    raw["trajectory"].update(mid_task=0.5, mid_task_categories="perception", seed=None)
    got = training_views(base, path, params_from_dict(raw))
    assert torch.equal(got.views, perception.views) and got.data.sample_id == perception.data.sample_id  # seed 0
    raw["trajectory"]["mid_task"] = 0.0
    assert training_views(base, path, params_from_dict(raw)) is None  # no views to train on
