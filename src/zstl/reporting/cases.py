"""Which test samples the galleries show: the paper's case selections and picks spread by error.

Figs. 7-11 show corridor, long-horizon, cluttered, goal-misalignment and curved cases;
``case_masks`` says which samples belong to each, from the expert's path and the scene
alone, and ``spread_by_error`` picks the best, median and worst of them.
"""

from __future__ import annotations

import json
from typing import Mapping

import numpy as np

from zstl.sim.kinematics import wrap_angle

CASES = {  # figure number -> (case, title)
    7: ("corridor", "Corridor cases (follow_corridor, take_opening)"),
    8: ("long_horizon", "Long-horizon cases (longest quarter of expert paths)"),
    9: ("cluttered", "Cluttered cases (most obstacles)"),
    10: ("goal_misalignment", "Goal misalignment (goal more than 45 deg off the start heading)"),
    11: ("curved", "Curved cases (expert turns by more than 1 rad while driving over 1 m)"),
}


def spread_by_error(fpe: np.ndarray, candidates: np.ndarray, k: int) -> list[int]:
    """``k`` candidates at evenly spaced ranks of final position error: best, ..., median, ..., worst."""
    ordered = candidates[np.argsort(fpe[candidates], kind="stable")]
    if len(ordered) == 0:
        return []
    picks = np.unique(np.round(np.linspace(0, len(ordered) - 1, min(k, len(ordered)))).astype(int))
    return [int(ordered[p]) for p in picks]


def case_masks(pred: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Boolean (N,) membership of each gallery case, from the expert's path and the scene."""
    poses, mask = pred["expert_poses"], pred["mask"]
    steps = np.linalg.norm(np.diff(poses[..., :2], axis=1), axis=-1) * mask  # (N, T)
    length = steps.sum(axis=1)
    turning = (np.abs(np.diff(poses[..., 2], axis=1)) * mask).sum(axis=1)
    goal = poses[:, -1, :2] - poses[:, 0, :2]
    bearing = np.abs(wrap_angle(np.arctan2(goal[:, 1], goal[:, 0]) - poses[:, 0, 2]))
    obstacles = np.array([len(s["boxes"]) + len(s["circles"]) for s in map(json.loads, pred["scene"])])
    return {
        "corridor": np.isin(pred["category"], ("follow_corridor", "take_opening")),
        "long_horizon": (length > 0) & (length >= np.quantile(length, 0.75)),
        "cluttered": obstacles >= max(np.quantile(obstacles, 0.75), 1),
        "goal_misalignment": (bearing > np.radians(45)) & (np.linalg.norm(goal, axis=1) > 0.3),
        "curved": (turning > 1.0) & (length > 1.0),
    }
