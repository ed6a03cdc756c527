"""Mid-task training views: a task seen from part-way along its expert's path.

A robot that replans (closed loop, or serving that re-plans as it drives) observes its
task again after some steps. The stored samples hold only the observation at the start,
so a planner trained on them restarts the task at every replan. A mid-task view of a
sample is the same scene and instruction observed from the expert's pose after ``k`` of
its ``L`` steps (``1 <= k < L``, drawn once per sample from the seed), with the
expert's remaining ``L - k`` steps as the target:

* depth: rendered at that pose (``sim.sensors.depth_image``);
* LiDAR: with ``lidar.context: history``, the 51 scans that end there, from the stored
  approach and expert scans (``lidar_history`` then ``lidar_future``), exactly those the
  robot would hold; with ``future``, the scans along the rest of the expert's path from
  there, the last one repeated (the expert stays put after its end);
* commands, mask and expert poses: shifted by ``k`` steps, padded as stored samples are
  (zero commands, mask 0, the last pose repeated); the start is the expert's pose ``k``.

Which rows get views is ``trajectory.mid_task_categories`` (``VIEWED``):

* ``perception``: the ``PERCEPTION_CATEGORIES``, whose goal is in the scene (the opening,
  the obstacle, the corridor, the thing ahead), so what remains is what the robot senses
  from there;
* ``all``: the word-determined categories too. Their goal is not in the scene, but the
  LiDAR history is: part-way through "go forward 2 m" its last ``k`` scans were taken
  along the task's own motion (full speed straight ahead, a turn on the spot, a drive
  backwards) and the earlier ones along the approach (``sim.tasks.approach_path``: forward
  at 0.4-0.9 of full speed, curving), so how far the task has come is in what the robot
  holds wherever the two motions differ.

``BatchLoader(views=..., view_prob=p)`` shows each row's view instead of the row, with
probability ``p`` per epoch, so an epoch keeps its length.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from zstl.config import CameraConfig, Params, WorldConfig
from zstl.data.reader import load
from zstl.schema import keys
from zstl.sim.instructions import CATEGORIES, PERCEPTION_CATEGORIES
from zstl.sim.sensors import depth_image
from zstl.sim.stored import scene_at
from zstl.training.batches import SplitData

_SCENE_COLUMNS = (keys.FAMILY, *keys.PRIMITIVE_WIDTHS, keys.WALL_BOXES, keys.FREE_CELLS)


@dataclass(frozen=True)
class MidTaskViews:
    """A split with its mid-task views appended (rows N..N+M-1) and where each base row's view is."""

    data: SplitData  # N + M rows
    views: Tensor  # (N,) long: the row of base row i's view, -1 where it has none


VIEWED = {"perception": PERCEPTION_CATEGORIES, "all": CATEGORIES}  # trajectory.mid_task_categories -> categories


def view_steps(mask: np.ndarray, categories: list[str], seed: int, viewed: str = "perception") -> np.ndarray:
    """(N,) the step ``k`` each row is viewed from: uniform over ``1..L-1`` for rows of the
    ``VIEWED[viewed]`` categories with ``L >= 2`` valid steps, 0 (no view) for the others.
    ``mask`` is (N, T) 0/1. A row's ``k`` does not depend on ``viewed``."""
    lengths = mask.sum(axis=1).astype(np.int64)  # (N,)
    u = np.random.default_rng([seed, 0x6D6964]).random(len(lengths))  # one draw per row, whether used or not
    steps = 1 + np.floor(u * np.maximum(lengths - 1, 0)).astype(np.int64)
    chosen = np.isin(categories, VIEWED[viewed]) & (lengths >= 2)
    return np.where(chosen, steps, 0)


def _shift(x: Tensor, k: int, fill: Tensor) -> Tensor:
    """(T, ...) -> (T, ...): x[k:] followed by ``k`` copies of ``fill``."""
    return torch.cat([x[k:], fill.expand(k, *x.shape[1:])])


