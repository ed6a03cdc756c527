"""Policies: the blind baseline is the training mean, and ``sense`` renders what the generator stored."""

from __future__ import annotations


import numpy as np

from eval_fixtures import params, zs  # noqa: F401  (fixtures)
from zstl.schema import keys
from zstl.inference import policy
from zstl.config import Params
from zstl.sim.stored import scene_at
from zstl.sim.instructions import CATEGORIES


def test_blind_baseline_is_the_training_mean_of_the_category_and_parameters(zs: dict) -> None:
    train = {
        keys.CATEGORY: np.array(["stop", "turn_left", "turn_left", "turn_left"]),
        keys.TASK_PARAMS: np.array(["{}", '{"angle": 90}', '{"angle": 90}', '{"angle": 45}']),
        keys.ACTIONS: np.stack(
            [np.zeros((50, 3)), np.full((50, 3), 0.2), np.full((50, 3), 0.4), np.full((50, 3), 1.0)]
        ),
    }
    data = {
        keys.SAMPLE_ID: np.array(["a", "b", "c"]),
        keys.CATEGORY: np.array(["turn_left", "turn_left", "go_around"]),
        keys.TASK_PARAMS: np.array(['{"angle": 90}', '{"angle": 135}', "{}"]),
    }
    mu, log_var = policy.blind_plans(train, data)
    assert np.allclose(mu[0], 0.3) and np.allclose(np.exp(log_var[0]), 0.01)  # mean and variance of its group
    assert np.allclose(mu[1], (0.2 + 0.4 + 1.0) / 3)  # unseen parameters: the category's mean
    assert np.allclose(mu[2], 0.0) and np.allclose(log_var[2], 0.0)  # unseen category: stand still


def test_sense_renders_the_stored_observation(zs: dict, params: Params) -> None:
    i = CATEGORIES.index("follow_corridor")
    depth, scans = policy.sense(
        scene_at(zs, i, params.world.arena_size),
        zs[keys.APPROACH_POSES][i].astype(np.float64),
        params.world.camera,
        params.lidar,
    )
    assert np.abs(depth - zs[keys.DEPTH][i]).max() < 1e-5
    assert np.abs(scans - zs[keys.LIDAR_HISTORY][i]).max() < 1e-4
