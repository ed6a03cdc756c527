"""The eleven task categories: feasible start poses and rule-based expert trajectories.

Every expert outputs normalised commands ``[v, 0, omega]`` (|v|, |omega| <= 1) for at
most ``horizon`` steps; the poses always come from ``kinematics.rollout``. An expert
is accepted only if the robot disc stays clear of every primitive along the swept
path (``geometry.sdf`` on sub-stepped positions). Open-loop primitives (forward,
turns, stop, ...) use full speed with a fractional last step so distances and
angles are exact. Perception-dependent experts (approach, follow_corridor,
take_opening, go_around) are pure-pursuit trackers of a path derived from the
geometry around the start pose, which the start LiDAR scan and depth image show.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from zstl.config import WorldConfig
from zstl.sim.kinematics import rollout, step, wrap_angle
from zstl.sim.geometry import collision_free, path_clearance, raycast, sdf
from zstl.sim.scene import Scene

def _grid(first: float, last: float, step: float) -> tuple[float, ...]:
    """Values ``first, first + step, .., last``, rounded to the step's decimals."""
    count = int(round((last - first) / step)) + 1
    return tuple(round(first + k * step, 6) for k in range(count))


# The task space a user speaks in: distances on a 0.1 m grid, angles on a 5 degree grid.
FORWARD_DISTANCES = _grid(0.3, 3.0, 0.1)
BACKWARD_DISTANCES = _grid(0.3, 2.0, 0.1)
FTT_DISTANCES = _grid(0.3, 2.0, 0.1)
TURN_ANGLES = tuple(int(a) for a in _grid(15, 180, 5))
SIDES = ("left", "right")

# Held out of train, val and test for the ``zs_values`` set: about a tenth of each grid,
# spread over its range (every value whose tenths digit is 7; angles 35, 85 and 135), and
# (distance, side) pairs of forward_then_turn whose distance is seen only with the other side.
HELD_OUT_DISTANCES = frozenset(d for d in FORWARD_DISTANCES if round(d * 10) % 10 == 7)
HELD_OUT_ANGLES = frozenset((35, 85, 135))
HELD_OUT_FTT_PAIRS = frozenset(((0.5, "left"), (1.0, "right"), (1.4, "left"), (1.9, "right")))
VALUE_CATEGORIES = ("forward", "backward", "turn_left", "turn_right", "forward_then_turn")

CLEARANCE_SLACK = 0.02  # m kept between the robot disc and any primitive
PATH_SPEED = 0.8  # normalised cruise speed of the path-tracking experts
LOOKAHEAD = 0.6  # m, pure-pursuit look-ahead distance
MAX_OPENING_DISTANCE = 2.4  # m from the start to the turn, so the turn happens within the horizon

# grid directions (d_row, d_col) and their headings
_DIRS = ((0, 1), (1, 0), (0, -1), (-1, 0))
_DIR_HEADING = {(0, 1): 0.0, (1, 0): math.pi / 2, (0, -1): math.pi, (-1, 0): -math.pi / 2}


class Infeasible(Exception):
    """The sampled scene and start pose do not admit this task."""


@dataclass(frozen=True)
class Expert:
    """An expert demonstration: commands (T, 3) with T <= horizon, and the task parameters."""

    actions: np.ndarray
    task: dict


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.tensor(np.asarray(x), dtype=torch.float64)


def expert_poses(actions: np.ndarray, start: np.ndarray, cfg: WorldConfig) -> np.ndarray:
    """(..., T + 1, 3) poses of ``actions`` (..., T, 3) from ``start`` (..., 3), by the shared rollout."""
    return rollout(_t(actions), _t(start), dt=cfg.dt, v_max=cfg.v_max, w_max=cfg.w_max).numpy()


def clearance(scene: Scene, poses: np.ndarray, substeps: int) -> float:
    """``geometry.path_clearance`` of one path ``poses`` (T + 1, 3) in ``scene``, m."""
    return float(path_clearance(_t(poses)[None].float(), scene.batch, substeps)[0])


