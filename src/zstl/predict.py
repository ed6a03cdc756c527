"""``zstl predict``: plan a trajectory for one scene and one instruction with a trained model.

The scene is a JSON file (schema below) or a sample of a dataset (``--data DIR
--sample-id ID``). The robot's depth image and LiDAR history are rendered from the
scene with ``sim.sensors``, exactly as the generator renders them; for a dataset
sample the stored sensors are used. The plan is printed as JSON and optionally drawn.

Scene JSON schema (metres and radians; the arena is centred at the origin)::

    {
      "arena_size": 8.0,                          optional, default: data.arena_size of the model
      "segments": [[x1, y1, x2, y2], ...],        optional thin walls, default: the arena's 4 outer walls
      "walls":    [[cx, cy, hx, hy, yaw], ...],   optional solid walls: centre, half sizes, yaw
      "boxes":    [[cx, cy, hx, hy, yaw], ...],   optional box obstacles (lower than walls in depth)
      "circles":  [[cx, cy, r], ...],             optional cylinders
      "start":    [x, y, theta],                  required: the robot's pose
      "approach": [[x, y, theta], ...]            optional: up to 50 poses driven through before
                                                  "start", oldest first; default: it stood still
    }

Output (stdout)::

    {"instruction": str, "source": str, "start": [x, y, theta],
     "mu": [[v, 0, omega]] * 50, "sigma": [[.., .., ..]] * 50,   normalised commands
     "poses": [[x, y, theta]] * 51,                             rollout(clamp(mu, -1, 1)) from start
     "min_clearance_m": float, "collision_free": bool}

Bad input (invalid JSON, unknown fields, wrong shapes, a start pose inside or within
the robot radius of an obstacle, an empty or over-long instruction) raises a
``UserError`` naming the problem.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from zstl import keys
from zstl.data import load, scene_at
from zstl.errors import UserError
from zstl.sim.geometry import sdf
from zstl.sim.scene import Scene, outer_walls

SCENE_FIELDS = {"arena_size": None, "segments": 4, "walls": 5, "boxes": 5, "circles": 3}
INPUT_FIELDS = (*SCENE_FIELDS, "start", "approach")
MAX_WORDS = 30  # checked before the model loads; the token limit text.max_length after
CUSTOM_FAMILY = "custom"


# ----- the scene format ---------------------------------------------------------------


def scene_to_dict(scene: Scene) -> dict[str, Any]:
    """A scene in the JSON schema above (without start and approach)."""
    return {
        "arena_size": float(scene.arena_size),
        "segments": np.asarray(scene.segments).tolist(),
        "walls": np.asarray(scene.boxes[: scene.wall_boxes]).tolist(),
        "boxes": np.asarray(scene.boxes[scene.wall_boxes :]).tolist(),
        "circles": np.asarray(scene.circles).tolist(),
    }


def _rows(value: Any, name: str, width: int, what: str) -> np.ndarray:
    """A list of ``width``-number lists as an (n, width) array, or a ``UserError``."""
    if not isinstance(value, list):
        raise UserError(f"{name} must be a list of [{what}] lists, got {type(value).__name__}")
    for i, row in enumerate(value):
        numbers = isinstance(row, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in row)
        if not numbers or len(row) != width or not all(math.isfinite(x) for x in row):
            raise UserError(f"{name}[{i}] must be {width} finite numbers [{what}], got {json.dumps(row)}")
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
        raise UserError(f"{where}: arena_size must be a number of metres in [1, 100], got {json.dumps(arena)}")
    prim = {name: _rows(obj.get(name, []), f"{where}: {name}", SCENE_FIELDS[name], _WHAT[name]) for name in _WHAT}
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


def read_scene_file(path: Path, default_arena: float, robot_radius: float) -> tuple[Scene, np.ndarray, np.ndarray]:
    """Parse and check a scene JSON file.

    Returns:
        the scene, the start pose (3,) and the approach poses (P, 3) ending at the start.
    """
    try:
        obj = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UserError(f"scene file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path} is not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read scene file {path}: {exc}") from None
    if not isinstance(obj, dict):
        raise UserError(f"{path}: the scene must be a JSON object with the fields {list(INPUT_FIELDS)}")
    unknown = sorted(set(obj) - set(INPUT_FIELDS))
    if unknown:
        raise UserError(f"{path}: unknown field(s) {', '.join(unknown)}; allowed: {', '.join(INPUT_FIELDS)}")
    if "start" not in obj:
        raise UserError(f"{path}: the field 'start' ([x, y, theta]) is required")
    scene = scene_from_dict(obj, default_arena, where=str(path))
    start = _rows([obj["start"]], f"{path}: start", 3, "x, y, theta")[0]
    approach = _rows(obj.get("approach", []), f"{path}: approach", 3, "x, y, theta")
    if len(approach) > keys.NUM_SCANS - 1:
        raise UserError(
            f"{path}: approach has {len(approach)} poses; at most {keys.NUM_SCANS - 1} are used, give the latest ones"
        )
    check_start(scene, start, robot_radius, str(path))
    return scene, start, np.concatenate([approach, start[None]])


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


# ----- the instruction ----------------------------------------------------------------


def check_instruction(text: str) -> str:
    """The stripped instruction; empty or more than ``MAX_WORDS`` words is a ``UserError``."""
    text = " ".join(text.split())
    if not text:
        raise UserError("the instruction is empty: give one, e.g. --instruction 'turn left 90 degrees'")
    words = len(text.split())
    if words > MAX_WORDS:
        raise UserError(f"the instruction has {words} words; the word limit is {MAX_WORDS}")
    return text


def check_tokens(text: str, tokenizer: Any, max_length: int) -> None:
    """More tokens than ``text.max_length`` would be cut silently by the encoder: refuse instead."""
    count = len(tokenizer(text)["input_ids"])
    if count > max_length:
        raise UserError(
            f"the instruction is {count} tokens long (with [CLS] and [SEP]); the model's token limit "
            f"text.max_length is {max_length}: shorten it"
        )


# ----- the command --------------------------------------------------------------------


def _dataset_sample(
    data: Path, sample_id: str, lidar_context: str, arena: float
) -> tuple[Scene, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scene, start, approach poses, depth and LiDAR scans of one stored sample."""
    loaded = load(data)
    ids = [str(s) for s in loaded[keys.SAMPLE_ID]]
    if sample_id not in ids:
        raise UserError(f"sample id {sample_id!r} is not in {data} ({len(ids)} samples, e.g. {', '.join(ids[:3])})")
    i = ids.index(sample_id)
    lidar = loaded[keys.LIDAR_COLUMN[lidar_context]][i]
    return (
        scene_at(loaded, i, arena),
        loaded[keys.START][i].astype(np.float64),
        loaded[keys.APPROACH_POSES][i],
        loaded[keys.DEPTH][i],
        lidar,
    )


