"""``zstl predict``: plan a trajectory for one scene and one instruction with a trained model.

The scene is a JSON file (``inference.scene_input``: the ``sim.scene_json`` format, plus the
robot's poses) or a sample of a dataset (``--data DIR --sample-id ID``). The robot's depth
image and LiDAR history are rendered from the scene with ``sim.sensors``, exactly as the
generator renders them; for a dataset sample the stored sensors are used. The plan is
screened by the LiDAR-only safety filter (``zstl.inference.safety``, on by default from
``safety.enabled``), executed and printed as JSON (``inference.plan_result``), and optionally
drawn. ``scene_sample``, ``plan`` and ``summary`` are the steps for one sample;
``zstl.inference.serving`` serves the same steps as an MLflow model.

``Planner`` is the command without its I/O: a checkpoint loaded once, ``Planner.predict``
the checks and steps of one run, ``Planner.plan`` the printed dict for a scene given as a
file or as a dict (checked as a file's contents are, by ``check_scene_object``).
``zstl.plan`` plans with a ``cached_planner``: one load per checkpoint file and content.

Everything the input can get wrong is checked before the model is built, and raises
a ``UserError`` naming the problem: the scene (``scene_input``), an empty, over-long or
all-unknown instruction. A plan holding NaN or inf (a broken checkpoint) is refused
(``NonFinitePlan``) before it is screened or executed, and the output is strict JSON: it
can never print ``NaN``.
"""

from __future__ import annotations

import copy
import functools
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from zstl.config import Params, PredictConfig
from zstl.core.errors import UserError
from zstl.core.inputs import read_bytes
from zstl.data.reader import load as load_data
from zstl.inference import DEFAULT_CHECKPOINT
from zstl.inference.plan_result import Planned, summary
from zstl.inference.policy import Observation, Policy, history_poses, model_policy, sense
from zstl.inference.safety import Screened, filter_plan
from zstl.inference.scene_input import check_scene_object, read_scene_json, scene_from_json
from zstl.models.checkpoint import checkpoint_path, digest_path, model_from, read_checkpoint
from zstl.models.text import load_tokenizer
from zstl.schema import keys
from zstl.sim.execution import Plan, execute_plan, position_spread, steps_mask
from zstl.sim.kinematics import execute
from zstl.sim.stored import scene_at

MAX_WORDS = 30
CACHED_PLANNERS = 4  # each holds a model (~100 MB with MiniLM)


# ----- the instruction ----------------------------------------------------------------


def check_instruction(text: str, limits: PredictConfig) -> str:
    """The whitespace-normalised instruction; empty, or over the character or word limit, is a ``UserError``."""
    text = " ".join(text.split())
    if not text:
        raise UserError("the instruction is empty: give one, e.g. --instruction 'turn left 90 degrees'")
    if len(text) > limits.max_instruction_chars:
        raise UserError(
            f"the instruction has {len(text)} characters; predict.max_instruction_chars allows {limits.max_instruction_chars}"
        )
    words = len(text.split())
    if words > MAX_WORDS:
        raise UserError(f"the instruction has {words} words; the word limit is {MAX_WORDS}")
    return text


def check_tokens(text: str, tokenizer: Any, max_length: int) -> None:
    """Refuse what the encoder would cut silently (more than ``text.max_length`` tokens) or could
    not read at all (every token unknown, e.g. emoji only)."""
    ids = tokenizer(text)["input_ids"]
    if len(ids) > max_length:
        raise UserError(
            f"the instruction is {len(ids)} tokens long (with [CLS] and [SEP]); the model's token limit "
            f"text.max_length is {max_length}: shorten it"
        )
    words = [i for i in ids if i not in tokenizer.all_special_ids]
    if not words or all(i == tokenizer.unk_token_id for i in words):
        raise UserError(f"every token of the instruction {text!r} is unknown to the text model: give it in English words")