def is_clear(scene: Scene, poses: np.ndarray, cfg: WorldConfig) -> bool | np.ndarray:
    """Whether the path of ``poses`` (T + 1, 3) keeps ``CLEARANCE_SLACK`` beyond the robot radius;
    for paths (N, T + 1, 3), an (N,) bool array."""
    distance = path_clearance(_t(poses)[None].float(), scene.batch, cfg.collision_substeps)
    clear = collision_free(distance, cfg.robot_radius + CLEARANCE_SLACK)[0]
    return bool(clear) if poses.ndim == 2 else clear.numpy()


def constant_steps(amount: float, per_step: float, sign: float, channel: int) -> np.ndarray:
    """Full-speed steps that cover ``amount`` exactly, the last one fractional -> (T, 3)."""
    n_full = int(math.floor(amount / per_step + 1e-9))
    rest = amount / per_step - n_full
    values = [1.0] * n_full + ([rest] if rest > 1e-9 else [])
    out = np.zeros((len(values), 3))
    out[:, channel] = sign * np.asarray(values)
    return out


def _straight(d: float, cfg: WorldConfig, sign: float) -> np.ndarray:
    return constant_steps(d, cfg.v_max * cfg.dt, sign, 0)


def _turn(angle_deg: float, cfg: WorldConfig, sign: float) -> np.ndarray:
    return constant_steps(math.radians(angle_deg), cfg.w_max * cfg.dt, sign, 2)


def _range_ahead(scene: Scene, pose: np.ndarray, max_range: float) -> tuple[float, int]:
    t, idx = raycast(scene.batch, _t(pose[None, None, :2]).float(), _t([[pose[2]]]).float(), max_range)
    return float(t[0, 0]), int(idx[0, 0])


# ----- path tracking ------------------------------------------------------------------


@dataclass(frozen=True)
class _Polyline:
    """A path to track, with what each step's projection on it reuses.

    Attributes:
        points: (M, 2) the path; starts (M - 1, 2) and edges (M - 1, 2) its segments;
        edge_sq (M - 1,) their squared lengths (floored), edge_len (M - 1,) their lengths;
        arc (M,) the arc length at each point.
    """

    points: np.ndarray
    starts: np.ndarray
    edges: np.ndarray
    edge_sq: np.ndarray
    edge_len: np.ndarray
    arc: np.ndarray

    @staticmethod
    def of(path: np.ndarray) -> "_Polyline":
        edges = path[1:] - path[:-1]
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        edge_len = np.array([np.linalg.norm(e) for e in edges])
        return _Polyline(path, path[:-1], edges, np.maximum((edges * edges).sum(1), 1e-12), edge_len, arc)

    def point_at(self, s: float) -> np.ndarray:
        """The point (2,) at arc length ``s``, clipped to the path (``s`` is positive)."""
        s = float(min(max(s, 0.0), self.arc[-1]))
        return np.array([np.interp(s, self.arc, self.points[:, 0]), np.interp(s, self.arc, self.points[:, 1])])

    def closest_arc(self, xy: np.ndarray) -> float:
        """Arc length of the point of the path closest to ``xy`` (2,)."""
        a, e = self.starts, self.edges
        t = np.clip(((xy - a) * e).sum(1) / self.edge_sq, 0.0, 1.0)
        d = np.linalg.norm(a + t[:, None] * e - xy, axis=1)
        i = int(np.argmin(d))
        return float(self.arc[i] + t[i] * self.edge_len[i])


def track_path(path: np.ndarray, start: np.ndarray, cfg: WorldConfig, speed: float = PATH_SPEED) -> np.ndarray:
    """Pure-pursuit commands (T, 3) that follow ``path`` (M, 2) and stop at its end.

    Each step is integrated by ``kinematics.step``, the shared rollout of one step, so the
    controller sees the poses of the commands it gave.
    """
    line = _Polyline.of(path)
    pose = np.asarray(start, dtype=np.float64)
    actions = []
    step_length = cfg.v_max * cfg.dt
    for _ in range(cfg.horizon):
        s = line.closest_arc(pose[:2])
        remaining = line.arc[-1] - s
        if remaining < 0.02:
            break
        target = line.point_at(s + LOOKAHEAD)
        alpha = math.atan2(target[1] - pose[1], target[0] - pose[0]) - pose[2]
        alpha = wrap_angle(alpha)
        v = speed * max(math.cos(alpha), 0.0) ** 2
        v = min(v, remaining / step_length)  # do not overshoot the end of the path
        dist = max(np.hypot(*(target - pose[:2])), 1e-6)
        omega = 2.0 * math.sin(alpha) / dist * max(v * cfg.v_max, 0.15)  # curvature * speed, rad/s
        a = np.array([v, 0.0, float(min(max(omega / cfg.w_max, -1.0), 1.0))])
        actions.append(a)
        pose = step(pose, a, dt=cfg.dt, v_max=cfg.v_max, w_max=cfg.w_max)
    return np.asarray(actions).reshape(-1, 3)


