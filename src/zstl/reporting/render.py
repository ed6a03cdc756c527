"""Top-down drawings of scenes and trajectories (matplotlib, headless), and figures as PNG.

The drawing primitives that every figure shares: the scene, the robot, paths with their
1-sigma band, LiDAR hits (``sensors.scan_points``) and the safety filter's candidates;
``render_sample`` is ``zstl show``'s figure of one stored sample.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Circle, Ellipse, Polygon  # noqa: E402

from zstl.schema import keys  # noqa: E402
from zstl.core.atomic import write_bytes  # noqa: E402
from zstl.sim.stored import scene_at  # noqa: E402
from zstl.sim.scene import Scene  # noqa: E402
from zstl.sim.sensors import scan_points  # noqa: E402

WALL, OBSTACLE = "#4a4a4a", "#b5651d"
PREDICTED_COLOR, EXPERT_COLOR = "tab:blue", "tab:green"
Figure = Any  # matplotlib.figure.Figure


def png_bytes(fig: Figure, dpi: int) -> bytes:
    """``fig`` as PNG bytes; the figure is closed."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def save_png(fig: Figure, path: Path, dpi: int) -> None:
    """Write ``fig`` as PNG atomically and close it."""
    write_bytes(Path(path), png_bytes(fig, dpi))


def box_corners(box: np.ndarray) -> np.ndarray:
    """(4, 2) corners of an oriented box ``[cx, cy, hx, hy, yaw]``."""
    cx, cy, hx, hy, yaw = box
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    return local @ rot.T + [cx, cy]


def draw_scene(ax: Axes, scene: Scene) -> None:
    """Walls, boxes and cylinders of ``scene``, to scale."""
    for seg in scene.segments:
        ax.plot(seg[[0, 2]], seg[[1, 3]], color=WALL, lw=2)
    for i, box in enumerate(scene.boxes):
        ax.add_patch(Polygon(box_corners(box), color=WALL if i < scene.wall_boxes else OBSTACLE, alpha=0.9))
    for cx, cy, r in scene.circles:
        ax.add_patch(Circle((cx, cy), r, color=OBSTACLE, alpha=0.9))
    half = scene.arena_size / 2
    ax.set_xlim(-half - 0.1, half + 0.1)
    ax.set_ylim(-half - 0.1, half + 0.1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_robot(ax: Axes, pose: np.ndarray, radius: float, color: str = "tab:blue") -> None:
    ax.add_patch(Circle(pose[:2], radius, fill=False, color=color, lw=1.5))
    ax.arrow(pose[0], pose[1], radius * np.cos(pose[2]), radius * np.sin(pose[2]), color=color, width=0.02)


def draw_path(ax: Axes, poses: np.ndarray, color: str, label: str, radius: float | None = None) -> None:
    """A path of poses (T, 3); with ``radius``, the robot footprint is swept along it."""
    if radius is not None:
        for p in poses[:: max(len(poses) // 10, 1)]:
            ax.add_patch(Circle(p[:2], radius, color=color, alpha=0.08, lw=0))
    ax.plot(poses[:, 0], poses[:, 1], color=color, lw=1.8, label=label)


def draw_band(ax: Axes, poses: np.ndarray, cov: np.ndarray, color: str, every: int = 3) -> None:
    """1-sigma position ellipses (covariances (T, 2, 2)) around every ``every``-th pose of (T, 3)."""
    for pose, c in list(zip(poses, cov))[every::every]:
        eigval, eigvec = np.linalg.eigh(c)
        width, height = 2.0 * np.sqrt(np.clip(eigval[::-1], 0.0, None))
        angle = np.degrees(np.arctan2(eigvec[1, 1], eigvec[0, 1]))
        ax.add_patch(Ellipse(pose[:2], width, height, angle=angle, color=color, alpha=0.18, lw=0))


def draw_lidar(ax: Axes, pose: np.ndarray, scan: np.ndarray, max_range: float) -> None:
    """Hit points of one normalised scan taken at ``pose``."""
    points = scan_points(scan[None], pose[None], max_range)  # (P, 2)
    ax.scatter(points[:, 0], points[:, 1], s=2, color="tab:red", label="LiDAR hits")


def draw_candidates(ax: Axes, paths: np.ndarray, clear: np.ndarray) -> None:
    """The safety filter's candidate paths (K, T + 1, 3): rejected ones grey, clear ones green."""
    for path, ok in sorted(zip(paths, clear), key=lambda pc: bool(pc[1])):  # clear ones on top
        ax.plot(path[:, 0], path[:, 1], color="tab:green" if ok else "0.7", lw=0.7, alpha=0.6 if ok else 0.5)
    ax.plot([], [], color="tab:green", lw=0.7, label=f"clear candidates ({int(clear.sum())})")
    ax.plot([], [], color="0.7", lw=0.7, label=f"rejected ({int((~clear.astype(bool)).sum())})")


def render_sample(data: dict, i: int, arena_size: float, radius: float, max_range: float, out: Path) -> None:
    """Scene, robot, approach path, expert trajectory and LiDAR hits beside the depth image."""
    scene = scene_at(data, i, arena_size)
    fig, (top, cam) = plt.subplots(1, 2, figsize=(10, 5))
    draw_scene(top, scene)
    draw_path(top, data[keys.APPROACH_POSES][i], "tab:gray", "approach path")
    draw_path(top, data[keys.EXPERT_POSES][i], EXPERT_COLOR, "expert", radius=radius)
    draw_lidar(top, data[keys.START][i], data[keys.LIDAR_HISTORY][i][-1], max_range)
    draw_robot(top, data[keys.START][i], radius)
    top.legend(loc="lower left", fontsize=7)
    top.set_title(f"{data[keys.FAMILY][i]}: \"{data[keys.INSTRUCTION][i]}\"", fontsize=9)
    cam.imshow(data[keys.DEPTH][i], cmap="gray", vmin=0, vmax=1)
    cam.set_title("depth (near = dark)", fontsize=9)
    cam.axis("off")
    fig.tight_layout()
    save_png(fig, out, dpi=110)
