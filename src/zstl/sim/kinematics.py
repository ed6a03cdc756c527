"""Planar unicycle kinematics: THE rollout used by the simulator, the losses and the evaluator.

Commands are normalised ``[v, 0, omega]`` in [-1, 1]^3; the physical speeds are
``v * v_max`` (m/s) and ``omega * w_max`` (rad/s). One explicit Euler step is

    x += v cos(theta) dt,   y += v sin(theta) dt,   theta += omega dt

so within a step the robot moves on a straight segment at the step's start heading.
The rollout is written with cumulative sums: batched, loop-free and differentiable.
Headings are not wrapped by the rollout; ``wrap_angle`` wraps a heading difference.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
import torch
from torch import Tensor

from zstl.config import WorldConfig

Angle = TypeVar("Angle", float, np.ndarray, Tensor)


def wrap_angle(angle: Angle) -> Angle:
    """``angle`` (radians) wrapped to [-pi, pi] as ``atan2(sin a, cos a)``, in the input's own library.

    A tensor is wrapped with torch, an array with NumPy and a float with ``math``, so the
    result has the input's type and the bits that library gives.
    """
    if isinstance(angle, Tensor):
        return torch.atan2(torch.sin(angle), torch.cos(angle))
    if isinstance(angle, np.ndarray):
        return np.arctan2(np.sin(angle), np.cos(angle))
    return math.atan2(math.sin(angle), math.cos(angle))


def rollout(
    actions: Tensor,
    start: Tensor,
    *,
    dt: float,
    v_max: float,
    w_max: float,
    mask: Tensor | None = None,
) -> Tensor:
    """Integrate normalised commands from a start pose.

    Args:
        actions: (..., T, 3) normalised commands ``[v, 0, omega]``.
        start: (..., 3) start pose ``[x, y, theta]``.
        mask: optional (..., T) 0/1; masked steps are executed as zero commands.

    Returns:
        (..., T + 1, 3) poses, the start pose first.
    """
    if mask is not None:
        actions = actions * mask.unsqueeze(-1).to(actions.dtype)
    v = actions[..., 0] * (v_max * dt)  # (..., T) metres per step
    w = actions[..., 2] * (w_max * dt)  # (..., T) radians per step
    theta0 = start[..., 2:3]
    # heading at the beginning of each step: theta_t = theta_0 + sum_{s<t} w_s
    theta = torch.cat([theta0, theta0 + torch.cumsum(w, dim=-1)], dim=-1)  # (..., T+1)
    dx = v * torch.cos(theta[..., :-1])
    dy = v * torch.sin(theta[..., :-1])
    x = torch.cat([start[..., 0:1], start[..., 0:1] + torch.cumsum(dx, dim=-1)], dim=-1)
    y = torch.cat([start[..., 1:2], start[..., 1:2] + torch.cumsum(dy, dim=-1)], dim=-1)
    return torch.stack([x, y, theta], dim=-1)


def step(pose: np.ndarray, action: np.ndarray, *, dt: float, v_max: float, w_max: float) -> np.ndarray:
    """The pose (3,) float64 one command ``action`` (3,) takes ``pose`` (3,) to: ``rollout`` of one step.

    For controllers that choose each command from the pose the last one reached. With one
    step, each cumulative sum of ``rollout`` is its single term added to zero (which turns
    a -0.0 into 0.0, as torch's does), so this is its arithmetic in floats, with torch's
    cosine and sine, bit for bit, without the per-call cost of a batched rollout.
    """
    heading = torch.tensor([pose[2]], dtype=torch.float64)
    cos, sin = float(torch.cos(heading)), float(torch.sin(heading))
    v = float(action[0]) * (v_max * dt)
    w = float(action[2]) * (w_max * dt)
    return np.array([float(pose[0]) + (0.0 + v * cos), float(pose[1]) + (0.0 + v * sin), float(pose[2]) + (0.0 + w)])


def execute(commands: Tensor, start: Tensor, world: WorldConfig, mask: Tensor | None = None) -> Tensor:
    """Execute a plan as the robot does: its commands clamped to [-1, 1], then ``rollout``.

    Args:
        commands: (..., T, 3) normalised ``[v, 0, omega]``, e.g. a plan's mean.
        start: (..., 3) start pose.
        world: the robot's ``dt``, ``v_max`` and ``w_max``.
        mask: optional (..., T) 0/1 steps to execute; the others are zero commands.

    Returns:
        (..., T + 1, 3) poses, the start pose first.
    """
    return rollout(commands.clamp(-1.0, 1.0), start, dt=world.dt, v_max=world.v_max, w_max=world.w_max, mask=mask)


def interpolate_positions(poses: Tensor, substeps: int) -> Tensor:
    """Positions along the swept path, ``substeps`` points per control step.

    Within an Euler step the robot moves on a straight segment, so linear
    interpolation between consecutive poses is exact.

    Args:
        poses: (..., T + 1, 3) from ``rollout``.

    Returns:
        (..., T * substeps + 1, 2) positions, start and end included.
    """
    xy = poses[..., :2]
    if substeps == 1:
        return xy
    a, b = xy[..., :-1, :], xy[..., 1:, :]  # (..., T, 2)
    frac = torch.arange(substeps, dtype=xy.dtype, device=xy.device) / substeps  # (S,)
    pts = a.unsqueeze(-2) + (b - a).unsqueeze(-2) * frac[:, None]  # (..., T, S, 2)
    pts = pts.flatten(-3, -2)  # (..., T*S, 2)
    return torch.cat([pts, xy[..., -1:, :]], dim=-2)

