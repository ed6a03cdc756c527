"""Exact 2-D geometry on scene primitives: signed distance and ray casting.

A scene is a set of primitives:

* segments ``[x1, y1, x2, y2]``: thin walls (the arena's outer walls); their
  distance is unsigned, since a zero-thickness wall has no inside;
* boxes ``[cx, cy, hx, hy, yaw]``: solid oriented rectangles (interior walls, boxes);
* circles ``[cx, cy, r]``: solid cylinders.

Scenes with different numbers of primitives are padded into a ``SceneBatch`` with
validity masks. ``sdf`` and ``raycast`` are the only implementations of these
computations: the simulator, the collision loss and the evaluator all call them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from zstl.sim.kinematics import interpolate_positions

FAR = 1.0e6  # distance reported for padded primitives and rays that hit nothing


@dataclass(frozen=True)
class SceneBatch:
    """Padded primitives of B scenes (torch)."""

    segments: Tensor  # (B, S, 4)
    segment_mask: Tensor  # (B, S) bool
    boxes: Tensor  # (B, K, 5)
    box_mask: Tensor  # (B, K) bool
    circles: Tensor  # (B, C, 3)
    circle_mask: Tensor  # (B, C) bool

    @property
    def batch_size(self) -> int:
        return self.segments.shape[0]

    def to(self, device: torch.device | str) -> "SceneBatch":
        return SceneBatch(*(getattr(self, f).to(device) for f in self.__dataclass_fields__))

    def index(self, idx: Tensor | slice | Sequence[int]) -> "SceneBatch":
        return SceneBatch(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))

    @staticmethod
    def from_arrays(
        segments: Sequence[np.ndarray],
        boxes: Sequence[np.ndarray],
        circles: Sequence[np.ndarray],
        dtype: torch.dtype = torch.float32,
    ) -> "SceneBatch":
        """Pad per-scene arrays ((S_i, 4), (K_i, 5), (C_i, 3)) into one batch."""
        seg, seg_m = _pad(segments, 4, dtype)
        box, box_m = _pad(boxes, 5, dtype)
        cir, cir_m = _pad(circles, 3, dtype)
        return SceneBatch(seg, seg_m, box, box_m, cir, cir_m)


def _pad(arrays: Sequence[np.ndarray], width: int, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    n = max([len(a) for a in arrays] + [1])  # keep one (masked) slot so shapes never vanish
    out = torch.zeros(len(arrays), n, width, dtype=dtype)
    mask = torch.zeros(len(arrays), n, dtype=torch.bool)
    for i, a in enumerate(arrays):
        a = np.asarray(a, dtype=np.float64).reshape(-1, width)
        out[i, : len(a)] = torch.as_tensor(a, dtype=dtype)
        mask[i, : len(a)] = True
    # Padded circles get a positive radius so no NaN appears before masking.
    if width == 3:
        out[..., 2] = torch.where(mask, out[..., 2], torch.ones_like(out[..., 2]))
    return out, mask


def _cross(a: Tensor, b: Tensor) -> Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _to_box_frame(p: Tensor, boxes: Tensor) -> Tensor:
    """Rotate vectors ``p`` (B, N, 1, 2) into the frames of ``boxes`` (B, 1, K, 5)."""
    c, s = torch.cos(boxes[..., 4]), torch.sin(boxes[..., 4])
    return torch.stack([c * p[..., 0] + s * p[..., 1], -s * p[..., 0] + c * p[..., 1]], dim=-1)


def _segment_distance(points: Tensor, segments: Tensor) -> Tensor:
    """Unsigned distance from points (B, N, 2) to segments (B, S, 4) -> (B, N, S)."""
    a = segments[:, None, :, 0:2]
    e = segments[:, None, :, 2:4] - a  # (B, 1, S, 2)
    ap = points[:, :, None, :] - a  # (B, N, S, 2)
    t = (ap * e).sum(-1) / (e * e).sum(-1).clamp_min(1e-12)
    t = t.clamp(0.0, 1.0)
    return (ap - t[..., None] * e).norm(dim=-1)


def _box_sdf(points: Tensor, boxes: Tensor) -> Tensor:
    """Signed distance from points (B, N, 2) to oriented boxes (B, K, 5) -> (B, N, K)."""
    b = boxes[:, None]  # (B, 1, K, 5)
    local = _to_box_frame(points[:, :, None, :] - b[..., 0:2], b)
    q = local.abs() - b[..., 2:4]  # (B, N, K, 2)
    outside = q.clamp_min(0.0).norm(dim=-1)
    inside = q.max(dim=-1).values.clamp_max(0.0)
    return outside + inside


def _circle_sdf(points: Tensor, circles: Tensor) -> Tensor:
    """Signed distance from points (B, N, 2) to circles (B, C, 3) -> (B, N, C)."""
    d = (points[:, :, None, :] - circles[:, None, :, 0:2]).norm(dim=-1)
    return d - circles[:, None, :, 2]


def sdf(scene: SceneBatch, points: Tensor) -> Tensor:
    """Signed distance (m) from points to the nearest obstacle; negative inside solids.

    Args:
        scene: B padded scenes.
        points: (B, ..., 2) points, any number of leading point dimensions.

    Returns:
        (B, ...) signed distances.
    """
    shape = points.shape[:-1]
    pts = points.reshape(shape[0], -1, 2).to(scene.segments.dtype)
    d_seg = _segment_distance(pts, scene.segments).masked_fill(~scene.segment_mask[:, None], FAR)
    d_box = _box_sdf(pts, scene.boxes).masked_fill(~scene.box_mask[:, None], FAR)
    d_cir = _circle_sdf(pts, scene.circles).masked_fill(~scene.circle_mask[:, None], FAR)
    d = torch.cat([d_seg, d_box, d_cir], dim=-1).min(dim=-1).values
    return d.reshape(shape)


def swept_sdf(scene: SceneBatch, poses: Tensor, substeps: int) -> Tensor:
    """Signed distance along the path the robot centre sweeps between consecutive poses.

    Args:
        poses: (B, T + 1, 3) from ``kinematics.rollout``; each step is a straight
            segment, checked at ``substeps`` points.

    Returns:
        (B, T * substeps + 1) metres; the robot disc collides where this is below its radius.
    """
    return sdf(scene, interpolate_positions(poses, substeps).to(scene.segments.dtype))


def path_clearance(poses: Tensor, scene: SceneBatch, substeps: int) -> Tensor:
    """Minimum signed distance (B,) from the swept centre path of ``poses`` (B, ..., T + 1, 3) to ``scene``.

    The path is checked at ``substeps`` points per step (``world.collision_substeps``),
    since a collision can happen between poses; the result has the leading shape of ``poses``.
    """
    return swept_sdf(scene, poses, substeps).min(dim=-1).values


def collision_free(clearance: Tensor, robot_radius: float) -> Tensor:
    """True where the robot disc never overlaps an obstacle: its path clearance is at least its radius."""
    return clearance >= robot_radius


def _ray_segments(o: Tensor, d: Tensor, segments: Tensor) -> Tensor:
    """Hit distance of rays (B, R, 2)+(B, R, 2) on segments (B, S, 4) -> (B, R, S), FAR if none."""
    p = segments[:, None, :, 0:2]
    e = segments[:, None, :, 2:4] - p  # (B, 1, S, 2)
    dd = d[:, :, None, :]
    op = p - o[:, :, None, :]  # (B, R, S, 2)
    denom = _cross(dd, e)
    safe = torch.where(denom.abs() < 1e-12, torch.full_like(denom, 1e-12), denom)
    t = _cross(op, e) / safe
    s = _cross(op, dd) / safe
    hit = (denom.abs() >= 1e-12) & (t >= 0) & (s >= 0) & (s <= 1)
    return torch.where(hit, t, torch.full_like(t, FAR))


def _ray_boxes(o: Tensor, d: Tensor, boxes: Tensor) -> Tensor:
    """Hit distance of rays on oriented boxes (slab method) -> (B, R, K); 0 if the origin is inside."""
    b = boxes[:, None]  # (B, 1, K, 5)
    lo = _to_box_frame(o[:, :, None, :] - b[..., 0:2], b)  # (B, R, K, 2)
    ld = _to_box_frame(d[:, :, None, :].expand_as(lo), b)
    tiny = torch.full_like(ld, 1e-12)
    ld = torch.where(ld.abs() < 1e-12, torch.where(ld < 0, -tiny, tiny), ld)
    h = b[..., 2:4]
    t1, t2 = (-h - lo) / ld, (h - lo) / ld
    t_near = torch.minimum(t1, t2).max(dim=-1).values
    t_far = torch.maximum(t1, t2).min(dim=-1).values
    hit = (t_far >= t_near) & (t_far >= 0)
    return torch.where(hit, t_near.clamp_min(0.0), torch.full_like(t_near, FAR))


def _ray_circles(o: Tensor, d: Tensor, circles: Tensor) -> Tensor:
    """Hit distance of rays (unit directions) on circles -> (B, R, C); 0 if the origin is inside."""
    oc = o[:, :, None, :] - circles[:, None, :, 0:2]  # (B, R, C, 2)
    b = (oc * d[:, :, None, :]).sum(-1)
    c = (oc * oc).sum(-1) - circles[:, None, :, 2] ** 2
    disc = b * b - c
    t = -b - disc.clamp_min(0.0).sqrt()
    inside = c <= 0
    hit = inside | ((disc >= 0) & (t >= 0))
    t = torch.where(inside, torch.zeros_like(t), t)
    return torch.where(hit, t, torch.full_like(t, FAR))


def raycast(scene: SceneBatch, origins: Tensor, angles: Tensor, max_range: float) -> tuple[Tensor, Tensor]:
    """Cast rays exactly against the primitives.

    Args:
        scene: B padded scenes.
        origins: (B, R, 2) ray origins.
        angles: (B, R) world-frame ray angles, rad.
        max_range: ranges are clipped here, m.

    Returns:
        ranges (B, R) in metres, clipped to ``max_range``, and the index of the
        primitive hit (B, R) long, counting segments, then boxes, then circles of
        the padded batch (``S + K + C`` slots); -1 where nothing is within range.
    """
    dtype = scene.segments.dtype
    o = origins.to(dtype)
    d = torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1).to(dtype)
    t_seg = _ray_segments(o, d, scene.segments).masked_fill(~scene.segment_mask[:, None], FAR)
    t_box = _ray_boxes(o, d, scene.boxes).masked_fill(~scene.box_mask[:, None], FAR)
    t_cir = _ray_circles(o, d, scene.circles).masked_fill(~scene.circle_mask[:, None], FAR)
    t, index = torch.cat([t_seg, t_box, t_cir], dim=-1).min(dim=-1)  # (B, R)
    index = torch.where(t > max_range, torch.full_like(index, -1), index)
    return t.clamp_max(max_range), index