# ----- start poses --------------------------------------------------------------------


def random_free_pose(scene: Scene, cfg: WorldConfig, rng: np.random.Generator, clearance: float = 0.1) -> np.ndarray:
    """A pose with the robot disc clear of everything, anywhere in a free cell."""
    cells = np.argwhere(scene.free)
    for _ in range(100):
        row, col = cells[rng.integers(len(cells))]
        xy = scene.cell_center(row, col) + rng.uniform(-0.45, 0.45, size=2) * scene.cell_size
        pose = np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])
        if float(sdf(scene.batch, _t(xy[None, None]).float())) >= cfg.robot_radius + clearance:
            return pose
    raise Infeasible("no free start pose")


def _corridor_pose(scene: Scene, cfg: WorldConfig, rng: np.random.Generator) -> tuple[np.ndarray, tuple[int, int], tuple[int, int]]:
    """A pose near a free cell's centre, heading along a free neighbouring direction."""
    n = scene.free.shape[0]
    cells = np.argwhere(scene.free)
    row, col = cells[rng.integers(len(cells))]
    dirs = [d for d in _DIRS if 0 <= row + d[0] < n and 0 <= col + d[1] < n and scene.free[row + d[0], col + d[1]]]
    if not dirs:
        raise Infeasible("isolated cell")
    d = dirs[rng.integers(len(dirs))]
    xy = scene.cell_center(row, col) + rng.uniform(-0.08, 0.08, size=2) * scene.cell_size
    theta = _DIR_HEADING[d] + rng.uniform(-0.15, 0.15)
    return np.array([xy[0], xy[1], theta]), (int(row), int(col)), d


def _is_free(scene: Scene, row: int, col: int) -> bool:
    n = scene.free.shape[0]
    return 0 <= row < n and 0 <= col < n and bool(scene.free[row, col])


def _left_of(d: tuple[int, int]) -> tuple[int, int]:
    return (d[1], -d[0])


def _right_of(d: tuple[int, int]) -> tuple[int, int]:
    return (-d[1], d[0])


# ----- experts ------------------------------------------------------------------------


def task_values(category: str, held_out: bool) -> list:
    """The parameter values ``category`` draws from: the seen ones, or with ``held_out`` only
    those of ``zs_values``. A distance or an angle; a (distance, side) pair for forward_then_turn."""
    if category == "forward_then_turn":
        pairs = [(d, side) for d in FTT_DISTANCES for side in SIDES]
        unseen = [p for p in pairs if p[0] in HELD_OUT_DISTANCES or p in HELD_OUT_FTT_PAIRS]
        return unseen if held_out else [p for p in pairs if p not in unseen]
    grid, unseen = {
        "forward": (FORWARD_DISTANCES, HELD_OUT_DISTANCES),
        "backward": (BACKWARD_DISTANCES, HELD_OUT_DISTANCES),
        "turn_left": (TURN_ANGLES, HELD_OUT_ANGLES),
        "turn_right": (TURN_ANGLES, HELD_OUT_ANGLES),
    }[category]
    return [v for v in grid if (v in unseen) == held_out]


def draw_value(category: str, held_out: bool, rng: np.random.Generator) -> Any:
    """One value of ``task_values(category, held_out)``, uniformly."""
    values = task_values(category, held_out)
    return values[int(rng.integers(len(values)))]


