"""Exact 2-D geometry on scene primitives: signed distance and ray casting.

A scene is a set of primitives:

* segments ``[x1, y1, x2, y2]``: thin walls (the arena's outer walls); their
  distance is unsigned, since a zero-thickness wall has no inside;
* boxes ``[cx, cy, hx, hy, yaw]``: solid oriented rectangles (interior walls, boxes);
* circles ``[cx, cy, r]``: solid cylinders.

Scenes with different numbers of primitives are padded into a ``SceneBatch`` with
validity masks. ``sdf`` and ``raycast`` are the only implementations of these
computations: the simulator, the collision loss and the evaluator all call them.
``sdf`` is torch (batched, differentiable); ``raycast`` takes and returns tensors and
computes with NumPy, culling by angle the pairs of rays and primitives that cannot meet.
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
    d = torch.cat(
        [_segment_distance(pts, scene.segments), _box_sdf(pts, scene.boxes), _circle_sdf(pts, scene.circles)], dim=-1
    )  # (B, N, S + K + C)
    valid = torch.cat([scene.segment_mask, scene.box_mask, scene.circle_mask], dim=-1)
    return d.masked_fill(~valid[:, None], FAR).min(dim=-1).values.reshape(shape)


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


# ----- ray casting ----------------------------------------------------------------------
#
# Rays are cast in fans: A rays from each of U origins (a LiDAR scan, a depth image's
# columns), so that what depends only on the origin and the primitive is computed once
# per fan. A ray is tested exactly only against the primitives whose angular window, seen
# from its origin, holds it: any other ray passes at least ``_CULL_MARGIN`` from the
# primitive, where the exact test reports no hit, so skipping it changes no bit of the
# result. The exact tests are the float arithmetic of the dense cast, pair by pair, with
# torch's cosine, sine and square root.

_CULL_MARGIN = 0.01  # m: a ray outside a primitive's window passes at least this far from it
_CULL_NEAR = 0.05  # m: from an origin this close to a primitive, every ray is tested
_CULL_MIN_PAIRS = 20_000  # fewer rays times primitives are all tested: culling would cost what it saves
_TWO_PI = 2.0 * np.pi
_FAN_GAP = 4.0 * _TWO_PI  # keeps the fans' angles apart in one sorted key


def _wrap_positive(angle: np.ndarray) -> np.ndarray:
    """``angle`` mod 2 pi, about [0, 2 pi) (rounding may put it just outside)."""
    return angle - _TWO_PI * np.floor(angle / _TWO_PI)


@dataclass(frozen=True)
class _Fans:
    """U fans of A rays of one scene, with their angles sorted within each fan."""

    origins: np.ndarray  # (U, 2) in the scene's dtype
    dx: np.ndarray  # (N,) unit directions, N = U * A, ray ``u * A + a``
    dy: np.ndarray  # (N,)
    base: np.ndarray  # (U, 1) float64 angle of each fan's first ray
    key: np.ndarray  # (N,) float64 ascending: angle from ``base`` plus ``u * _FAN_GAP``
    sorted_rays: np.ndarray | None  # (N,) the ray at each position of ``key``; None: the identity

    @staticmethod
    def build(origins: np.ndarray, dx: np.ndarray, dy: np.ndarray, angles: np.ndarray) -> "_Fans":
        """``origins`` (U, 2), directions ``dx``, ``dy`` (U * A,), ``angles`` (U, A) float64."""
        fans, per_fan = angles.shape
        base = angles[:, :1]
        rel = angles - base  # (U, A)
        if rel.min() < 0 or rel.max() >= _TWO_PI:
            rel = _wrap_positive(rel)
        sorted_rays = None
        if per_fan > 1 and np.any(rel[:, 1:] < rel[:, :-1]):
            order = np.argsort(rel, axis=1, kind="stable")
            rel = np.take_along_axis(rel, order, axis=1)
            sorted_rays = (order + per_fan * np.arange(fans)[:, None]).ravel()
        key = (rel + _FAN_GAP * np.arange(fans)[:, None]).ravel()
        return _Fans(origins, dx, dy, base, key, sorted_rays)

    @property
    def per_fan(self) -> int:
        return len(self.key) // len(self.base)


@dataclass(frozen=True)
class _Pairs:
    """Candidate pairs of rays and P primitives of one kind: flat ray ids, the primitives'
    slots, and each pair's (fan, slot) cell of a (U, P) array, flattened."""

    ray: np.ndarray  # (n,) int64
    slot: np.ndarray  # (n,)
    cell: np.ndarray  # (n,)

    @staticmethod
    def of(fans: _Fans, ray: np.ndarray, slot: np.ndarray, slots: int) -> "_Pairs":
        return _Pairs(ray, slot, (ray // fans.per_fan) * slots + slot)

    def at(self, per_fan_slot: np.ndarray) -> np.ndarray:
        """Values (n,) of a (U, P) per-fan, per-primitive array at the pairs."""
        return np.take(per_fan_slot, self.cell)


def _pairs(
    fans: _Fans, center: np.ndarray, low: np.ndarray, high: np.ndarray, distance: np.ndarray, valid: np.ndarray,
    max_range: float,
) -> _Pairs:
    """The rays of each fan that may hit each of P primitives.

    Args:
        center: (U, P) direction from each origin to a point inside each primitive, rad.
        low, high: (U, P) the primitive's angular extent around ``center``.
        distance: (U, P) from the origin to the primitive, m (<= 0 inside).
        valid: (P,) False for padded slots.
    """
    margin = np.arcsin(_CULL_MARGIN / np.maximum(distance, _CULL_NEAR)) + 1e-6  # the inflated primitive's extent
    start = _wrap_positive(center + low - margin - fans.base)  # (U, P)
    end = start + (high - low + 2.0 * margin)
    every = distance < _CULL_NEAR
    none = ~valid[None, :] | (distance > max_range + _CULL_MARGIN)  # hits beyond range are clipped alike
    # each window is one range of the sorted angles and, past 2 pi, a second one from 0
    lo = np.stack([np.where(every, -1.0, start), start - _TWO_PI], -1)  # (U, P, 2)
    hi = np.stack([np.where(every, 2 * _TWO_PI, end), np.where(every, -2.0, end - _TWO_PI)], -1)
    hi = np.where(none[..., None], -3.0, hi)
    shift = _FAN_GAP * np.arange(len(fans.base))[:, None, None]
    first = np.searchsorted(fans.key, (lo + shift).ravel(), side="left")
    counts = np.maximum(np.searchsorted(fans.key, (hi + shift).ravel(), side="right") - first, 0)
    position = np.arange(int(counts.sum())) + np.repeat(first - (np.cumsum(counts) - counts), counts)
    ray = position if fans.sorted_rays is None else np.take(fans.sorted_rays, position)
    slot = np.repeat(np.tile(np.repeat(np.arange(low.shape[1]), 2), len(fans.base)), counts)
    return _Pairs.of(fans, ray, slot, low.shape[1])


def _all_pairs(fans: _Fans, valid: np.ndarray) -> _Pairs:
    """Every ray with every valid one of P primitives."""
    slots, rays = np.flatnonzero(valid), len(fans.key)
    ray = np.repeat(np.arange(rays), len(slots))
    return _Pairs.of(fans, ray, np.tile(slots, rays), len(valid))


def _corner_pairs(fans: _Fans, corners: np.ndarray, distance: np.ndarray, valid: np.ndarray, max_range: float) -> _Pairs:
    """Candidate pairs of convex primitives given by their corners (P, M, 2)."""
    o = fans.origins.astype(np.float64)
    to_center = corners.mean(1)[None] - o[:, None, :]  # (U, P, 2)
    center = np.arctan2(to_center[..., 1], to_center[..., 0])
    to_corner = corners[None] - o[:, None, None, :]  # (U, P, M, 2)
    rel = np.arctan2(to_corner[..., 1], to_corner[..., 0]) - center[..., None]
    rel = np.arctan2(np.sin(rel), np.cos(rel))  # within the extent, which is under pi wide outside the primitive
    return _pairs(fans, center, rel.min(-1), rel.max(-1), distance, valid, max_range)


def _circle_pairs(fans: _Fans, circles: np.ndarray, distance: np.ndarray, valid: np.ndarray, max_range: float) -> _Pairs:
    """Candidate pairs of circles (C, 3)."""
    to_center = circles[None, :, 0:2] - fans.origins.astype(np.float64)[:, None, :]  # (U, C, 2)
    reach = np.hypot(to_center[..., 0], to_center[..., 1])
    half = np.arcsin(np.minimum(1.0, circles[None, :, 2] / np.maximum(reach, 1e-9)))
    return _pairs(fans, np.arctan2(to_center[..., 1], to_center[..., 0]), -half, half, distance, valid, max_range)


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """(K, 4, 2) corners of oriented boxes (K, 5)."""
    local = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])[None] * boxes[:, None, 2:4]  # (K, 4, 2)
    c, s = np.cos(boxes[:, 4])[:, None], np.sin(boxes[:, 4])[:, None]
    x, y = c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y], -1) + boxes[:, None, 0:2]


