"""One dataset sample: scene, task, expert, approach path, sensors and instruction.

Each sample is a pure function of ``(seed, dataset, index)``: its random generator is
seeded from those three numbers only, so the bytes written do not depend on the
number of worker processes or on the order in which samples are made.
"""

from __future__ import annotations

import json

import numpy as np

from zstl.schema import keys
from zstl.config import WorldConfig, LidarConfig
from zstl.sim.instructions import CATEGORIES, phrasings, render
from zstl.schema.families import main_families
from zstl.sim.scene import Scene, make_scene
from zstl.sim.sensors import depth_image, lidar_scans
from zstl.sim.tasks import VALUE_CATEGORIES, Infeasible, approach_path, draw_value, expert_poses, sample_task

DATASET_CODES = {keys.MAIN: 0, keys.ZS_INSTRUCTIONS: 1, keys.ZS_LAYOUTS: 2, keys.ZS_VALUES: 3, keys.ZS_VAL: 4}
# the phrasing group of each dataset (``instructions.GROUPS``)
PHRASINGS = {keys.ZS_INSTRUCTIONS: "zs_instructions", keys.ZS_VAL: "zs_val"}
MAX_ATTEMPTS = 500


def sample_rng(seed: int, dataset: str, index: int) -> np.random.Generator:
    return np.random.default_rng([seed, DATASET_CODES[dataset], index])


def _families(cfg: WorldConfig, dataset: str) -> tuple[str, ...]:
    return (cfg.zs_layout_family,) if dataset == keys.ZS_LAYOUTS else main_families(cfg.zs_layout_family)


def sample_category(dataset: str, index: int) -> str:
    """The category of sample ``index``: the categories in turn; ``zs_values`` has those with values only."""
    categories = VALUE_CATEGORIES if dataset == keys.ZS_VALUES else CATEGORIES
    return categories[index % len(categories)]


def _feasible_task(category: str, cfg: WorldConfig, lidar: LidarConfig, dataset: str, rng: np.random.Generator):
    """A scene, start pose and expert of ``category``: new scenes until the expert's path is clear.
    With ``world.uniform_values`` a value task draws its value once, before the first scene, so
    that a long drive, which fewer scenes fit, is as common as a short one."""
    families = _families(cfg, dataset)
    held_out = dataset == keys.ZS_VALUES
    value = draw_value(category, held_out, rng) if cfg.uniform_values and category in VALUE_CATEGORIES else None
    for _ in range(MAX_ATTEMPTS):
        scene = make_scene(families[int(rng.integers(len(families)))], cfg, rng)
        try:
            return sample_task(category, scene, cfg, lidar.max_range, rng, held_out, value)
        except Infeasible:
            continue
    raise RuntimeError(
        f"no feasible {category!r} task in {MAX_ATTEMPTS} scenes of {list(families)}: "
        "check world.arena_size, world.robot_radius and world.max_obstacles"
    )


def pad_actions(actions: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Zero-pad (T, 3) commands to (horizon, 3) and return the 0/1 mask (horizon,)."""
    out = np.zeros((horizon, 3))
    out[: len(actions)] = actions
    mask = np.zeros(horizon)
    mask[: len(actions)] = 1.0
    return out, mask


def scene_columns(scene: Scene) -> dict:
    """The scene's primitives as flat float lists, walls first among the boxes."""
    return {
        keys.SEGMENTS: scene.segments.astype(np.float32).ravel(),
        keys.BOXES: scene.boxes.astype(np.float32).ravel(),
        keys.CIRCLES: scene.circles.astype(np.float32).ravel(),
        keys.WALL_BOXES: scene.wall_boxes,
        keys.FREE_CELLS: scene.free.astype(np.uint8).ravel(),
    }


def make_sample(cfg: WorldConfig, lidar: LidarConfig, seed: int, dataset: str, index: int) -> dict:
    """Build sample ``index`` of ``dataset`` as a row of column name -> value."""
    rng = sample_rng(seed, dataset, index)
    category = sample_category(dataset, index)
    scene, start, expert = _feasible_task(category, cfg, lidar, dataset, rng)
    actions, mask = pad_actions(expert.actions, cfg.horizon)
    poses = expert_poses(actions, start, cfg)  # (51, 3); stays put after the last valid step
    history = approach_path(scene, start, cfg, rng)  # (51, 3), ends at start
    scans = lidar_scans(scene, np.concatenate([history, poses[1:]]), lidar.num_rays, lidar.max_range)
    template = int(rng.choice(phrasings(category, PHRASINGS.get(dataset, "train"))))
    return {
        keys.SAMPLE_ID: f"{dataset}-{index:06d}",
        keys.CATEGORY: category,
        keys.CATEGORY_ID: CATEGORIES.index(category),
        keys.TASK_PARAMS: json.dumps(expert.task, sort_keys=True),
        keys.INSTRUCTION: render(category, expert.task, template, rng),
        keys.TEMPLATE_ID: f"{category}/{template}",
        keys.FAMILY: scene.family,
        **scene_columns(scene),
        keys.START: start.astype(np.float32),
        keys.DEPTH: depth_image(scene, start, cfg.camera).ravel(),
        keys.LIDAR_HISTORY: scans[: cfg.horizon + 1].ravel(),
        keys.LIDAR_FUTURE: scans[cfg.horizon :].ravel(),
        keys.ACTIONS: actions.astype(np.float32).ravel(),
        keys.MASK: mask.astype(np.float32),
        keys.EXPERT_POSES: poses.astype(np.float32).ravel(),
        keys.APPROACH_POSES: history.astype(np.float32).ravel(),
    }