def _expert_open_loop(
    category: str, cfg: WorldConfig, rng: np.random.Generator, held_out: bool = False, value: Any = None
) -> Expert:
    """The expert of a category that needs no perception, for ``value`` or, when None, a value
    drawn uniformly from ``task_values(category, held_out)`` (``draw_value``)."""
    if category == "turn_around":
        return Expert(_turn(180, cfg, 1.0), {})
    if category == "stop":
        return Expert(np.zeros((cfg.horizon, 3)), {})
    if value is None:
        value = draw_value(category, held_out, rng)
    if category == "forward":
        return Expert(_straight(value, cfg, 1.0), {"distance": value})
    if category == "backward":
        return Expert(_straight(value, cfg, -1.0), {"distance": value})
    if category in ("turn_left", "turn_right"):
        return Expert(_turn(value, cfg, 1.0 if category == "turn_left" else -1.0), {"angle": value})
    if category == "forward_then_turn":
        d, side = value
        turn = _turn(90, cfg, 1.0 if side == "left" else -1.0)
        return Expert(np.concatenate([_straight(d, cfg, 1.0), turn]), {"distance": d, "side": side})
    raise ValueError(category)


def _expert_approach(scene: Scene, start: np.ndarray, cfg: WorldConfig, max_range: float) -> Expert:
    ahead, index = _range_ahead(scene, start, max_range)
    if index < 0:
        raise Infeasible("nothing ahead")
    travel = ahead - cfg.robot_radius - cfg.approach_clearance
    if not 0.3 <= travel <= cfg.horizon * cfg.v_max * cfg.dt:
        raise Infeasible("target too close or too far")
    is_wall = index < len(scene.segments) + scene.wall_boxes
    return Expert(_straight(travel, cfg, 1.0), {"target": "wall" if is_wall else "obstacle"})


def _corridor_path(scene: Scene, cell: tuple[int, int], d: tuple[int, int], start: np.ndarray) -> np.ndarray:
    """Cell-centre path that follows the corridor from ``cell`` heading ``d``: straight first,
    else the one free turn; ambiguous junctions are infeasible."""
    points = [start[:2], scene.cell_center(*cell)]
    row, col = cell
    for _ in range(scene.free.shape[0] * 2):
        options = [o for o in (d, _left_of(d), _right_of(d)) if _is_free(scene, row + o[0], col + o[1])]
        if not options:
            break
        if options[0] != d and len(options) > 1:
            raise Infeasible("ambiguous junction")
        d = options[0]
        row, col = row + d[0], col + d[1]
        points.append(scene.cell_center(row, col))
    if len(points) < 3:
        raise Infeasible("corridor too short")
    return np.asarray(points)


def _expert_follow(scene: Scene, cfg: WorldConfig, rng: np.random.Generator) -> tuple[np.ndarray, Expert]:
    if scene.family == "open_room":
        raise Infeasible("no corridor")
    start, cell, d = _corridor_pose(scene, cfg, rng)
    path = _corridor_path(scene, cell, d, start)
    return start, Expert(track_path(path, start, cfg), {})


def _expert_opening(scene: Scene, cfg: WorldConfig, rng: np.random.Generator) -> tuple[np.ndarray, Expert]:
    if scene.family == "open_room":
        raise Infeasible("no corridor")
    start, (row, col), d = _corridor_pose(scene, cfg, rng)
    side = str(rng.choice(SIDES))
    turn = _left_of(d) if side == "left" else _right_of(d)
    if _is_free(scene, row + turn[0], col + turn[1]):
        raise Infeasible("already at an opening")
    points = [start[:2], scene.cell_center(row, col)]
    for _ in range(scene.free.shape[0]):
        row, col = row + d[0], col + d[1]
        if not _is_free(scene, row, col):
            raise Infeasible("no opening on that side")
        points.append(scene.cell_center(row, col))
        if _is_free(scene, row + turn[0], col + turn[1]):
            break
    else:
        raise Infeasible("no opening on that side")
    if np.linalg.norm(points[-1] - start[:2]) > MAX_OPENING_DISTANCE:
        raise Infeasible("the opening is too far to turn into within the horizon")
    while _is_free(scene, row + turn[0], col + turn[1]):
        row, col = row + turn[0], col + turn[1]
        points.append(scene.cell_center(row, col))
    return start, Expert(track_path(np.asarray(points), start, cfg), {"side": side})