def _hit_segments(fans: _Fans, segments: np.ndarray, pairs: _Pairs) -> np.ndarray:
    """Hit distance (n,) of the pairs on segments (S, 4), FAR if none."""
    p = segments[:, 0:2]
    e = segments[:, 2:4] - p  # (S, 2)
    op = p[None] - fans.origins[:, None]  # (U, S, 2)
    dx, dy = np.take(fans.dx, pairs.ray), np.take(fans.dy, pairs.ray)
    ex, ey = np.take(e[:, 0], pairs.slot), np.take(e[:, 1], pairs.slot)
    opx, opy = pairs.at(op[..., 0]), pairs.at(op[..., 1])
    denom = dx * ey - dy * ex
    parallel = np.abs(denom) < 1e-12
    safe = np.where(parallel, dx.dtype.type(1e-12), denom)
    t = pairs.at(op[..., 0] * e[None, :, 1] - op[..., 1] * e[None, :, 0]) / safe
    s = (opx * dy - opy * dx) / safe
    hit = ~parallel & (t >= 0) & (s >= 0) & (s <= 1)
    return np.where(hit, t, dx.dtype.type(FAR))


def _hit_boxes(fans: _Fans, boxes: np.ndarray, cos_sin: np.ndarray, pairs: _Pairs) -> np.ndarray:
    """Hit distance (n,) of the pairs on oriented boxes (K, 5) (slab method); 0 if the origin is inside.

    ``cos_sin`` (K, 2): the cosine and sine of the boxes' yaws."""
    c, s = cos_sin[:, 0], cos_sin[:, 1]
    qx = fans.origins[:, None, 0] - boxes[None, :, 0]  # (U, K)
    qy = fans.origins[:, None, 1] - boxes[None, :, 1]
    lox, loy = c * qx + s * qy, -s * qx + c * qy  # the origin in the box frame
    hx, hy = boxes[:, 2], boxes[:, 3]
    dx, dy = np.take(fans.dx, pairs.ray), np.take(fans.dy, pairs.ray)
    cb, sb = np.take(c, pairs.slot), np.take(s, pairs.slot)
    tiny = dx.dtype.type(1e-12)
    near, far = [], []
    for lo, h, ld in ((lox, hx, cb * dx + sb * dy), (loy, hy, -sb * dx + cb * dy)):  # per box axis
        parallel = np.abs(ld) < 1e-12
        if parallel.any():  # a ray parallel to the slab: a tiny slope of its sign, so no division by zero
            ld = np.where(parallel, np.where(ld < 0, -tiny, tiny), ld)
        t1, t2 = pairs.at(-h - lo) / ld, pairs.at(h - lo) / ld
        near.append(np.minimum(t1, t2))
        far.append(np.maximum(t1, t2))
    t_near, t_far = np.maximum(*near), np.minimum(*far)
    hit = (t_far >= t_near) & (t_far >= 0)
    return np.where(hit, np.where(t_near < 0, dx.dtype.type(0), t_near), dx.dtype.type(FAR))


