"""Closed-loop (receding-horizon) evaluation.

Observe, plan, execute the first ``evaluate.replan_every`` steps, then observe again
with ``sim.sensors``: a fresh depth image at the new pose and the LiDAR history of the
last 51 poses (the scans rendered along the executed steps appended to the approach
scans); repeat until the ground-truth number of steps is executed. With a guard, every
plan is screened by the safety filter before its first steps are executed, against the
scans the robot holds at that moment.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor

from zstl import keys, names
from zstl.config import CameraConfig, DataConfig, EvaluateConfig, LidarConfig
from zstl.data import scene_at
from zstl.evaluation.guards import Guard
from zstl.evaluation.trajectory import Scored, aggregate, score
from zstl.kinematics import execute
from zstl.policy import Observation, Policy, expert_policy, model_policy, num_samples, subset, to_tensor
from zstl.sim.scene import Scene
from zstl.sim.sensors import depth_image, lidar_scans


class _Robot:
    """One sample's robot in closed loop: its scene, the poses it went through and the scans taken there.

    It keeps its scans as a real robot keeps its scan buffer: starting from the stored
    approach scans, each executed pose adds the ``lidar_scans`` rendered at it.
    """

    def __init__(self, scene: Scene, poses: np.ndarray, scans: np.ndarray) -> None:
        self.scene, self.poses, self.scans = scene, np.asarray(poses, dtype=np.float64), np.asarray(scans)

    def observe(self, camera: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
        """A fresh depth image at the current pose and the latest 51 scans (the LiDAR history)."""
        return depth_image(self.scene, self.poses[-1], camera), self.scans[-keys.NUM_SCANS :]

    def move(self, poses: np.ndarray, lidar: LidarConfig) -> None:
        self.poses = np.concatenate([self.poses, poses])
        self.scans = np.concatenate([self.scans, lidar_scans(self.scene, poses, lidar.num_rays, lidar.max_range)])


@dataclass(frozen=True)
class Executed:
    """What N robots executed in closed loop."""

    mu: Tensor  # (N, T, 3) the executed commands, each from the plan made before it
    log_var: Tensor  # (N, T, 3) their plans' log-variances
    filtered: np.ndarray  # (N,) float 0/1: some executed plan was not the planner's mu
    fallback: np.ndarray  # (N,) float 0/1: the filter's fallback fired at some replan
    fallback_replans: int  # replans at which it fired, over all robots
    replans: int  # plans made, over all robots


def _observe(robots: list[_Robot], rows: np.ndarray, t: int, data: Mapping[str, Any], camera: CameraConfig) -> Observation:
    views = [robots[i].observe(camera) for i in rows]
    return Observation(
        rows=rows,
        steps=np.full(len(rows), t),
        instruction=[str(data[keys.INSTRUCTION][i]) for i in rows],
        depth=np.stack([v[0] for v in views]),
        lidar=np.stack([v[1] for v in views]),
    )


def closed_loop(
    policy: Policy,
    data: Mapping[str, Any],
    world: DataConfig,
    lidar: LidarConfig,
    replan_every: int,
    batch_size: int,
    guard: Guard | None = None,
) -> Executed:
    """Receding-horizon execution of N samples.

    Every sample replans at steps 0, k, 2k, ... (k = ``replan_every``) from a fresh
    observation until its ground-truth number of valid steps is executed; each
    executed step keeps the command and log-variance of the plan it came from, so
    ``score`` applies unchanged. A ``guard`` screens each plan for its remaining steps.
    """
    n, horizon = num_samples(data), data[keys.ACTIONS].shape[1]
    total = data[keys.MASK].sum(axis=1).round().astype(int)
    robots = [
        _Robot(scene_at(data, i, world.arena_size), data[keys.APPROACH_POSES][i], data[keys.LIDAR_HISTORY][i])
        for i in range(n)
    ]
    mu_exec, log_var_exec = (torch.zeros(n, horizon, 3, dtype=torch.float64) for _ in range(2))
    filtered, fallback, fallback_replans, replans = np.zeros(n), np.zeros(n), 0, 0
    for t in range(0, horizon, replan_every):
        k = min(replan_every, horizon - t)
        active = np.flatnonzero(total > t)
        for a in range(0, len(active), batch_size):
            rows = active[a : a + batch_size]
            mu, log_var = policy(_observe(robots, rows, t, data, world.camera))
            here = to_tensor(np.stack([robots[i].poses[-1] for i in rows]))
            if guard is not None:
                remaining = torch.as_tensor(total[rows] - t)[:, None] > torch.arange(horizon)[None, :]  # (B, T)
                scans = np.stack([robots[i].scans[-keys.NUM_SCANS :] for i in rows])
                scan_poses = np.stack([robots[i].poses[-keys.NUM_SCANS :] for i in rows])
                screened = guard(rows, mu, log_var, here, scans, scan_poses, remaining.to(mu.dtype))
                mu = screened.commands
                filtered[rows] = np.maximum(filtered[rows], screened.filtered.numpy())
                fallback[rows] = np.maximum(fallback[rows], screened.fallback.numpy())
                fallback_replans += int(screened.fallback.sum())
            replans += len(rows)
            mu_exec[rows, t : t + k], log_var_exec[rows, t : t + k] = mu[:, :k], log_var[:, :k]
            poses = execute(mu[:, :k], here, world)
            for j, i in enumerate(rows):
                robots[i].move(poses[j, 1:].numpy(), lidar)
    return Executed(mu_exec, log_var_exec, filtered, fallback, fallback_replans, replans)


def closed_loop_rows(n: int, count: int) -> np.ndarray:
    """``count`` rows evenly spaced over ``range(n)`` (all of them when ``count >= n``)."""
    return (
        np.unique(np.round(np.linspace(0, n - 1, min(count, n))).astype(int)) if count and n else np.zeros(0, dtype=int)
    )


def evaluate_closed_loop(
    model: torch.nn.Module,
    data: Mapping[str, Any],
    rows: np.ndarray,
    open_loop: Scored,
    guards: Mapping[str, Guard],
    world: DataConfig,
    lidar: LidarConfig,
    cfg: EvaluateConfig,
    expert: bool = True,
) -> dict[str, Any]:
    """The model (bare and through each guard, built for ``subset(data, rows)``) and, with ``expert``,
    the replayed expert in closed loop on the rows ``rows``, beside the model's open loop there."""
    part = subset(data, rows)
    runs = {names.MODEL: (model_policy(model), None)}
    if expert:
        runs[names.EXPERT] = (expert_policy(part), None)
    runs.update({row: (model_policy(model), guard) for row, guard in guards.items()})
    results = {}
    for name, (policy, guard) in runs.items():
        executed = closed_loop(policy, part, world, lidar, cfg.replan_every, cfg.batch_size, guard)
        per_sample = score(part, executed.mu, executed.log_var, world, cfg)[0]
        if guard is not None:
            per_sample.update(filtered=executed.filtered, fallback=executed.fallback)
        results[name] = aggregate(per_sample, part[keys.CATEGORY])
        if guard is not None:
            results[name][names.OVERALL]["fallback_replans_pct"] = 100.0 * executed.fallback_replans / max(executed.replans, 1)
    results[names.MODEL_OPEN_LOOP] = aggregate(
        {k: v[rows] for k, v in open_loop.per_sample.items()}, part[keys.CATEGORY]
    )
    return results
