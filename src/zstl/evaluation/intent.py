"""Intent success of the perception categories: the task checked from the scene and the executed path.

Pose success asks the final pose to be within a few centimetres and degrees of the
expert's; it cannot tell a plan that does the right thing imprecisely from one that does
the wrong thing. Intent success asks whether the executed path did what the instruction
says, from the scene's geometry and free-cell grid, the start pose and the task
parameters, the way the rule-based experts of ``zstl.sim.tasks`` plan it. ``h`` is the
unit vector of the start heading, ``n`` its left normal, ``p`` the final executed
position, ``r`` ``world.robot_radius``.

Every category asks first that the executed path be **collision-free**, as the
evaluator scores it: ``collision_free(path_clearance(poses), r)`` with the path checked at
``world.collision_substeps`` points per step. Then:

* ``take_opening`` (``{"side": ...}``): the junction cell and the side branch are
  recomputed as ``_expert_opening`` finds them. From the start cell
  (``scene.cell_of(start)``) and the grid direction ``d`` nearest to the start heading,
  with ``turn`` the side's direction (``_left_of`` / ``_right_of``), the start cell must
  not already open to that side; the junction is the first cell stepping along ``d``
  while free whose ``turn`` neighbour is free, and the branch is the cells reached from
  the junction by stepping along ``turn`` while free, the junction excluded. The robot
  must have moved (``|p - start| >= MIN_DISPLACEMENT_M``) and ``p`` must lie in a branch
  cell. No branch (a start that already opens to the side, or no opening ahead) fails.
  The expert's ``MAX_OPENING_DISTANCE`` is a limit of its horizon, not of the opening, and
  is not applied.
* ``go_around`` (``{}``): the obstacle is the scene's last circle ``(c, rc)``. The robot
  must have moved, ``p`` must be beyond the obstacle, ``(p - start) . h > (c - start) . h
  + rc + r``, and within the expert's corridor, ``|(p - p_expert) . n| <=
  GO_AROUND_CORRIDOR_M``. Passing on either side counts; the collision check keeps the
  path clear of the obstacle.
* ``follow_corridor`` (``{}``): every executed position, the ``collision_substeps``
  points of each step included, lies in a free cell of the grid (a position off the grid
  is not free); the robot must have moved, and ``p`` lies in the same cell as the expert's
  final position.
* ``approach`` (``{"target": ...}``): the robot stops facing the target within the
  approach band. The final heading is within ``APPROACH_HEADING_DEG`` of the start
  heading; the free range straight ahead of the final pose (``raycast`` along the final
  heading, as ``_range_ahead`` casts it, up to the arena's diagonal) minus ``r`` is within
  ``world.approach_clearance +- APPROACH_BAND_M``; and the robot drove toward the target at
  least ``APPROACH_PROGRESS`` of the expert's travel: ``(p - start) . h >=
  APPROACH_PROGRESS * (p_expert - start) . h``. The expert starts at least 0.3 m short of
  the band's centre, twice the band's half-width, so a robot standing still is outside
  the band; the progress check also rejects a band reached in front of something nearer
  than the target, within the heading tolerance.
  Which primitive the final ray hits is not checked.

A robot standing still fails every category. ``take_opening``, ``go_around`` and
``follow_corridor`` ask for ``MIN_DISPLACEMENT_M`` of displacement, and ``approach`` for
progress toward the target; the positions alone already reject it for ``take_opening`` (the
branch never holds the start cell, from which the junction is at least one cell ahead) and
``go_around`` (beyond the obstacle is ahead of the start), and for ``follow_corridor``
wherever the expert left its start cell, as the generated experts do (their corridor path
ends at a cell centre past the start cell). Intent is defined only for
``PERCEPTION_CATEGORIES``: ``intent_success`` raises ``ValueError`` for the others, and
``intent_rates`` gives them NaN.
"""

from __future__ import annotations

import json
import math
from typing import Any, Callable, Mapping

import numpy as np
import torch

from zstl.config import WorldConfig
from zstl.schema import keys
from zstl.sim.geometry import collision_free, path_clearance
from zstl.sim.instructions import PERCEPTION_CATEGORIES
from zstl.sim.kinematics import interpolate_positions, wrap_angle
from zstl.sim.scene import Scene
from zstl.sim.stored import scene_at
from zstl.sim.tasks import _DIR_HEADING, _DIRS, _is_free, _left_of, _range_ahead, _right_of

