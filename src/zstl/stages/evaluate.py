"""Stage ``evaluate``: trajectory metrics (open and closed loop, with and without the safety
filter, beside the expert and blind reference rows), embedding retrieval and latency.

Writes the compact tables of ``evaluation.summary`` to ``--metrics-dir`` and, to ``--out``,
``summary.json`` (every metric, per category too) and ``<set>.npz`` (the model's per-sample
plans, for the plot stage). ``--out`` is replaced as a whole, atomically; nothing is written
when a metric is not finite.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from zstl import atomic, keys, names
from zstl.checkpoint import load_model
from zstl.config import load_params
from zstl.data import load
from zstl.errors import UserError
from zstl.evaluation import pipeline, summary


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


def _write_out(out: Path, result: dict[str, Any], arrays: dict[str, dict[str, np.ndarray]]) -> None:
    """``summary.json`` and one ``<set>.npz`` per set, swapped in as a whole."""
    with atomic.replace_dir(out) as build:
        atomic.write_json(build / "summary.json", result)
        for split, values in arrays.items():
            buf = io.BytesIO()
            np.savez_compressed(buf, **values)
            atomic.write_bytes(build / f"{split}.npz", buf.getvalue())


def run(
    params_path: Path,
    splits: Path,
    generated: Path,
    trajectory: Path,
    embedding: Path,
    future_trajectory: Path | None,
    metrics_dir: Path,
    out: Path,
) -> dict[str, Any]:
    params = load_params(params_path)
    sets = {s: load(splits / s if s in (names.VAL, names.TEST) else generated / s) for s in pipeline.SETS}
    train = load(splits / "train", columns=[keys.CATEGORY, keys.TASK_PARAMS, keys.ACTIONS])
    embedding_model, embedding_params = load_model(embedding, "embedding")
    models = _models(trajectory, future_trajectory)
    result, arrays = pipeline.evaluate(params, sets, train, models, (embedding_model, embedding_params.lidar.context))
    summary.check_finite(result)
    for name, content in summary.metrics_files(result).items():
        atomic.write_json(metrics_dir / name, content)
    _write_out(out, result, arrays)
    print(summary.headline(result))
    return result
