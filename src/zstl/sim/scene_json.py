"""The scene JSON format: a ``Scene``'s primitives as plain lists, and back, validated.

Metres and radians; the arena is centred at the origin::

    {
      "arena_size": 8.0,                          optional, default: the caller's arena
      "segments": [[x1, y1, x2, y2], ...],        optional thin walls, default: the arena's 4 outer walls
      "walls":    [[cx, cy, hx, hy, yaw], ...],   optional solid walls: centre, half sizes, yaw
      "boxes":    [[cx, cy, hx, hy, yaw], ...],   optional box obstacles (lower than walls in depth)
      "circles":  [[cx, cy, r], ...]              optional cylinders
    }

``zstl predict`` reads it (with a start pose and approach poses beside the scene
fields) and the evaluator stores each sample's scene in it for the figures.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from zstl.core.errors import UserError
from zstl.sim.scene import Scene, outer_walls

SCENE_FIELDS = {"arena_size": None, "segments": 4, "walls": 5, "boxes": 5, "circles": 3}
CUSTOM_FAMILY = "custom"
QUOTED_CHARS = 80  # of a bad value, in an error message


def scene_to_dict(scene: Scene) -> dict[str, Any]:
    """A scene in the JSON schema above (without start and approach)."""
    return {
        "arena_size": float(scene.arena_size),
        "segments": np.asarray(scene.segments).tolist(),
        "walls": np.asarray(scene.boxes[: scene.wall_boxes]).tolist(),
        "boxes": np.asarray(scene.boxes[scene.wall_boxes :]).tolist(),
        "circles": np.asarray(scene.circles).tolist(),
    }


def quoted(value: Any) -> str:
    """``value`` as JSON, cut to ``QUOTED_CHARS`` characters: a bad value in an error message."""
    text = json.dumps(value)
    return text if len(text) <= QUOTED_CHARS else f"{text[: QUOTED_CHARS - 3]}..."


def number_rows(value: Any, name: str, width: int, what: str) -> np.ndarray:
    """A list of ``width``-number lists as an (n, width) array, or a ``UserError``."""
    if not isinstance(value, list):
        raise UserError(f"{name} must be a list of [{what}] lists, got {type(value).__name__}")
    for i, row in enumerate(value):
        numbers = isinstance(row, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in row)
        if not numbers or len(row) != width or not all(math.isfinite(x) for x in row):
            raise UserError(f"{name}[{i}] must be {width} finite numbers [{what}], got {quoted(row)}")
    return np.asarray(value, dtype=np.float64).reshape(-1, width)


_WHAT = {
    "segments": "x1, y1, x2, y2",
    "walls": "cx, cy, hx, hy, yaw",
    "boxes": "cx, cy, hx, hy, yaw",
    "circles": "cx, cy, r",
}


def scene_from_dict(obj: dict[str, Any], default_arena: float, where: str = "scene") -> Scene:
    """Validate and build a ``Scene`` from the scene fields of ``obj``."""
    arena = obj.get("arena_size", default_arena)
    if isinstance(arena, bool) or not isinstance(arena, (int, float)) or not 1.0 <= arena <= 100.0:
        raise UserError(f"{where}: arena_size must be a number of metres in [1, 100], got {quoted(arena)}")
    prim = {name: number_rows(obj.get(name, []), f"{where}: {name}", SCENE_FIELDS[name], _WHAT[name]) for name in _WHAT}
    if "segments" not in obj:
        prim["segments"] = outer_walls(float(arena))
    for name in ("walls", "boxes"):
        if np.any(prim[name][:, 2:4] <= 0):
            raise UserError(f"{where}: {name} half sizes hx, hy must be > 0")
    if np.any(prim["circles"][:, 2] <= 0):
        raise UserError(f"{where}: circles radius r must be > 0")
    return Scene(
        family=CUSTOM_FAMILY,
        segments=prim["segments"],
        boxes=np.concatenate([prim["walls"], prim["boxes"]]),
        circles=prim["circles"],
        wall_boxes=len(prim["walls"]),
        free=np.ones((1, 1), dtype=bool),
        arena_size=float(arena),
    )