GO_AROUND_CORRIDOR_M = 0.5  # m, lateral distance of the final position from the expert's
APPROACH_HEADING_DEG = 15.0  # deg, final heading's deviation from the start heading
APPROACH_BAND_M = 0.15  # m, half-width of the stopping band around ``world.approach_clearance``
APPROACH_PROGRESS = 0.5  # fraction of the expert's travel toward the target
MIN_DISPLACEMENT_M = 0.3  # m from the start: the robot moved

Cell = tuple[int, int]


def _heading(theta: float) -> tuple[np.ndarray, np.ndarray]:
    """The unit vector (2,) of heading ``theta`` and its left normal (2,)."""
    h = np.array([math.cos(theta), math.sin(theta)])
    return h, np.array([-h[1], h[0]])


def path_collision_free(scene: Scene, poses: np.ndarray, world: WorldConfig) -> bool:
    """Whether the robot disc on the swept path of ``poses`` (M + 1, 3) stays clear, as the evaluator checks."""
    path = torch.as_tensor(poses, dtype=torch.float64)[None]  # (1, M + 1, 3)
    clearance = path_clearance(path, scene.batch, world.collision_substeps)
    return bool(collision_free(clearance, world.robot_radius)[0])


def moved(start: np.ndarray, poses: np.ndarray) -> bool:
    """Whether the final position of ``poses`` (M + 1, 3) is ``MIN_DISPLACEMENT_M`` from ``start`` (3,)."""
    return bool(np.linalg.norm(poses[-1, :2] - start[:2]) >= MIN_DISPLACEMENT_M)


