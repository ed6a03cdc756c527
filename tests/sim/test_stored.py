"""Scenes rebuilt from stored rows: the stored expert paths keep their clearance in them."""

import numpy as np

from zstl.schema import keys
from zstl.config import load_params
from zstl.data.reader import load
from zstl.sim.stored import scene_at, scene_batch
from zstl.sim.tasks import clearance, expert_poses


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


def test_scene_batch_pads_the_primitives_of_the_scenes_at_the_indices(tiny_dataset):
    data = load(tiny_dataset["generated"] / "main")
    batch = scene_batch(data, [0, 5])
    assert batch.batch_size == 2
    for row, i in enumerate([0, 5]):
        boxes = data[keys.BOXES][i]
        assert int(batch.box_mask[row].sum()) == len(boxes)
        assert np.allclose(batch.boxes[row, : len(boxes)].numpy(), boxes, atol=1e-6)
