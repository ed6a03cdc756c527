"""A scene given to the planner: a JSON file or text, read within bounds and checked.

Scene file: the scene fields of ``sim.scene_json`` and::

      "start":    [x, y, theta],                  required: the robot's pose
      "approach": [[x, y, theta], ...]            optional: up to 50 poses driven through before
                                                  "start", oldest first; default: it stood still

Everything a scene can get wrong raises a ``UserError`` naming the problem: more than
``MAX_SCENE_BYTES`` (a file is read up to one byte more, never further), invalid or
unbounded JSON (``zstl.core.inputs``: no NaN, bounded nesting and integer digits), unknown
fields, wrong shapes, more primitives than ``predict.max_primitives``, poses outside the
arena, a start pose inside or within the robot radius of an obstacle.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from zstl.core.errors import UserError
from zstl.core.inputs import MIB, parse_json, read_text
from zstl.schema import keys
from zstl.sim.geometry import sdf
from zstl.sim.scene import Scene
from zstl.sim.scene_json import SCENE_FIELDS, number_rows, scene_from_dict

INPUT_FIELDS = (*SCENE_FIELDS, "start", "approach")
PRIMITIVE_FIELDS = ("segments", "walls", "boxes", "circles")
MAX_SCENE_BYTES = MIB  # a scene of predict.max_primitives (500) primitives is some tens of KB


def read_scene_json(path: Path) -> dict[str, Any]:
    """The checked scene object of the scene file ``path`` (``parse_scene_json``)."""
    return parse_scene_json(read_text(path, "scene file", MAX_SCENE_BYTES), str(path))


def parse_scene_json(text: str, where: str) -> dict[str, Any]:
    """The scene object of a scene JSON text (at most ``MAX_SCENE_BYTES``), its fields checked;
    ``where`` names it in errors."""
    size = len(text.encode("utf-8", "surrogatepass"))
    if size > MAX_SCENE_BYTES:
        raise UserError(f"{where} is {size} bytes long; a scene may have at most {MAX_SCENE_BYTES}")
    return check_scene_object(parse_json(text, where), where)


def check_scene_object(obj: Any, where: str) -> dict[str, Any]:
    """``obj`` if it is a scene object of known fields with a start; ``where`` names it in errors.
    A parsed JSON text, or a dict of the same lists and numbers (``zstl.plan``)."""
    if not isinstance(obj, dict):
        raise UserError(f"{where}: the scene must be a JSON object with the fields {list(INPUT_FIELDS)}")
    unknown = sorted(map(str, set(obj) - set(INPUT_FIELDS)))  # str: a dict's keys need not be
    if unknown:
        raise UserError(f"{where}: unknown field(s) {', '.join(unknown)}; allowed: {', '.join(INPUT_FIELDS)}")
    if "start" not in obj:
        raise UserError(f"{where}: the field 'start' ([x, y, theta]) is required")
    return obj


def _check_primitive_count(obj: dict[str, Any], limit: int, where: str) -> None:
    count = sum(len(obj[f]) for f in PRIMITIVE_FIELDS if isinstance(obj.get(f), list))
    if count > limit:
        raise UserError(f"{where}: the scene has {count} primitives; predict.max_primitives allows {limit}")


def read_scene_file(
    path: Path, default_arena: float, robot_radius: float, max_primitives: int
) -> tuple[Scene, np.ndarray, np.ndarray]:
    """Parse and check a scene JSON file (``scene_from_json`` on its contents)."""
    return scene_from_json(read_scene_json(path), default_arena, robot_radius, max_primitives, str(path))


def scene_from_json(
    obj: dict[str, Any], default_arena: float, robot_radius: float, max_primitives: int, where: str
) -> tuple[Scene, np.ndarray, np.ndarray]:
    """Check a parsed scene object (``parse_scene_json``); ``where`` names it in errors.

    Returns:
        the scene, the start pose (3,) and the approach poses (P, 3) ending at the start.
    """
    _check_primitive_count(obj, max_primitives, where)
    scene = scene_from_dict(obj, default_arena, where=where)
    start = number_rows([obj["start"]], f"{where}: start", 3, "x, y, theta")[0]
    approach = number_rows(obj.get("approach", []), f"{where}: approach", 3, "x, y, theta")
    if len(approach) > keys.NUM_SCANS - 1:
        raise UserError(
            f"{where}: approach has {len(approach)} poses; at most {keys.NUM_SCANS - 1} are used, give the latest ones"
        )
    check_inside(scene, approach, f"{where}: approach")
    check_start(scene, start, robot_radius, where)
    return scene, start, np.concatenate([approach, start[None]])


def check_inside(scene: Scene, poses: np.ndarray, where: str) -> None:
    """Every pose (P, 3) must lie inside the arena."""
    outside = np.flatnonzero(np.any(np.abs(poses[:, :2]) > scene.arena_size / 2, axis=1))
    if len(outside):
        x, y = poses[outside[0], :2]
        raise UserError(f"{where}[{outside[0]}] ({x:.3f}, {y:.3f}) lies outside the {scene.arena_size:g} m arena")


def check_start(scene: Scene, start: np.ndarray, robot_radius: float, where: str) -> None:
    """The robot disc at ``start`` must lie inside the arena and clear of every obstacle."""
    half = scene.arena_size / 2
    if np.any(np.abs(start[:2]) > half - robot_radius):
        raise UserError(
            f"{where}: start ({start[0]:.3f}, {start[1]:.3f}) puts the robot outside the {scene.arena_size:g} m arena"
        )
    clearance = float(sdf(scene.batch, torch.as_tensor(start[None, None, :2], dtype=torch.float32)))
    if clearance < robot_radius:
        raise UserError(
            f"{where}: start ({start[0]:.3f}, {start[1]:.3f}) is inside an obstacle or closer to one than the "
            f"robot radius ({robot_radius} m): clearance {clearance:.3f} m"
        )
