"""Sampling a feasible task: with ``world.uniform_values`` every distance is as common as every other."""

from __future__ import annotations

import dataclasses

import numpy as np

from zstl.config import LidarConfig, WorldConfig
from zstl.sim.samples import _feasible_task
from zstl.sim.tasks import FORWARD_DISTANCES, HELD_OUT_DISTANCES


def _forward_distances(uniform: bool, n: int) -> np.ndarray:
    cfg = dataclasses.replace(WorldConfig(), uniform_values=uniform)
    rng = np.random.default_rng(0)
    return np.array([_feasible_task("forward", cfg, LidarConfig(), "main", rng)[2].task["distance"] for _ in range(n)])


def test_uniform_values_keep_the_long_drives_that_fewer_scenes_fit():
    """Redrawn with each scene, a 2-3 m drive is rarer than its share of the grid; kept until a scene fits,
    it has its share, and every drive is still collision-free (``sample_task`` checks it)."""
    seen = [d for d in FORWARD_DISTANCES if d not in HELD_OUT_DISTANCES]
    share = np.mean([d >= 2.0 for d in seen])  # 10 of the 25 seen distances
    redrawn, kept = _forward_distances(False, 150), _forward_distances(True, 150)
    assert abs(np.mean(kept >= 2.0) - share) < 0.1
    assert np.mean(redrawn >= 2.0) < np.mean(kept >= 2.0) - 0.08
    assert not set(kept.tolist()) & HELD_OUT_DISTANCES
