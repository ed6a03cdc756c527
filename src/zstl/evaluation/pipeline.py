"""Everything the evaluate stage reports, from loaded sets and models: the library side of the stage."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from zstl.schema import keys

from zstl.schema import names
from zstl.config import Params
from zstl.evaluation import closed_loop, embedding, latency, summary, trajectory
from zstl.evaluation.guards import Guard, lidar_guard, oracle_guard
from zstl.evaluation.loading import SETS, Inputs
from zstl.inference.policy import subset
from zstl.core.progress import Phases

EMBEDDING_SETS = (names.TEST, names.ZS_INSTRUCTIONS)
ZERO_SHOT_SETS = (names.ZS_INSTRUCTIONS, names.ZS_LAYOUTS)  # closed loop runs on test and on these


def _guards(params: Params, data: dict[str, Any]) -> dict[str, Guard]:
    """The safety rows' guards for one set: the LiDAR filter, and the privileged oracle."""
    substeps = params.world.collision_substeps
    return {
        names.MODEL_SAFETY: lidar_guard(params.world, params.lidar, params.safety, substeps),
        names.MODEL_ORACLE: oracle_guard(data, params.world, params.safety, substeps),
    }


def _closed_loop_note(context: str, params: Params) -> str | None:
    """Why closed loop cannot run, or None."""
    if not params.evaluate.closed_loop_samples:
        return "evaluate.closed_loop_samples is 0"
    if context != "history":
        return "the model uses lidar.context=future, which a robot cannot sense in closed loop"
    return None


def _closed_loop(model: Any, data: dict[str, Any], open_loop: Any, params: Params, expert: bool, split: str) -> dict[str, Any]:
    """Closed-loop results on ``evaluate.closed_loop_samples`` of the set's samples."""
    rows = closed_loop.closed_loop_rows(len(data[keys.SAMPLE_ID]), params.evaluate.closed_loop_samples)
    guards = _guards(params, subset(data, rows))
    world, cfg = params.world, params.evaluate
    desc = f"evaluate: closed loop, {split}"
    return closed_loop.evaluate_closed_loop(model, data, rows, open_loop, guards, world, params.lidar, cfg, expert, desc)


def shared_depth_features(
    embedding_model: torch.nn.Module, model: torch.nn.Module, scored: dict[str, dict[str, Any]]
) -> dict[str, torch.Tensor]:
    """The model row's open-loop depth feature maps of ``EMBEDDING_SETS``, where the embedding model's
    backbone computes the same bits (``DepthEncoder.same_features``: the trajectory model's frozen
    backbone is the embedding model's), so the embedding phase need not encode those images again."""
    if not embedding_model.depth.same_features(model.depth):
        return {}
    return {s: scored[s][names.MODEL].depth_features for s in EMBEDDING_SETS}


def evaluate(
    params: Params,
    sets: dict[str, dict[str, Any]],
    train: dict[str, Any],
    models: dict[str, tuple[torch.nn.Module, str]],
    embedding_model: tuple[torch.nn.Module, str],
    phases: Phases | None = None,
) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """Every section of evaluate's summary, and the per-set arrays of the figures: the same
    for the same params, data and models (no timing; ``measure_latency`` times).

    Args:
        sets: the evaluated sets by name (``SETS``); train: the training set's categories,
            task parameters and actions (the blind baseline, the zero-shot prompts).
        models: row name -> (trajectory model, its lidar.context); embedding_model likewise.
        phases: announces and times the phases (open loop, closed loop per set, embedding).
    """
    phases = phases or Phases("evaluate")
    world, cfg, (model, context) = params.world, params.evaluate, models[names.MODEL]
    guards = {split: _guards(params, data) for split, data in sets.items()}
    with phases("open loop"):
        results, scored = trajectory.evaluate_open_loop(models, sets, train, guards, world, cfg)
    note = _closed_loop_note(context, params)
    closed, zero_shot = {}, {}
    if not note:
        with phases(f"closed loop {names.TEST}"):
            closed = _closed_loop(model, sets[names.TEST], scored[names.TEST][names.MODEL], params, True, names.TEST)
        for split in ZERO_SHOT_SETS:
            with phases(f"closed loop {split}"):
                zero_shot[split] = _closed_loop(model, sets[split], scored[split][names.MODEL], params, False, split)
    with phases("embedding"):
        embedding_results, similarity = embedding.evaluate_embedding(
            *embedding_model, {s: sets[s] for s in EMBEDDING_SETS}, train, params.seed, cfg.batch_size,
            shared_depth_features(embedding_model[0], model, scored),
        )
    result = {
        "meta": summary.meta(params, {k: c for k, (_, c) in models.items()}, note),
        "trajectory": results,
        "closed_loop": closed,
        "closed_loop_zero_shot": zero_shot,
        "embedding": embedding_results,
        "similarity": similarity,
    }
    return result, {s: trajectory.prediction_arrays(sets[s], scored[s], world) for s in SETS}


def measure_latency(params: Params, test: dict[str, Any], model: torch.nn.Module, context: str) -> dict[str, Any]:
    """Planning and safety-filter latency, batch 1, on the test set's first samples: timing."""
    timings = latency.measure_latency(model, test, context, params.evaluate.latency_runs)
    timings["safety"] = latency.measure_safety_latency(
        model, test, params.world, params.lidar, params.safety, params.world.collision_substeps, params.evaluate.latency_runs
    )
    return timings


@dataclass(frozen=True)
class Evaluated:
    """Everything the evaluate stage reports: the same for the same params, data and models, but ``latency``."""

    summary: dict[str, Any]  # every section (summary.json)
    arrays: dict[str, dict[str, np.ndarray]]  # set name -> the per-sample arrays of the figures (<set>.npz)
    tables: dict[str, Any]  # every aggregate table, short names (summary.tables)
    headline: dict[str, Any]  # the headline metrics files' contents by name (summary.metrics_files)
    latency: dict[str, Any]  # planning and filter latency (summary.latency_table): timing


def evaluate_inputs(params: Params, inputs: Inputs, phases: Phases) -> Evaluated:
    """``evaluate`` on the loaded ``inputs``, every metric checked finite (``summary.check_finite``),
    then the latency measured and the tables made."""
    result, arrays = evaluate(params, inputs.sets, inputs.train, inputs.models, inputs.embedding_model, phases)
    summary.check_finite(result)
    with phases("latency"):
        timing = summary.latency_table(measure_latency(params, inputs.sets[names.TEST], *inputs.models[names.MODEL]))
    tables = summary.tables(result)
    return Evaluated(result, arrays, tables, summary.metrics_files(tables), timing)