def _check_sources(scene: Path | None, data: Path | None, sample_id: str | None) -> None:
    if (scene is None) == (data is None):
        raise UserError("give either --scene FILE or --data DIR with --sample-id ID")
    if data is not None and sample_id is None:
        raise UserError("--data needs --sample-id")
    if scene is not None and sample_id is not None:
        raise UserError("--sample-id goes with --data, not with --scene")


def run(
    checkpoint: Path, scene: Path | None, data: Path | None, sample_id: str | None, instruction: str, png: Path | None
) -> dict:
    from zstl.checkpoint import load_model  # the model stack loads only once the input is known to be valid
    from zstl.evaluation import Observation, model_policy, position_spread, sense
    from zstl.kinematics import rollout
    from zstl.metrics import path_clearance

    _check_sources(scene, data, sample_id)
    text = check_instruction(instruction)
    model, params = load_model(checkpoint, "trajectory")
    check_tokens(text, model.text.tokenizer, params.text.max_length)
    world = params.data
    if scene is not None:
        if params.lidar.context != "history":
            raise UserError(
                f"{checkpoint} was trained with lidar.context={params.lidar.context}, which needs the expert's future path: use --data and --sample-id"
            )
        the_scene, start, approach = read_scene_file(scene, world.arena_size, world.robot_radius)
        depth, scans = sense(the_scene, approach, world.camera, params.lidar)
        source = str(scene)
    else:
        the_scene, start, approach, depth, scans = _dataset_sample(
            data, sample_id, params.lidar.context, world.arena_size
        )
        source = f"{data}:{sample_id}"
    obs = Observation(
        rows=np.zeros(1, dtype=int),
        steps=np.zeros(1, dtype=int),
        instruction=[text],
        depth=depth[None],
        lidar=scans[None],
    )
    mu, log_var = model_policy(model)(obs)
    start_t = torch.as_tensor(start[None], dtype=torch.float64)
    poses = rollout(mu.clamp(-1.0, 1.0), start_t, dt=world.dt, v_max=world.v_max, w_max=world.w_max)  # (1, T + 1, 3)
    clearance = float(path_clearance(poses, the_scene.batch, params.evaluate.collision_substeps)[0])
    result = {
        "instruction": text,
        "source": source,
        "start": np.round(start, 5).tolist(),
        "mu": np.round(mu[0].numpy(), 5).tolist(),
        "sigma": np.round(torch.exp(0.5 * log_var[0]).numpy(), 5).tolist(),
        "poses": np.round(poses[0].numpy(), 5).tolist(),
        "min_clearance_m": round(clearance, 5),
        "collision_free": clearance >= world.robot_radius,
    }
    if png is not None:
        from zstl.plots import plan_figure, save_png

        cov = position_spread(mu, log_var, start_t, torch.ones(mu.shape[:2], dtype=mu.dtype), world)[0]
        save_png(
            plan_figure(the_scene, approach, poses[0].numpy(), cov.numpy(), depth, text, world.robot_radius),
            png,
            dpi=110,
        )
    print(json.dumps(result))
    return result
