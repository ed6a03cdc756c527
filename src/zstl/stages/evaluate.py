"""Stage ``evaluate``: trajectory metrics (open and closed loop, with and without the safety
filter, beside the expert and blind reference rows), embedding retrieval and latency.

Writes the headline of ``evaluation.summary`` to ``--metrics-dir`` and, to ``--out``,
``summary.json`` (every metric, per category too), ``tables.json`` (every aggregate table,
short names) and ``<set>.npz`` (the model's per-sample plans, for the plot stage): the same
bytes for the same params, data and models. Timing (planning and filter latency, each
phase's seconds) goes to MLflow and to ``--timings``, a file outside DVC's care. Everything is computed and the planner registered before anything is
written; then ``--out`` is replaced as a whole and the headline files are written
together: a failure (a metric that is not finite, the registry refusing) changes neither.

One MLflow stage run (``zstl.tracking``) records the sets evaluated (with their DVC
hashes), the headline metrics as ``eval/<name>`` (on the pipeline run too), the tables'
metrics and ``summary.json``. The trajectory planner is logged as an MLflow model and
registered as ``zstl-planner``, aliased ``candidate`` for the workspace and by the
experiment's name under ``dvc exp run`` (``zstl.serving``).
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from mlflow.exceptions import MlflowException

from zstl import tracking

from zstl.core import atomic

from zstl.schema import keys

from zstl.schema import names

from zstl.inference import serving
from zstl.models.checkpoint import load_model
from zstl.config import load_params, to_dict
from zstl.data.reader import load
from zstl.core.errors import UserError
from zstl.evaluation import pipeline, summary
from zstl.core.progress import Phases


def _models(trajectory_dir: Path, future_trajectory: Path | None) -> dict[str, tuple[Any, str]]:
    model, model_params = load_model(trajectory_dir, "trajectory")
    models = {names.MODEL: (model, model_params.lidar.context)}
    if future_trajectory is not None:
        future, future_params = load_model(future_trajectory, "trajectory")
        if future_params.lidar.context != "future":
            raise UserError(
                f"--future-trajectory {future_trajectory} was trained with lidar.context={future_params.lidar.context}, expected future"
            )
        models[names.FUTURE_MODEL] = (future, "future")
    return models


CONTEXTS = {names.VAL: "validation", names.TEST: "testing", names.ZS_INSTRUCTIONS: "zero-shot", names.ZS_LAYOUTS: "zero-shot"}


def _set_paths(splits: Path, generated: Path) -> dict[str, Path]:
    return {s: splits / s if s in (names.VAL, names.TEST) else generated / s for s in pipeline.SETS}


def _out_files(result: dict[str, Any], table: dict[str, Any], arrays: dict[str, dict[str, np.ndarray]]) -> dict[str, bytes]:
    """``--out``'s files by name: ``summary.json``, ``tables.json`` and one ``<set>.npz`` per set."""
    files = {"summary.json": atomic.json_bytes(result), "tables.json": atomic.json_bytes(table)}
    for split, values in arrays.items():
        buf = io.BytesIO()
        np.savez_compressed(buf, **values)
        files[f"{split}.npz"] = buf.getvalue()
    return files


def _write_outputs(out: Path, out_files: dict[str, bytes], metrics_dir: Path, metrics: dict[str, Any]) -> None:
    """``--out`` swapped in as a whole, then the headline files written together (``atomic.write_files``)."""
    with atomic.replace_dir(out) as build:
        atomic.write_files({build / name: data for name, data in out_files.items()})
    atomic.write_files({metrics_dir / name: atomic.json_bytes(content) for name, content in metrics.items()})


def _phase_metrics(phases: Phases) -> dict[str, float]:
    return {f"seconds/{name.replace(' ', '_')}": seconds for name, seconds in phases.seconds.items()}


def _publish(run: tracking.Run, trajectory: Path, result: dict[str, Any], headline: dict[str, Any], train: Path) -> tuple[Any, str]:
    """Register the planner with its model card and tags (``serving.publish``); an MLflow failure
    is one ``error:`` line."""
    alias = serving.alias_for(os.environ.get("DVC_EXP_NAME"))
    uri = run.client.tracking_uri
    try:
        version = serving.publish(run.client, run.run_id, trajectory, uri, alias, summary=result, headline=headline, training_data=train)
        return version, alias
    except MlflowException as exc:
        raise UserError(f"registering the planner as {serving.MODEL_NAME}@{alias} failed: {exc.message}") from None


def run(
    params_path: Path,
    splits: Path,
    generated: Path,
    trajectory: Path,
    embedding: Path,
    future_trajectory: Path | None,
    metrics_dir: Path,
    out: Path,
    timings: Path | None = None,
) -> dict[str, Any]:
    """Everything is computed first, then the planner is registered (the side effect that can
    fail), and only then are ``--out`` and ``--metrics-dir`` written: a failure changes neither."""
    params = load_params(params_path)
    paths = _set_paths(splits, generated)
    sets = {s: load(path) for s, path in paths.items()}
    train = load(splits / "train", columns=[keys.CATEGORY, keys.TASK_PARAMS, keys.ACTIONS])
    embedding_model, embedding_params = load_model(embedding, "embedding")
    models = _models(trajectory, future_trajectory)
    every = tracking.flatten(to_dict(params))
    datasets = {s: (path, CONTEXTS[s]) for s, path in paths.items()}
    with tracking.start_run("evaluate", tracking.select(every, tracking.stage_params("evaluate")), pipeline_params=every, datasets=datasets) as run:
        phases = Phases("evaluate")
        result, arrays = pipeline.evaluate(params, sets, train, models, (embedding_model, embedding_params.lidar.context), phases)
        summary.check_finite(result)
        with phases("latency"):
            latency = summary.latency_table(pipeline.measure_latency(params, sets[names.TEST], *models[names.MODEL]))
        table = summary.tables(result)
        files = summary.metrics_files(table)
        out_files = _out_files(result, table, arrays)
        run.log_headline({k: v for content in files.values() for k, v in tracking.flatten(content).items()})
        run.log_metrics(tracking.flatten(table), step=0)
        run.log_metrics({**{f"latency/{k}": v for k, v in latency.items()}, **_phase_metrics(phases)}, step=0)
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "summary.json").write_bytes(out_files["summary.json"])
            run.log_artifact(Path(tmp) / "summary.json")
        version, alias = _publish(run, trajectory, result, files, splits / "train")
        _write_outputs(out, out_files, metrics_dir, files)
        if timings is not None:
            atomic.write_json(timings, {"latency": latency, "phase_seconds": phases.seconds})
    print(summary.headline(result))
    print(f"evaluate: the planner is {serving.MODEL_NAME} version {version.version}, models:/{serving.MODEL_NAME}@{alias}")
    return result
