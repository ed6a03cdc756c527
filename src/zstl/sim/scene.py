"""Procedural indoor layouts, stored as geometric primitives.

The square arena (side ``arena_size``, centred at the origin) is closed by four
thin outer walls. Inside, an ``n x n`` grid of cells (n = 4 or 5) is split into free
cells, which form the corridors, and solid cells, merged row by row into solid wall
boxes. Each layout family is a pattern of free cells:

* ``open_room``: every cell free, more clutter;
* ``corridor``: one straight corridor across the arena;
* ``l_turn``: a corridor with one 90 degree turn;
* ``u_turn``: two parallel corridors joined at one end;
* ``s_turn``: two turns in opposite directions;
* ``t_junction``: a straight corridor with a side branch;
* ``cross``: two corridors crossing (held out of the main set by default).

A random symmetry of the square (rotation by a multiple of 90 degrees, optional
mirror) is applied, then boxes and cylinders are scattered in free cells.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from zstl.config import WorldConfig
from zstl.sim.geometry import SceneBatch



@dataclass(frozen=True)
class Scene:
    """One scene: primitives plus the free-cell grid the experts plan on.

    Attributes:
        family: layout family name.
        segments: (S, 4) thin walls.
        boxes: (K, 5) solid boxes; the first ``wall_boxes`` are walls, the rest obstacles.
        circles: (C, 3) cylinders.
        wall_boxes: number of leading boxes that are walls.
        free: (n, n) bool, ``free[row, col]``; row indexes y, col indexes x.
        arena_size: arena side, m.
    """

    family: str
    segments: np.ndarray
    boxes: np.ndarray
    circles: np.ndarray
    wall_boxes: int
    free: np.ndarray
    arena_size: float

    @property
    def cell_size(self) -> float:
        return self.arena_size / self.free.shape[0]

    def cell_center(self, row: int, col: int) -> np.ndarray:
        c = self.cell_size
        half = self.arena_size / 2
        return np.array([-half + (col + 0.5) * c, -half + (row + 0.5) * c])

    def cell_of(self, xy: np.ndarray) -> tuple[int, int]:
        n = self.free.shape[0]
        col, row = np.floor((np.asarray(xy) + self.arena_size / 2) / self.cell_size).astype(int)
        return int(np.clip(row, 0, n - 1)), int(np.clip(col, 0, n - 1))

    @functools.cached_property
    def batch(self) -> SceneBatch:
        """This scene as a batch of one, for ``sdf`` and ``raycast`` (built once)."""
        return SceneBatch.from_arrays([self.segments], [self.boxes], [self.circles])

    def heights(self, wall: float, box: float, cylinder: float) -> np.ndarray:
        """(S + K + C,) height of each primitive, in ``raycast``'s index order."""
        box_heights = np.where(np.arange(max(len(self.boxes), 1)) < self.wall_boxes, wall, box)
        return np.concatenate(
            [np.full(max(len(self.segments), 1), wall), box_heights, np.full(max(len(self.circles), 1), cylinder)]
        )


def outer_walls(arena_size: float) -> np.ndarray:
    """(4, 4) segments closing the arena."""
    h = arena_size / 2
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    return np.concatenate([corners, np.roll(corners, -1, axis=0)], axis=1)