def _hit_circles(fans: _Fans, circles: np.ndarray, pairs: _Pairs) -> np.ndarray:
    """Hit distance (n,) of the pairs on circles (C, 3); 0 if the origin is inside."""
    ocx = fans.origins[:, None, 0] - circles[None, :, 0]  # (U, C)
    ocy = fans.origins[:, None, 1] - circles[None, :, 1]
    c = pairs.at((ocx * ocx + ocy * ocy) - circles[None, :, 2] * circles[None, :, 2])
    b = pairs.at(ocx) * np.take(fans.dx, pairs.ray) + pairs.at(ocy) * np.take(fans.dy, pairs.ray)
    disc = b * b - c
    t = -b - torch.sqrt(torch.from_numpy(np.maximum(disc, 0))).numpy()
    inside = c <= 0
    hit = inside | ((disc >= 0) & (t >= 0))
    t = np.where(inside, b.dtype.type(0), t)
    return np.where(hit, t, b.dtype.type(FAR))


def _nearest(rays: int, ray: np.ndarray, slot: np.ndarray, t: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray]:
    """Per ray, the nearest hit among the pairs and its slot (the first of equal ones), as
    the dense cast's minimum over all slots gives them; (max_range, -1) beyond range."""
    nearest = np.full(rays, FAR, dtype=t.dtype)
    np.minimum.at(nearest, ray, t)
    first = np.full(rays, np.iinfo(np.int64).max)
    ties = (t == np.take(nearest, ray)) & (t < FAR)  # a ray that hits nothing reads (max_range, -1) anyway
    tie_rays, tie_slots = ray[ties], slot[ties]
    if np.bincount(tie_rays, minlength=rays).max(initial=0) <= 1:  # no two slots tie: the nearest is the one pair
        first[tie_rays] = tie_slots
    else:
        np.minimum.at(first, tie_rays, tie_slots)
        won = ties & (slot == np.take(first, ray))
        nearest[ray[won]] = t[won]  # the winner's own bits (a -0.0 stays -0.0)
    limit = t.dtype.type(max_range)
    return np.minimum(nearest, limit), np.where(nearest > limit, -1, first)