def checked_instruction(instruction: str, params: Params, tokenizer: Any) -> str:
    """The instruction, whitespace-normalised, after ``check_instruction`` and ``check_tokens``."""
    text = check_instruction(instruction, params.predict)
    check_tokens(text, tokenizer, params.text.max_length)
    return text


# ----- the command --------------------------------------------------------------------


def _dataset_sample(data: Path, sample_id: str, lidar_context: str, arena: float) -> dict[str, Any]:
    """Scene, start, approach poses, depth, the model's LiDAR input and the LiDAR history of one stored sample."""
    loaded = load_data(data)
    ids = [str(s) for s in loaded[keys.SAMPLE_ID]]
    if sample_id not in ids:
        raise UserError(f"sample id {sample_id!r} is not in {data} ({len(ids)} samples, e.g. {', '.join(ids[:3])})")
    i = ids.index(sample_id)
    return {
        "scene": scene_at(loaded, i, arena),
        "start": loaded[keys.START][i].astype(np.float64),
        "approach": loaded[keys.APPROACH_POSES][i],
        "depth": loaded[keys.DEPTH][i],
        "lidar": loaded[keys.LIDAR_COLUMN[lidar_context]][i],
        "history": loaded[keys.LIDAR_HISTORY][i],
        "source": f"{data}:{sample_id}",
    }


def check_scene_context(params: Params, checkpoint: Path | str) -> None:
    """A scene gives the LiDAR history only: a model trained on another ``lidar.context`` can't plan for it."""
    if params.lidar.context != "history":
        raise UserError(
            f"{checkpoint} was trained with lidar.context={params.lidar.context}, which needs the expert's future path: use --data and --sample-id"
        )


def scene_sample(obj: dict[str, Any], params: Params, where: str) -> dict[str, Any]:
    """A parsed scene object (``scene_input.parse_scene_json``), checked, with its depth and LiDAR history rendered:
    the sample ``plan`` takes. ``where`` names the scene in errors and in the plan's ``source``."""
    world = params.world
    scene, start, approach = scene_from_json(obj, world.arena_size, world.robot_radius, params.predict.max_primitives, where)
    depth, scans = sense(scene, approach, world.camera, params.lidar)
    return {
        "scene": scene, "start": start, "approach": approach, "depth": depth, "lidar": scans, "history": scans,
        "source": where,
    }  # fmt: skip


def _check_sources(scene: Path | None, data: Path | None, sample_id: str | None) -> None:
    if (scene is None) == (data is None):
        raise UserError("give either --scene FILE or --data DIR with --sample-id ID")
    if data is not None and sample_id is None:
        raise UserError("--data needs --sample-id")
    if scene is not None and sample_id is not None:
        raise UserError("--sample-id goes with --data, not with --scene")


def _safety_flag(safety: str | bool | None, params: Params) -> bool:
    if safety is None:
        return params.safety.enabled
    if isinstance(safety, bool):
        return safety
    if safety not in ("on", "off"):
        raise UserError(f"--safety must be on or off, got {safety!r}")
    return safety == "on"


def _screen(sample: dict[str, Any], planned: Plan, start: torch.Tensor, params: Params) -> Screened:
    """The safety filter on the plan's executed steps, against the latest scans of the robot's LiDAR history."""
    scans, poses = sample["history"][None], history_poses(sample["approach"])[None]
    world, substeps = params.world, params.world.collision_substeps
    executed = steps_mask(planned.stop, planned.mu.shape[1], planned.mu.dtype)
    return filter_plan(
        planned.mu, planned.log_var, start, scans, poses, world, params.lidar.max_range, params.safety, substeps, executed
    )


class NonFinitePlan(UserError):
    """The model planned NaN or inf: its checkpoint is broken, and nothing of the plan is used."""