def _view_scans(lidar: Tensor, future: np.ndarray | None, k: int) -> Tensor:
    """(51, 360) the context scans ``k`` steps on: ``lidar`` is the row's history scans and
    ``future`` (51, 360) its expert-path scans, or ``lidar`` is the expert-path scans (``future`` None)."""
    if future is None:
        return _shift(lidar, k, lidar[-1])
    scans = torch.cat([lidar, torch.tensor(future[1:])])  # (101, 360): approach, start, 50 expert steps
    return scans[k : k + keys.NUM_SCANS]


def _view_rows(
    data: SplitData, rows: np.ndarray, steps: np.ndarray, future: np.ndarray | None, scenes: dict, camera: CameraConfig, arena: float
) -> dict:
    """The view rows' tensors: source ``rows`` viewed after ``steps``; ``future`` (N, 51, 360) the
    expert-path scans when ``data.lidar`` holds the history scans, else None."""
    depth, lidar, actions, mask, start, poses = [], [], [], [], [], []
    for i, k in zip(rows.tolist(), steps.tolist()):
        pose = data.expert_poses[i, k]  # (3,)
        depth.append(torch.from_numpy(depth_image(scene_at(scenes, i, arena), pose.double().numpy(), camera)))
        lidar.append(_view_scans(data.lidar[i], None if future is None else future[i], k))
        actions.append(_shift(data.actions[i], k, torch.zeros(3)))
        mask.append(_shift(data.mask[i], k, torch.zeros(())))
        start.append(pose)
        poses.append(_shift(data.expert_poses[i], k, data.expert_poses[i, -1]))
    return {
        "depth": torch.stack(depth).unsqueeze(1),
        "lidar": torch.stack(lidar),
        "actions": torch.stack(actions),
        "mask": torch.stack(mask),
        "start": torch.stack(start),
        "expert_poses": torch.stack(poses),
    }


def with_mid_task_views(
    data: SplitData, path: Path, world: WorldConfig, lidar_context: str, seed: int, viewed: str = "perception"
) -> MidTaskViews:
    """``data`` (a split read from ``path`` with ``lidar_context``) with one mid-task view of each
    row of the ``viewed`` categories appended (``view_steps``). Rendering is deterministic, so
    the same split and seed give the same views."""
    if data.depth is None:
        raise ValueError("mid-task views render depth images: add them before caching depth features")
    history = lidar_context == "history"
    raw = load(path, columns=[*([keys.LIDAR_FUTURE] if history else []), *_SCENE_COLUMNS])
    steps = view_steps(data.mask.numpy(), [CATEGORIES[c] for c in data.category_id.tolist()], seed, viewed)
    rows = np.flatnonzero(steps)
    future = raw[keys.LIDAR_FUTURE] if history else None
    extra = _view_rows(data, rows, steps[rows], future, raw, world.camera, world.arena_size)
    source = torch.from_numpy(rows)
    n = len(data)
    views = torch.full((n,), -1, dtype=torch.long)
    views[source] = n + torch.arange(len(rows))
    every = torch.cat([torch.arange(n), source])
    extended = dataclasses.replace(
        data,
        sample_id=data.sample_id + [f"{data.sample_id[i]}@{k}" for i, k in zip(rows.tolist(), steps[rows].tolist())],
        instruction=data.instruction + [data.instruction[i] for i in rows.tolist()],
        depth=torch.cat([data.depth, extra["depth"]]),
        lidar=torch.cat([data.lidar, extra["lidar"]]),
        actions=torch.cat([data.actions, extra["actions"]]),
        mask=torch.cat([data.mask, extra["mask"]]),
        start=torch.cat([data.start, extra["start"]]),
        expert_poses=torch.cat([data.expert_poses, extra["expert_poses"]]),
        category_id=data.category_id[every],
        group=data.group[every],
        scene=data.scene.index(every),
    )
    return MidTaskViews(extended, views)


def training_views(data: SplitData, path: Path, params: Params) -> MidTaskViews | None:
    """The views the train-trajectory stage trains on: ``with_mid_task_views`` of the training split
    ``data`` (read from ``path``) with ``params``' LiDAR context, training seed and
    ``trajectory.mid_task_categories``; None when ``trajectory.mid_task`` is 0 (no views)."""
    cfg = params.trajectory
    if not cfg.mid_task:
        return None
    seed = cfg.training_seed(params.seed)
    return with_mid_task_views(data, path, params.world, params.lidar.context, seed, cfg.mid_task_categories)