def _expert_go_around(scene: Scene, cfg: WorldConfig, rng: np.random.Generator) -> tuple[Scene, np.ndarray, Expert]:
    """Place an obstacle ahead of a free pose and pass it on the side with more clearance."""
    start = random_free_pose(scene, cfg, rng, clearance=0.2)
    heading = np.array([math.cos(start[2]), math.sin(start[2])])
    normal = np.array([-heading[1], heading[0]])  # left
    dist, lateral, radius = rng.uniform(1.0, 1.6), rng.uniform(-0.15, 0.15), rng.uniform(0.15, 0.3)
    if _range_ahead(scene, start, dist + 2.0)[0] < dist + 2.0:
        raise Infeasible("no room to pass an obstacle ahead")
    center = start[:2] + dist * heading + lateral * normal
    scene = Scene(
        family=scene.family,
        segments=scene.segments,
        boxes=scene.boxes,
        circles=np.concatenate([scene.circles, [[center[0], center[1], radius]]]),
        wall_boxes=scene.wall_boxes,
        free=scene.free,
        arena_size=scene.arena_size,
    )
    offset = radius + cfg.robot_radius + 0.3
    best = None
    for sign in (1.0, -1.0):  # left, right
        side_point = center + sign * offset * normal
        if float(sdf(scene.batch, _t(side_point[None, None]).float())) < cfg.robot_radius + CLEARANCE_SLACK:
            continue  # no room on this side: skip tracking it
        path = np.stack([start[:2], center - 0.6 * heading + sign * offset * normal, side_point,
                         center + 0.8 * heading + sign * offset * 0.5 * normal, center + 2.0 * heading])
        actions = track_path(path, start, cfg)
        clearance_m = clearance(scene, expert_poses(actions, start, cfg), cfg.collision_substeps)
        if best is None or clearance_m > best[0]:
            best = (clearance_m, actions)
    if best is None:
        raise Infeasible("no free side")
    return scene, start, Expert(best[1], {})


def sample_task(
    category: str,
    scene: Scene,
    cfg: WorldConfig,
    max_range: float,
    rng: np.random.Generator,
    held_out: bool = False,
    value: Any = None,
) -> tuple[Scene, np.ndarray, Expert]:
    """Sample a start pose and the expert for ``category``, for ``value`` where given, else its value
    drawn from the held-out ones with ``held_out`` (``task_values``); raise ``Infeasible`` if unsafe."""
    if category == "follow_corridor":
        start, expert = _expert_follow(scene, cfg, rng)
    elif category == "take_opening":
        start, expert = _expert_opening(scene, cfg, rng)
    elif category == "go_around":
        scene, start, expert = _expert_go_around(scene, cfg, rng)
    elif category == "approach":
        start = random_free_pose(scene, cfg, rng)
        expert = _expert_approach(scene, start, cfg, max_range)
    else:
        start = random_free_pose(scene, cfg, rng)
        expert = _expert_open_loop(category, cfg, rng, held_out, value)
    actions = expert.actions[: cfg.horizon]
    if len(actions) == 0 or not is_clear(scene, expert_poses(actions, start, cfg), cfg):
        raise Infeasible("expert path collides")
    return scene, start, Expert(actions, expert.task)


def approach_path(scene: Scene, start: np.ndarray, cfg: WorldConfig, rng: np.random.Generator) -> np.ndarray:
    """(horizon + 1, 3) collision-free poses of the motion that brought the robot to ``start``.

    Driven backwards from the start pose and reversed in time; a gentler or
    straighter motion is tried when a bolder one collides, and a robot that stood
    still is the last resort.
    """
    tries = [(rng.uniform(0.4, 0.9), rng.uniform(-0.5, 0.5)) for _ in range(3)]
    tries += [(rng.uniform(0.3, 0.8), 0.0), (0.3, 0.0), (0.1, 0.0)]
    back = np.stack([np.tile([-speed, 0.0, turn], (cfg.horizon, 1)) for speed, turn in tries])  # (N, T, 3)
    poses = np.ascontiguousarray(expert_poses(back, np.tile(start, (len(tries), 1)), cfg)[:, ::-1])  # chronological, ending at start
    clear = np.flatnonzero(is_clear(scene, poses, cfg))
    if len(clear):
        return poses[clear[0]].copy()
    return np.tile(start, (cfg.horizon + 1, 1))
