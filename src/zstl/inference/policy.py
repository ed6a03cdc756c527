"""Policies: what a robot senses, and the functions that turn it into a Gaussian plan.

A *policy* maps an ``Observation`` (what the robot senses at its pose, and how many
steps it has executed since the start pose) to a ``Plan``: a Gaussian per step
``(mu, log_var)`` of shape (B, T, 3) and the number of steps to execute (B,). The trained trajectory model, the expert (its own commands replayed)
and the blind baseline (the training experts' mean commands per category and
parameters, ignoring perception) are all policies; the evaluator, ``zstl predict``
and the safety filter use them alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from zstl.schema import keys
from zstl.config import CameraConfig, LidarConfig
from zstl.sim.execution import Plan, full_length
from zstl.models.trajectory import LOG_VAR_MAX, LOG_VAR_MIN
from zstl.sim.scene import Scene
from zstl.sim.sensors import depth_image, lidar_scans


def to_tensor(x: Any, dtype: torch.dtype = torch.float64) -> Tensor:
    """A copy as a tensor (the dataset's arrays are read-only Arrow buffers)."""
    return torch.tensor(np.asarray(x), dtype=dtype)


def subset(data: Mapping[str, Any], rows: Sequence[int]) -> dict[str, Any]:
    """The rows ``rows`` of a loaded dataset (arrays and per-sample lists alike)."""
    idx = np.asarray(rows, dtype=int)
    return {k: (v[idx] if isinstance(v, np.ndarray) else [v[i] for i in idx]) for k, v in data.items()}


def num_samples(data: Mapping[str, Any]) -> int:
    return len(data[keys.SAMPLE_ID])


@dataclass(frozen=True)
class Observation:
    """What a policy sees for a batch of B samples."""

    rows: np.ndarray  # (B,) rows of the dataset
    steps: np.ndarray  # (B,) steps executed since the start pose (0 in open loop)
    instruction: list[str]
    depth: np.ndarray  # (B, H, W) in [0, 1]
    lidar: np.ndarray  # (B, 51, R) in [-1, 1]
    depth_features: Tensor | None = None  # (B, 512, 7, 7) the depth backbone's feature maps of ``depth``, when already computed


Policy = Callable[[Observation], Plan]  # mu, log_var float64


def stored_observation(
    data: Mapping[str, Any], rows: np.ndarray, lidar_context: str, depth_features: Tensor | None = None
) -> Observation:
    """The dataset's own sensors at the start pose; ``lidar_context`` picks the history or future scans.
    ``depth_features`` (N, 512, 7, 7), where given, are the depth backbone's feature maps of the set's rows."""
    return Observation(
        rows=rows,
        steps=np.zeros(len(rows), dtype=int),
        instruction=[str(s) for s in data[keys.INSTRUCTION][rows]],
        depth=data[keys.DEPTH][rows],
        lidar=data[keys.LIDAR_COLUMN[lidar_context]][rows],
        depth_features=None if depth_features is None else depth_features[torch.as_tensor(rows)],
    )


def history_poses(trail: np.ndarray) -> np.ndarray:
    """The 51 poses (51, 3) the LiDAR history of ``trail`` (P, 3) is taken at: its last 51, the
    first repeated in front of a shorter trail (the robot stood still before it)."""
    history = trail[-keys.NUM_SCANS :]
    if len(history) < keys.NUM_SCANS:
        history = np.concatenate([np.repeat(history[:1], keys.NUM_SCANS - len(history), axis=0), history])
    return history


def sense(scene: Scene, trail: np.ndarray, camera: CameraConfig, lidar: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Render from scratch the depth image at the last pose of ``trail`` (P, 3) and the LiDAR
    history along its last 51 poses, as the generator does.

    Returns:
        depth (H, W), scans (51, R): the same layout as the dataset's ``lidar_history``.
    """
    scans = lidar_scans(scene, history_poses(trail), lidar.num_rays, lidar.max_range)
    return depth_image(scene, trail[-1], camera), scans


def model_batch(obs: Observation) -> dict[str, Any]:
    """The trajectory model's input batch of ``obs``: instructions, depth (B, 1, H, W), LiDAR (B, 51, R),
    and the depth feature maps where ``obs`` has them (the model then skips its backbone)."""
    batch = {
        "instruction": obs.instruction,
        "depth": to_tensor(obs.depth, torch.float32).unsqueeze(1),
        "lidar": to_tensor(obs.lidar, torch.float32),
    }
    if obs.depth_features is not None:
        batch["depth_features"] = obs.depth_features
    return batch


def model_policy(model: torch.nn.Module) -> Policy:
    """The trajectory model as a policy: depth, LiDAR and text in, its plan out, on CPU."""
    model.eval()

    def plan(obs: Observation) -> Plan:
        with torch.inference_mode():
            mu, log_var, stop = model.plan(model_batch(obs))
        return Plan(mu.double(), log_var.double(), stop)

    return plan


def replay_policy(mu: np.ndarray, log_var: np.ndarray) -> Policy:
    """A fixed plan per dataset row (N, T, 3), advanced by the steps already executed; it runs all
    its steps (padded with zero commands), so it stops where its commands stand still."""

    def plan(obs: Observation) -> Plan:
        advanced = to_tensor(_advance(mu[obs.rows], obs.steps))
        return Plan(advanced, to_tensor(_advance(log_var[obs.rows], obs.steps)), full_length(advanced))

    return plan


def _advance(plans: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Drop the first ``steps[i]`` steps of plan i (B, T, 3) and zero-pad at the end."""
    out = np.zeros_like(plans)
    horizon = plans.shape[1]
    for i, s in enumerate(steps):
        out[i, : horizon - s] = plans[i, s:]
    return out


def expert_policy(data: Mapping[str, Any]) -> Policy:
    """The expert's own commands, zero-padded after its last step, with the smallest sigma the model can express."""
    actions = np.asarray(data[keys.ACTIONS], dtype=np.float64)
    return replay_policy(actions, np.full_like(actions, LOG_VAR_MIN))


def blind_plans(train: Mapping[str, Any], data: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and log-variance (N, T, 3) of the training experts' 50-step commands per category and
    parameters, the zero-padded steps after each expert's end included.

    A (category, parameters) pair absent from the training set falls back to the
    category's mean, and one seen once takes the category's variance; a category
    absent altogether falls back to standing still with sigma 1.
    """
    actions = np.asarray(train[keys.ACTIONS], dtype=np.float64)
    by_task = _group_rows([f"{c}|{p}" for c, p in zip(train[keys.CATEGORY], train[keys.TASK_PARAMS])])
    by_category = _group_rows(list(train[keys.CATEGORY]))
    n, shape = num_samples(data), actions.shape[1:]
    mu, log_var = np.zeros((n, *shape)), np.zeros((n, *shape))
    for i, (category, task) in enumerate(zip(data[keys.CATEGORY], data[keys.TASK_PARAMS])):
        same_category = by_category.get(category)
        rows = by_task.get(f"{category}|{task}", same_category)
        if rows is None:
            continue
        spread = rows if len(rows) > 1 else same_category  # one sample has no variance
        mu[i] = actions[rows].mean(axis=0)
        log_var[i] = np.clip(np.log(actions[spread].var(axis=0) + 1e-12), LOG_VAR_MIN, LOG_VAR_MAX)
    return mu, log_var


def _group_rows(labels: Sequence[str]) -> dict[str, np.ndarray]:
    names, inverse = np.unique(np.asarray(labels), return_inverse=True)
    return {str(name): np.flatnonzero(inverse == k) for k, name in enumerate(names)}


def blind_policy(train: Mapping[str, Any], data: Mapping[str, Any]) -> Policy:
    return replay_policy(*blind_plans(train, data))
