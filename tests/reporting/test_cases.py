"""Gallery cases: best / median / worst picks and the case selections."""

from __future__ import annotations

import json

import numpy as np

from zstl.reporting import cases


def test_spread_by_error_picks_best_median_worst() -> None:
    fpe = np.array([5.0, 1.0, 9.0, 3.0, 7.0, 100.0])
    assert cases.spread_by_error(fpe, np.array([0, 1, 2, 3, 4]), 3) == [1, 0, 2]
    assert cases.spread_by_error(fpe, np.array([5]), 3) == [5]
    assert cases.spread_by_error(fpe, np.array([], dtype=int), 3) == []


def _pred(paths: list[np.ndarray], categories: list[str], obstacles: list[int]) -> dict[str, np.ndarray]:
    """Predictions with just what ``case_masks`` reads; scene k has k small boxes."""
    scenes = [{"arena_size": 8.0, "walls": [], "boxes": [[0, 3, 0.1, 0.1, 0]] * k, "circles": []} for k in obstacles]
    return {
        "expert_poses": np.stack(paths),
        "mask": np.ones((len(paths), len(paths[0]) - 1)),
        "category": np.array(categories),
        "scene": np.array([json.dumps(s) for s in scenes]),
    }


def test_case_masks() -> None:
    t = np.linspace(0, 1, 51)[:, None]
    straight = np.hstack([2.5 * t, 0 * t, 0 * t])  # 2.5 m ahead: the longest
    curve = np.hstack([np.sin(2 * t), 1 - np.cos(2 * t), 2 * t])  # a 2 rad arc of radius 1
    sideways = np.hstack([0 * t, 1.5 * t, np.pi / 2 * t])  # ends 1.5 m to the left
    masks = cases.case_masks(
        _pred([straight, curve, sideways], ["forward", "follow_corridor", "take_opening"], [0, 1, 5])
    )
    assert masks["curved"].tolist() == [False, True, True]
    assert masks["goal_misalignment"].tolist() == [False, True, True]
    assert masks["corridor"].tolist() == [False, True, True]
    assert masks["cluttered"].tolist() == [False, False, True]
    assert masks["long_horizon"].tolist() == [True, False, False]  # the longest quarter