def check_finite(planned: Plan, checkpoint: str) -> None:
    """Refuse a plan whose mu or log_var holds NaN or inf, naming the checkpoint that made it."""
    broken = [name for name, values in (("mu", planned.mu), ("log_var", planned.log_var)) if not torch.isfinite(values).all()]
    if broken:
        raise NonFinitePlan(
            f"the model produced non-finite values (NaN or inf) in its plan's {' and '.join(broken)}: "
            f"the checkpoint {checkpoint} is broken; retrain it or restore a good copy"
        )


def inference_policy(model: torch.nn.Module) -> Policy:
    """``model_policy(model)`` for repeated planning: a bfloat16 depth backbone is cast once
    (``DepthEncoder.cast_for_inference``), the plans the same bit for bit; ``model`` is for
    inference only from then on."""
    depth = getattr(model, "depth", None)
    if hasattr(depth, "cast_for_inference"):
        depth.cast_for_inference()
    return model_policy(model)


def plan(
    policy: Policy, params: Params, sample: dict[str, Any], text: str, use_safety: bool, checkpoint: str
) -> Planned:
    """Plan with the model's ``policy`` for one sample (``scene_sample`` or a dataset sample) and a
    checked instruction, refuse a non-finite plan (``check_finite``; ``checkpoint`` names the model),
    screen it with the safety filter when ``use_safety``, and execute it as the evaluator does."""
    obs = Observation(np.zeros(1, dtype=int), np.zeros(1, dtype=int), [text], sample["depth"][None], sample["lidar"][None])
    planned = policy(obs)
    check_finite(planned, checkpoint)
    start = torch.as_tensor(sample["start"][None], dtype=torch.float64)
    if use_safety:
        screened = _screen(sample, planned, start, params)
        commands, poses = screened.commands, execute(screened.commands, start, params.world)
    else:
        screened, (commands, poses) = None, execute_plan(planned, start, params.world)
    return Planned(planned, start, commands, poses, screened)


@dataclass(frozen=True)
class Prediction:
    """One run of ``zstl predict``: the checked instruction, the sample, its plan, and the printed dict."""

    text: str
    sample: dict[str, Any]
    planned: Planned
    summary: dict[str, Any]


class _LazyPolicy:
    """A checkpoint's ``inference_policy``, its model built on the first call."""

    def __init__(self, state: dict[str, Any], params: Params) -> None:
        self._state, self._params, self._policy = state, params, None

    def __call__(self) -> Policy:
        if self._policy is None:
            self._policy = inference_policy(model_from(self._state, self._params))
            self._state = None  # the weights live in the model now
        return self._policy


class Planner:
    """A trajectory checkpoint ready to plan: its params and tokenizer read at once, the model
    built on the first plan, so that bad input is refused before it is built.

    Args:
        checkpoint: a ``train-trajectory`` ``--out`` directory (its ``best.pt``) or a checkpoint
            file; errors name it as given.
    """

    def __init__(self, checkpoint: Path | str = DEFAULT_CHECKPOINT) -> None:
        self.checkpoint = str(checkpoint)
        state, self.params = read_checkpoint(checkpoint, "trajectory")
        self.tokenizer = load_tokenizer(self.params.text.model)
        self.policy = _LazyPolicy(state, self.params)

    def predict(
        self,
        instruction: str,
        scene: Path | str | dict[str, Any] | None = None,
        data: Path | None = None,
        sample_id: str | None = None,
        safety: str | bool | None = None,
    ) -> Prediction:
        """``zstl predict`` for a scene (a file, or a dict checked as a file's contents) or the
        stored sample ``sample_id`` of dataset ``data``; every input is checked before the model is built."""
        text = checked_instruction(instruction, self.params, self.tokenizer)
        use_safety = _safety_flag(safety, self.params)
        if data is None:
            check_scene_context(self.params, self.checkpoint)
            sample = _scene_sample(scene, self.params)
        else:
            sample = _dataset_sample(data, sample_id, self.params.lidar.context, self.params.world.arena_size)
        planned = plan(self.policy(), self.params, sample, text, use_safety, self.checkpoint)
        return Prediction(text, sample, planned, summary(text, sample, planned, self.params))

    def plan(self, scene: Path | str | dict[str, Any], instruction: str, *, safety: bool | None = None) -> dict[str, Any]:
        """The dict ``zstl predict --scene`` prints (see ``zstl.plan``)."""
        if not isinstance(scene, (dict, str, os.PathLike)):
            raise TypeError(f"scene must be a dict or the path of a scene JSON file, got {type(scene).__name__}")
        if not isinstance(instruction, str):
            raise TypeError(f"instruction must be a str, got {type(instruction).__name__}")
        return self.predict(instruction, scene=scene, safety=safety).summary