def grid_cells(scene: Scene, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (row, col) cells (P, 2) of positions ``xy`` (P, 2), as ``Scene.cell_of`` finds each,
    and whether each position lies on the grid (P,) bool."""
    xy, half, n = np.asarray(xy), scene.arena_size / 2, scene.free.shape[0]
    on_grid = np.all((-half <= xy) & (xy < half), axis=-1)
    col, row = np.floor((xy + half) / scene.cell_size).astype(int).T
    return np.stack([np.clip(row, 0, n - 1), np.clip(col, 0, n - 1)], axis=-1), on_grid


def grid_cell(scene: Scene, xy: np.ndarray) -> Cell | None:
    """The (row, col) cell holding ``xy`` (2,), None off the grid (``Scene.cell_of`` clips instead)."""
    cells, on_grid = grid_cells(scene, np.asarray(xy)[None])
    return (int(cells[0, 0]), int(cells[0, 1])) if on_grid[0] else None


def grid_direction(theta: float) -> Cell:
    """The grid direction (d_row, d_col) of ``_DIRS`` nearest to heading ``theta``."""
    return max(_DIRS, key=lambda d: math.cos(theta - _DIR_HEADING[d]))


def opening_branch(scene: Scene, start: np.ndarray, side: str) -> list[Cell] | None:
    """The free cells of the side branch ``_expert_opening`` turns into from ``start`` (3,), the
    junction excluded; None if the start cell already opens to ``side`` or no opening is ahead."""
    (row, col), d = scene.cell_of(start[:2]), grid_direction(float(start[2]))
    turn = _left_of(d) if side == "left" else _right_of(d)
    if _is_free(scene, row + turn[0], col + turn[1]):
        return None
    while not _is_free(scene, row + turn[0], col + turn[1]):
        row, col = row + d[0], col + d[1]
        if not _is_free(scene, row, col):
            return None
    branch = []
    while _is_free(scene, row + turn[0], col + turn[1]):
        row, col = row + turn[0], col + turn[1]
        branch.append((row, col))
    return branch


def _take_opening(
    scene: Scene, start: np.ndarray, task: dict, poses: np.ndarray, expert: np.ndarray, world: WorldConfig
) -> bool:
    branch = opening_branch(scene, start, str(task["side"]))
    return branch is not None and moved(start, poses) and grid_cell(scene, poses[-1, :2]) in branch


def _go_around(
    scene: Scene, start: np.ndarray, task: dict, poses: np.ndarray, expert: np.ndarray, world: WorldConfig
) -> bool:
    if len(scene.circles) == 0:
        return False
    center, radius = scene.circles[-1, :2], float(scene.circles[-1, 2])
    h, n = _heading(float(start[2]))
    beyond = (poses[-1, :2] - start[:2]) @ h > (center - start[:2]) @ h + radius + world.robot_radius
    in_corridor = abs((poses[-1, :2] - expert[-1, :2]) @ n) <= GO_AROUND_CORRIDOR_M
    return moved(start, poses) and bool(beyond and in_corridor)


def _follow_corridor(
    scene: Scene, start: np.ndarray, task: dict, poses: np.ndarray, expert: np.ndarray, world: WorldConfig
) -> bool:
    path = torch.as_tensor(poses, dtype=torch.float64)
    positions = interpolate_positions(path, world.collision_substeps).numpy()  # (M * substeps + 1, 2)
    cells, on_grid = grid_cells(scene, positions)  # (M * substeps + 1, 2), (M * substeps + 1,)
    in_free = bool(on_grid.all() and scene.free[cells[:, 0], cells[:, 1]].all())
    return in_free and moved(start, poses) and tuple(int(c) for c in cells[-1]) == grid_cell(scene, expert[-1, :2])


def _approach(
    scene: Scene, start: np.ndarray, task: dict, poses: np.ndarray, expert: np.ndarray, world: WorldConfig
) -> bool:
    final = poses[-1]
    facing = abs(wrap_angle(float(final[2] - start[2]))) <= math.radians(APPROACH_HEADING_DEG)
    ahead, _ = _range_ahead(scene, final, scene.arena_size * math.sqrt(2.0))
    in_band = abs(ahead - world.robot_radius - world.approach_clearance) <= APPROACH_BAND_M
    h, _ = _heading(float(start[2]))
    progress = (final[:2] - start[:2]) @ h >= APPROACH_PROGRESS * ((expert[-1, :2] - start[:2]) @ h)
    return bool(facing and in_band and progress)


# (scene, start (3,), task, executed poses (M + 1, 3), expert poses (K + 1, 3), world) -> success
Check = Callable[[Scene, np.ndarray, dict, np.ndarray, np.ndarray, WorldConfig], bool]
_CHECKS: dict[str, Check] = {
    "take_opening": _take_opening,
    "go_around": _go_around,
    "follow_corridor": _follow_corridor,
    "approach": _approach,
}


def intent_success(
    category: str,
    scene: Scene,
    start: np.ndarray,
    task: dict,
    poses: np.ndarray,
    expert_poses: np.ndarray,
    world: WorldConfig,
    clear: bool | None = None,
) -> bool:
    """Whether executed ``poses`` (M + 1, 3) from ``start`` (3,) do the task of a perception category.

    Args:
        task: the sample's task parameters (``keys.TASK_PARAMS``, decoded).
        expert_poses: (K + 1, 3) the expert's rollout from ``start``; its last pose is where it ends.
        clear: ``path_collision_free(scene, poses, world)`` where the caller has it already.

    Raises:
        ValueError: ``category`` is not one of ``PERCEPTION_CATEGORIES``.
    """
    if category not in _CHECKS:
        raise ValueError(f"intent is defined only for {PERCEPTION_CATEGORIES}, not {category!r}")
    start, poses, expert_poses = (np.asarray(a, dtype=np.float64) for a in (start, poses, expert_poses))
    check = _CHECKS[category]
    clear = path_collision_free(scene, poses, world) if clear is None else clear
    return bool(clear) and check(scene, start, task, poses, expert_poses, world)


def intent_rates(
    data: Mapping[str, Any], poses: np.ndarray, world: WorldConfig, clear: np.ndarray | None = None
) -> np.ndarray:
    """Per-sample intent success (N,): 1.0 / 0.0 for perception samples, NaN for the others.

    Args:
        data: loaded columns (``zstl.data.reader.load``): category, task parameters (JSON),
            start, expert poses ((N, K + 1, 3) or flattened (N, 3 (K + 1))) and the scenes.
        poses: (N, M + 1, 3) executed poses.
        clear: (N,) bool, whether each path is collision-free (``path_collision_free``), where
            the caller has scored it already; computed per sample otherwise.
    """
    categories = np.asarray(data[keys.CATEGORY])
    expert = np.asarray(data[keys.EXPERT_POSES]).reshape(len(categories), -1, 3)  # (N, K + 1, 3)
    poses = np.asarray(poses)
    columns = dict(data)
    rates = np.full(len(categories), np.nan)
    for i in np.flatnonzero(np.isin(categories, PERCEPTION_CATEGORIES)):
        scene = scene_at(columns, int(i), world.arena_size)
        task = json.loads(data[keys.TASK_PARAMS][i])
        known = None if clear is None else bool(clear[i])
        success = intent_success(str(categories[i]), scene, data[keys.START][i], task, poses[i], expert[i], world, known)
        rates[i] = float(success)
    return rates