def _cast_scene(scene: SceneBatch, b: int, fans: _Fans, max_range: float) -> tuple[np.ndarray, np.ndarray]:
    """Ranges and primitive slots (U * A,) of the fans in scene ``b``."""
    segments, boxes, circles = (getattr(scene, f)[b] for f in ("segments", "boxes", "circles"))
    seg, box, cir = segments.numpy(), boxes.numpy(), circles.numpy()
    masks = [m[b].numpy() for m in (scene.segment_mask, scene.box_mask, scene.circle_mask)]
    with torch.no_grad():
        cos_sin = torch.stack([torch.cos(boxes[:, 4]), torch.sin(boxes[:, 4])], -1).numpy()
        if fans.per_fan == 1 or len(fans.key) * (len(seg) + len(box) + len(cir)) < _CULL_MIN_PAIRS:
            seg_pairs, box_pairs, cir_pairs = (_all_pairs(fans, m) for m in masks)
        else:
            points = torch.from_numpy(fans.origins)[None]  # (1, U, 2)
            distances = [
                f(points, prims[None])[0].double().numpy()
                for f, prims in ((_segment_distance, segments), (_box_sdf, boxes), (_circle_sdf, circles))
            ]
            seg_pairs = _corner_pairs(fans, seg.astype(np.float64).reshape(-1, 2, 2), distances[0], masks[0], max_range)
            box_pairs = _corner_pairs(fans, _box_corners(box.astype(np.float64)), distances[1], masks[1], max_range)
            cir_pairs = _circle_pairs(fans, cir.astype(np.float64), distances[2], masks[2], max_range)
    return _nearest(
        len(fans.key),
        np.concatenate([seg_pairs.ray, box_pairs.ray, cir_pairs.ray]),
        np.concatenate([seg_pairs.slot, len(seg) + box_pairs.slot, len(seg) + len(box) + cir_pairs.slot]),
        np.concatenate([_hit_segments(fans, seg, seg_pairs), _hit_boxes(fans, box, cos_sin, box_pairs), _hit_circles(fans, cir, cir_pairs)]),
        max_range,
    )


def raycast(scene: SceneBatch, origins: Tensor, angles: Tensor, max_range: float) -> tuple[Tensor, Tensor]:
    """Cast rays exactly against the primitives.

    Args:
        scene: B padded scenes.
        origins: (B, R, 2) ray origins; or (B, U, 2) fan origins.
        angles: (B, R) world-frame ray angles, rad; or (B, U, A): A rays from each fan origin.
        max_range: ranges are clipped here, m.

    Returns:
        ranges, shaped as ``angles``, in metres, clipped to ``max_range``, and the index
        of the primitive hit (long, same shape), counting segments, then boxes, then
        circles of the padded batch (``S + K + C`` slots); -1 where nothing is within range.
    """
    dtype = scene.segments.dtype
    fans = angles if angles.dim() == 3 else angles[..., None]  # (B, U, A)
    o = origins.to(dtype).numpy()
    dx, dy = torch.cos(fans).to(dtype).numpy(), torch.sin(fans).to(dtype).numpy()  # (B, U, A) unit directions
    angles64 = fans.double().numpy()
    ranges, index = [], []
    for b in range(fans.shape[0]):
        t, i = _cast_scene(scene, b, _Fans.build(o[b], dx[b].ravel(), dy[b].ravel(), angles64[b]), max_range)
        ranges.append(torch.from_numpy(t).reshape(fans.shape[1:]))
        index.append(torch.from_numpy(i).reshape(fans.shape[1:]))
    return torch.stack(ranges).reshape(angles.shape), torch.stack(index).reshape(angles.shape)