def _scene_sample(scene: Path | str | dict[str, Any], params: Params) -> dict[str, Any]:
    """``scene_sample`` of a scene dict (named "scene" in errors, as served) or of a scene file."""
    if isinstance(scene, dict):
        return scene_sample(check_scene_object(scene, "scene"), params, "scene")
    return scene_sample(read_scene_json(Path(scene)), params, str(Path(scene)))


def cached_planner(checkpoint: Path | str = DEFAULT_CHECKPOINT) -> Planner:
    """A ``Planner`` for ``checkpoint``, loaded once per resolved path and content: a checkpoint
    retrained (a new SHA-256 file) or changed since is loaded again. The ``CACHED_PLANNERS`` used
    last stay loaded (``_loaded_planner.cache_clear()`` frees them)."""
    path = checkpoint_path(checkpoint).resolve()
    stamp = _stamp(path)
    if stamp is None:  # missing or unreadable: refused by read_checkpoint as zstl predict refuses it
        return Planner(checkpoint)
    planner = copy.copy(_loaded_planner(path, stamp))  # one model, shared by the copies
    planner.checkpoint = str(checkpoint)  # errors name it as this call gives it
    return planner


def _stamp(path: Path) -> tuple[bytes, int, int] | None:
    """The checkpoint's SHA-256 file, and its own size and modification time (a file changed
    without its hash is read again, and refused); None where either can't be read."""
    try:
        stat = path.stat()
        return read_bytes(digest_path(path), "SHA-256 file", 64 * 1024), stat.st_size, stat.st_mtime_ns
    except (OSError, UserError):
        return None


@functools.lru_cache(maxsize=CACHED_PLANNERS)
def _loaded_planner(path: Path, stamp: tuple[bytes, int, int]) -> Planner:
    return Planner(path)  # stamp is the cache's key only


def run(
    checkpoint: Path,
    scene: Path | None,
    data: Path | None,
    sample_id: str | None,
    instruction: str,
    png: Path | None,
    safety: str | None = None,
) -> dict:
    _check_sources(scene, data, sample_id)
    planner = Planner(checkpoint)  # one plan per process: nothing to cache
    prediction = planner.predict(instruction, scene, data, sample_id, safety)
    if png is not None:
        _draw(png, prediction, planner.params)
    print(json.dumps(prediction.summary, allow_nan=False))
    return prediction.summary


def _draw(png: Path, prediction: Prediction, params: Params) -> None:
    from zstl.reporting.plan_figure import plan_figure  # matplotlib loads only when a figure is asked for
    from zstl.reporting.render import save_png

    sample, text, planned = prediction.sample, prediction.text, prediction.planned
    world, screened, mu = params.world, planned.screened, planned.plan.mu
    executed = steps_mask(planned.plan.stop, mu.shape[1], mu.dtype)
    cov = position_spread(mu, planned.plan.log_var, planned.start, executed, world)[0]
    candidates = None if screened is None else (screened.candidate_poses[0].numpy(), screened.clear[0].numpy())
    figure = plan_figure(
        sample["scene"], sample["approach"], planned.poses[0].numpy(), cov.numpy(), sample["depth"], text,
        world.robot_radius, candidates=candidates, stop_step=planned.stop_step(params.evaluate.stop_speed),
    )  # fmt: skip
    save_png(figure, png, dpi=110)
