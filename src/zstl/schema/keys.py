"""Parquet column names and array shapes of the dataset, as constants.

Every sample is one row. Arrays are stored flattened in fixed-size list columns
(``FIXED_SHAPES``) or, for scene primitives whose count varies, in variable-size
list columns (``PRIMITIVE_WIDTHS``). ``zstl.data.load`` restores the shapes below.
"""

from __future__ import annotations

SCHEMA_VERSION = 1

HORIZON = 50  # action steps per trajectory
NUM_SCANS = HORIZON + 1  # LiDAR scans per sample
NUM_RAYS = 360
IMAGE_SIZE = 224

# string / integer columns
SAMPLE_ID = "sample_id"
CATEGORY = "category"
CATEGORY_ID = "category_id"
TASK_PARAMS = "params"  # JSON text
INSTRUCTION = "instruction"
TEMPLATE_ID = "template_id"
FAMILY = "family"

# scene primitives, variable length, flattened rows of these widths
SEGMENTS = "segments"
BOXES = "boxes"
CIRCLES = "circles"
PRIMITIVE_WIDTHS = {SEGMENTS: 4, BOXES: 5, CIRCLES: 3}
WALL_BOXES = "wall_boxes"  # int: the first this many boxes are walls, the rest obstacles
FREE_CELLS = "free_cells"  # uint8 list of n*n: the layout's free-cell grid, row-major

# fixed-shape arrays
START = "start"  # (3,) x, y, theta of the start pose
DEPTH = "depth"  # (224, 224) in [0, 1]
LIDAR_HISTORY = "lidar_history"  # (51, 360) in [-1, 1]: 50 scans of the approach, then the start scan
LIDAR_FUTURE = "lidar_future"  # (51, 360) in [-1, 1]: the start scan, then 50 scans along the expert path
ACTIONS = "actions"  # (50, 3) normalised [v, 0, omega]
MASK = "mask"  # (50,) 1 for valid steps
EXPERT_POSES = "expert_poses"  # (51, 3) the expert's rollout from the start pose
APPROACH_POSES = "approach_poses"  # (51, 3) the motion that led to the start pose, ending at it

FIXED_SHAPES: dict[str, tuple[int, ...]] = {
    START: (3,),
    DEPTH: (IMAGE_SIZE, IMAGE_SIZE),
    LIDAR_HISTORY: (NUM_SCANS, NUM_RAYS),
    LIDAR_FUTURE: (NUM_SCANS, NUM_RAYS),
    ACTIONS: (HORIZON, 3),
    MASK: (HORIZON,),
    EXPERT_POSES: (HORIZON + 1, 3),
    APPROACH_POSES: (HORIZON + 1, 3),
}

STRING_COLUMNS = (SAMPLE_ID, CATEGORY, TASK_PARAMS, INSTRUCTION, TEMPLATE_ID, FAMILY)
INT_COLUMNS = (CATEGORY_ID, WALL_BOXES)

LIDAR_COLUMN = {"history": LIDAR_HISTORY, "future": LIDAR_FUTURE}

# dataset names written by `generate`, and the split names written by `split`
MAIN = "main"
ZS_INSTRUCTIONS = "zs_instructions"
ZS_LAYOUTS = "zs_layouts"
ZS_VALUES = "zs_values"
ZS_VAL = "zs_val"
SPLITS = ("train", "val", "test")
