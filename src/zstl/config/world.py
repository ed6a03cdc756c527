"""The sections of the procedural world and its dataset: ``world`` (with ``world.camera``) and ``split``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

from zstl.config.fields import Bound, Fixed, Fraction, Positive, Upto, require
from zstl.schema import keys
from zstl.schema.families import LayoutFamily


@dataclass(frozen=True)
class CameraConfig:
    """Forward-facing pinhole depth camera on the robot.

    Args:
        image_size: square image side in pixels (224, as in the paper), fixed by the schema.
        fov_deg: horizontal and vertical field of view.
        height: camera height above the floor, m.
        max_depth: depth that maps to 1.0; farther is clipped, m.
        wall_height / box_height / cylinder_height: obstacle heights, m.
    """

    image_size: Annotated[int, Fixed(keys.IMAGE_SIZE)] = keys.IMAGE_SIZE
    fov_deg: Annotated[float, Bound(gt=0, lt=180)] = 90.0
    height: Positive = 0.3
    max_depth: Positive = 8.0
    wall_height: Positive = 1.2
    box_height: Positive = 0.6
    cylinder_height: Positive = 0.8


@dataclass(frozen=True)
class WorldConfig:
    """The procedural world and the generated dataset.

    Args:
        num_samples: size of the main set (5,000 in the paper).
        zs_instructions_samples / zs_layouts_samples / zs_values_samples / zs_val_samples: sizes
            of the zero-shot sets (held-out phrasings, layout family, parameter values, and the
            held-out phrasings for choosing language changes).
        shard_size: samples per Parquet shard.
        workers: generator processes; the bytes written do not depend on it.
        arena_size: side of the square arena, m.
        robot_radius: robot disc radius, m.
        dt: control period, s. horizon: steps per trajectory, fixed by the schema.
        v_max / w_max: physical speeds for a normalised command of 1, m/s and rad/s.
        zs_layout_family: family held out of the main set for ``zs_layouts``.
        approach_clearance: gap between robot and obstacle where ``approach`` stops, m.
        max_obstacles: upper bound of random boxes and cylinders per scene.
        collision_substeps: points per control step at which every collision check samples
            the swept path: the experts' check, the evaluator, the safety filter, predict.
        uniform_values: a task with a value (a distance or an angle) keeps the value it drew
            until a scene and start pose fit it, so every value is as common as every other;
            false: the value is drawn again with each scene, and the long drives that fit
            fewer scenes are rarer (``sim.samples``).
    """

    num_samples: Upto(1_000_000) = 4000  # ~90 KB of disk per sample
    zs_instructions_samples: Upto(100_000, 0) = 500
    zs_layouts_samples: Upto(100_000, 0) = 500
    zs_values_samples: Upto(100_000, 0) = 500
    zs_val_samples: Upto(100_000, 0) = 500
    shard_size: Upto(5_000) = 100  # ~0.3 MB of memory per sample while a shard is built
    workers: Upto(256) = 2
    arena_size: Annotated[float, Bound(ge=4.0, le=50.0)] = 8.0
    robot_radius: Annotated[float, Bound(ge=0.05, le=0.5)] = 0.2
    dt: Positive = 0.1
    horizon: Annotated[int, Fixed(keys.HORIZON)] = keys.HORIZON
    v_max: Positive = 1.0
    w_max: Positive = math.pi / 2
    zs_layout_family: LayoutFamily = "cross"
    approach_clearance: Positive = 0.3
    max_obstacles: Upto(64, 0) = 6
    collision_substeps: Upto(100) = 5
    uniform_values: bool = False
    camera: CameraConfig = field(default_factory=CameraConfig)


@dataclass(frozen=True)
class SplitConfig:
    """Fixed seeded random split of the main set (70/15/15 in the paper)."""

    train: Fraction = 0.7
    val: Fraction = 0.15
    test: Fraction = 0.15

    def __post_init__(self) -> None:
        total = self.train + self.val + self.test
        require(abs(total - 1.0) < 1e-6, f"split.train + split.val + split.test must be 1, got {total}")
