"""Scenes from stored dataset rows: a loaded dataset's columns -> ``Scene`` or ``SceneBatch``."""

from __future__ import annotations

from typing import Any, Iterable

from zstl.schema import keys
from zstl.sim.geometry import SceneBatch
from zstl.sim.scene import Scene


def scene_at(data: dict[str, Any], i: int, arena_size: float) -> Scene:
    """Rebuild sample ``i``'s ``Scene`` from loaded columns."""
    return Scene(
        family=str(data[keys.FAMILY][i]),
        segments=data[keys.SEGMENTS][i],
        boxes=data[keys.BOXES][i],
        circles=data[keys.CIRCLES][i],
        wall_boxes=int(data[keys.WALL_BOXES][i]),
        free=data[keys.FREE_CELLS][i],
        arena_size=arena_size,
    )


def scene_batch(data: dict[str, Any], indices: Iterable[int]) -> SceneBatch:
    """Padded ``SceneBatch`` of the given samples."""
    idx = list(indices)
    return SceneBatch.from_arrays(
        [data[keys.SEGMENTS][i] for i in idx], [data[keys.BOXES][i] for i in idx], [data[keys.CIRCLES][i] for i in idx]
    )