def _free_cells(family: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """Free-cell pattern of a family before the random symmetry."""
    free = np.zeros((n, n), dtype=bool)
    if family == "open_room":
        free[:] = True
        return free
    r = int(rng.integers(1, n - 1))
    k = int(rng.integers(1, n - 1))
    if family == "corridor":
        free[r, :] = True
    elif family == "l_turn":
        free[r, : k + 1] = True
        free[r:, k] = True
    elif family == "u_turn":
        r1, r2 = 0, int(rng.integers(2, n))
        free[r1, : k + 1] = True
        free[r2, : k + 1] = True
        free[r1 : r2 + 1, k] = True
    elif family == "s_turn":
        r1, r2 = int(rng.integers(0, n - 2)), n - 1
        free[r1, : k + 1] = True
        free[r1 : r2 + 1, k] = True
        free[r2, k:] = True
    elif family == "t_junction":
        free[r, :] = True
        free[r:, k] = True
    elif family == "cross":
        free[r, :] = True
        free[:, k] = True
    else:
        raise ValueError(f"unknown layout family {family!r}")
    return free


def _symmetry(free: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    free = np.rot90(free, int(rng.integers(0, 4)))
    if rng.random() < 0.5:
        free = free[:, ::-1]
    return np.ascontiguousarray(free)


def _wall_boxes(free: np.ndarray, arena_size: float) -> np.ndarray:
    """Solid cells as few boxes: runs of each row, merged with identical runs of the rows above -> (K, 5)."""
    n = free.shape[0]
    c = arena_size / n
    half = arena_size / 2
    open_runs: dict[tuple[int, int], int] = {}  # (col0, col1) -> first row of the growing box
    rects = []
    for row in range(n + 1):
        runs = set(_solid_runs(free[row])) if row < n else set()
        for run in [r for r in open_runs if r not in runs]:
            rects.append((run[0], run[1], open_runs.pop(run), row))
        for run in runs - set(open_runs):
            open_runs[run] = row
    boxes = [
        [-half + (c0 + c1) * c / 2, -half + (r0 + r1) * c / 2, (c1 - c0) * c / 2, (r1 - r0) * c / 2, 0.0]
        for c0, c1, r0, r1 in sorted(rects)
    ]
    return np.asarray(boxes, dtype=np.float64).reshape(-1, 5)


def _solid_runs(row: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [col0, col1) of solid cells in one grid row."""
    runs, col, n = [], 0, len(row)
    while col < n:
        if row[col]:
            col += 1
            continue
        start = col
        while col < n and not row[col]:
            col += 1
        runs.append((start, col))
    return runs


def _obstacles(
    free: np.ndarray, arena_size: float, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Random boxes (K, 5) and cylinders (C, 3) inside free cells."""
    n = free.shape[0]
    c = arena_size / n
    half = arena_size / 2
    cells = np.argwhere(free)
    boxes, circles = [], []
    for _ in range(count):
        row, col = cells[rng.integers(len(cells))]
        center = np.array([-half + (col + 0.5) * c, -half + (row + 0.5) * c])
        center = center + rng.uniform(-0.3, 0.3, size=2) * c
        if rng.random() < 0.5:
            hx, hy = rng.uniform(0.1, 0.3, size=2)
            boxes.append([center[0], center[1], hx, hy, rng.uniform(-np.pi, np.pi)])
        else:
            circles.append([center[0], center[1], rng.uniform(0.1, 0.3)])
    return np.asarray(boxes, dtype=np.float64).reshape(-1, 5), np.asarray(circles, dtype=np.float64).reshape(-1, 3)


def make_scene(family: str, cfg: WorldConfig, rng: np.random.Generator, obstacles: int | None = None) -> Scene:
    """Sample one scene of ``family``.

    Args:
        obstacles: number of random obstacles; by default up to ``cfg.max_obstacles``
            (fewer in corridors, so that they stay passable).
    """
    n = int(rng.choice([4, 5]))
    free = _symmetry(_free_cells(family, n, rng), rng)
    if obstacles is None:
        high = cfg.max_obstacles if family == "open_room" else min(cfg.max_obstacles, 2)
        obstacles = int(rng.integers(0, high + 1))
    walls = _wall_boxes(free, cfg.arena_size)
    boxes, circles = _obstacles(free, cfg.arena_size, obstacles, rng)
    return Scene(
        family=family,
        segments=outer_walls(cfg.arena_size),
        boxes=np.concatenate([walls, boxes]),
        circles=circles,
        wall_boxes=len(walls),
        free=free,
        arena_size=cfg.arena_size,
    )
