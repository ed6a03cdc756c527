"""LiDAR scans and egocentric depth images, both rendered by ``geometry.raycast``.

LiDAR: ``num_rays`` rays at equal angles over the full circle, starting straight
ahead and going counter-clockwise, from the robot centre. Ranges are clipped at
``max_range`` and mapped linearly to [-1, 1] (-1 = touching, 1 = nothing in range).

Depth: a forward-facing pinhole camera at height ``camera.height`` with a square
``fov_deg`` field of view. Each image column is one horizontal ray; a pixel sees
the floor, the vertical face of the primitive that column hits (each primitive has
a height: walls, boxes, cylinders), or nothing. Pixel values are the forward
(z-) depth over ``max_depth``, clipped to [0, 1]: near is dark (0), far is bright (1).
The world is 2-D, so an object hidden behind a nearer, lower one stays hidden.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch

from zstl.config import CameraConfig
from zstl.sim.geometry import raycast
from zstl.sim.scene import Scene


def lidar_angles(num_rays: int) -> np.ndarray:
    """(R,) ray angles in the robot frame, rad: 0 is straight ahead, counter-clockwise."""
    return np.arange(num_rays) * (2 * np.pi / num_rays)


def normalize_ranges(ranges: np.ndarray, max_range: float) -> np.ndarray:
    return 2.0 * np.asarray(ranges) / max_range - 1.0


def denormalize_ranges(scan: np.ndarray, max_range: float) -> np.ndarray:
    return (np.asarray(scan) + 1.0) * (max_range / 2.0)


def scan_points(scans: np.ndarray, poses: np.ndarray, max_range: float) -> np.ndarray:
    """The returns of scans taken at ``poses`` as world-frame points: the ray cast read backwards.

    Args:
        scans: (S, R) normalised scans in [-1, 1], as ``lidar_scans`` gives them.
        poses: (S, 3) the poses the scans were taken at.

    Returns:
        (P, 2) points where a ray hit something; rays that reached ``max_range`` saw nothing.
    """
    scans, poses = np.asarray(scans, dtype=np.float64), np.asarray(poses, dtype=np.float64)
    ranges = denormalize_ranges(scans, max_range)  # (S, R) m
    angles = poses[:, 2:3] + lidar_angles(scans.shape[1])[None, :]
    hit = ranges < max_range * (1.0 - 1e-4)
    x = poses[:, 0:1] + ranges * np.cos(angles)
    y = poses[:, 1:2] + ranges * np.sin(angles)
    return np.stack([x[hit], y[hit]], axis=-1)


def lidar_scans(scene: Scene, poses: np.ndarray, num_rays: int, max_range: float) -> np.ndarray:
    """Normalised scans at each pose.

    Args:
        poses: (P, 3) world poses; repeated poses are cast once.

    Returns:
        (P, num_rays) float32 in [-1, 1].
    """
    poses, inverse = np.unique(np.asarray(poses, dtype=np.float64), axis=0, return_inverse=True)
    angles = poses[:, 2:3] + lidar_angles(num_rays)[None, :]  # (U, R), U unique poses
    ranges, _ = raycast(
        scene.batch,
        torch.as_tensor(poses[None, :, :2], dtype=torch.float32),
        torch.as_tensor(angles[None], dtype=torch.float32),
        max_range,
    )  # one fan of R rays from each pose
    scans = normalize_ranges(ranges[0].numpy(), max_range).astype(np.float32)
    return scans[inverse.reshape(-1)]


@functools.lru_cache(maxsize=8)
def _camera_geometry(cam: CameraConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """What a depth image's pixels share, whatever the pose.

    Returns:
        alpha (W,), the column angles (left positive), and their cosines (W,); rows (H, 1),
        the tan of each row's elevation (up positive); the slant range that reaches
        ``max_depth`` at the image edge; and floor (H,) float32, the pixel value of a row
        that sees no face: the floor's depth over ``max_depth``, clipped to 1.
    """
    size = cam.image_size
    focal = (size / 2) / math.tan(math.radians(cam.fov_deg) / 2)
    tangents = (size / 2 - np.arange(size) - 0.5) / focal  # columns left to right, rows top to bottom
    alpha = np.arctan(tangents)
    cos_alpha = np.cos(alpha)
    rows = tangents[:, None]
    with np.errstate(divide="ignore"):
        z_floor = np.where(rows[:, 0] < 0, cam.height / -rows[:, 0], np.inf)
    floor = (np.minimum(z_floor, cam.max_depth) / cam.max_depth).astype(np.float32)
    for array in (alpha, cos_alpha, rows, floor):
        array.flags.writeable = False
    return alpha, cos_alpha, rows, float(cam.max_depth / cos_alpha.min()), floor


def depth_image(scene: Scene, pose: np.ndarray, cam: CameraConfig) -> np.ndarray:
    """(H, W) float32 depth in [0, 1] seen from ``pose``; column 0 is the robot's left.

    A pixel is the nearer of its row's floor and its column's face, if it sees the face;
    both are divided by ``max_depth`` and rounded to float32 before that minimum, which
    rounding and division by a positive number leave unchanged.
    """
    alpha, cos_alpha, rows, far, floor = _camera_geometry(cam)
    t, index = raycast(
        scene.batch,
        torch.as_tensor(np.asarray(pose[:2], dtype=np.float64)[None, None], dtype=torch.float32),
        torch.as_tensor((pose[2] + alpha)[None, None], dtype=torch.float32),
        far,
    )  # one fan of W rays from the camera
    t, index = t[0, 0].numpy().astype(np.float64), index[0, 0].numpy()
    z_hit = t * cos_alpha  # (W,) forward depth of the hit face
    heights = scene.heights(cam.wall_height, cam.box_height, cam.cylinder_height)
    top = np.where(index >= 0, heights[np.clip(index, 0, None)], -1.0)  # (W,); a column that hits nothing sees no face
    elevation = cam.height + rows * z_hit[None, :]  # (H, W) height where the pixel ray meets the face
    sees_face = (elevation >= 0) & (elevation <= top[None, :])
    face = (z_hit / cam.max_depth).astype(np.float32)  # (W,)
    return np.where(sees_face, np.minimum(face[None, :], floor[:, None]), floor[:, None])
