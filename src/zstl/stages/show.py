"""``zstl show``: render one sample of a dataset to PNG (scene, expert path, LiDAR hits and depth image)."""

from __future__ import annotations

from pathlib import Path

from zstl.schema import keys
from zstl.config import load_params
from zstl.data.reader import load
from zstl.core.errors import UserError
from zstl.reporting.render import render_sample


def run(params_path: Path, data: Path, index: int, out: Path) -> None:
    params = load_params(params_path)
    loaded = load(data)
    n = len(loaded[keys.SAMPLE_ID])
    if not 0 <= index < n:
        raise UserError(f"--index {index} is out of range: {data} has {n} samples")
    render_sample(loaded, index, params.world.arena_size, params.world.robot_radius, params.lidar.max_range, out)
    print(f"wrote {out}: {loaded[keys.SAMPLE_ID][index]}")
