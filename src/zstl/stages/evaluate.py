"""Stage ``evaluate``: trajectory metrics (open and closed loop, with the expert and blind
reference rows), embedding retrieval and latency, on test and the zero-shot sets.

Writes ``trajectory.json``, ``closed_loop.json``, ``embedding.json`` and ``latency.json``
to ``--metrics-dir`` (the headline numbers, compact enough for ``dvc metrics show``) and,
to ``--out``, ``summary.json`` (every metric, per category too) and ``<set>.npz`` (the
model's per-sample plans, for the plot stage). ``--out`` is replaced as a whole, atomically.
"""

from __future__ import annotations

import io
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from zstl import evaluation, keys
from zstl.checkpoint import load_model
from zstl.config import Params, load_params
from zstl.data import atomic_write_bytes, atomic_write_json, load
from zstl.errors import UserError

SETS = ("val", "test", keys.ZS_INSTRUCTIONS, keys.ZS_LAYOUTS)  # val: for choosing configurations
EMBEDDING_SETS = ("test", keys.ZS_INSTRUCTIONS)


def _models(trajectory: Path, future_trajectory: Path | None) -> dict[str, tuple[Any, str]]:
    model, model_params = load_model(trajectory, "trajectory")
    models = {"model": (model, model_params.lidar.context)}
    if future_trajectory is not None:
        future, future_params = load_model(future_trajectory, "trajectory")
        if future_params.lidar.context != "future":
            raise UserError(
                f"--future-trajectory {future_trajectory} was trained with lidar.context={future_params.lidar.context}, expected future"
            )
        models["future_model"] = (future, "future")
    return models


HEADLINE = ("pose_success_pct", "success_pct", "fpe_cm", "heading_error_deg", "collision_free_pct")
DETAIL = ("mpe_cm", "vel_mse", "vel_mae", "nll", "within_1sigma_pct", "within_2sigma_pct")
REFERENCE_ROWS = ("expert", "blind")


def _pick(metrics: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    return {k: metrics[k] for k in names if k in metrics}


def _trajectory_metrics(trajectory: dict[str, Any]) -> dict[str, Any]:
    """Headline metrics of every row on test and its perception categories; the models' on the
    zero-shot sets too, and their detailed metrics on test."""
    out = {}
    for row, sets in trajectory.items():
        model = row not in REFERENCE_ROWS
        test = sets["test"]
        chosen = {"test": test["overall"], "test_word": test["word"], "test_perception": test["perception"]}
        chosen.update({s: r["overall"] for s, r in sets.items() if model and s != "test"})
        out[row] = {s: _pick(m, HEADLINE + (DETAIL if model and s == "test" else ())) for s, m in chosen.items()}
    return out


def _metrics_files(summary: dict[str, Any]) -> dict[str, Any]:
    """The compact tables of ``dvc metrics show``, one file per concern; all else is in summary.json."""
    closed = {
        f"{row}{suffix}": _pick(r[part], HEADLINE)
        for row, r in summary["closed_loop"].items()
        for suffix, part in (("", "overall"), ("_perception", "perception"))
        if row == "model" or not suffix
    }
    embedding = {
        split: {
            "recall_at_1_pct": {direction: r["recall_at_1_pct"] for direction, r in results["sample"].items()},
            "zero_shot_accuracy_pct": results["zero_shot_accuracy_pct"],
        }
        for split, results in summary["embedding"].items()
    }
    latency = {
        "plan_p50_ms": summary["latency"]["plan"]["p50_ms"],
        "plan_p95_ms": summary["latency"]["plan"]["p95_ms"],
        "threads": summary["latency"]["threads"],
    }
    # Each file's content sits under its own key, so the flattened columns say where they come from.
    return {
        "trajectory.json": _trajectory_metrics(summary["trajectory"]),
        "closed_loop.json": {"closed_loop": closed},
        "embedding.json": {"embedding": embedding},
        "latency.json": {"latency": latency},
    }


def _write_out(out: Path, summary: dict[str, Any], arrays: dict[str, dict[str, np.ndarray]]) -> None:
    """Fill a temporary sibling of ``out``, then swap it in."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        atomic_write_json(tmp / "summary.json", summary)
        for split, values in arrays.items():
            buf = io.BytesIO()
            np.savez_compressed(buf, **values)
            atomic_write_bytes(tmp / f"{split}.npz", buf.getvalue())
        os.chmod(tmp, 0o755)
        shutil.rmtree(out, ignore_errors=True)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _closed_loop(
    model: Any, context: str, test: dict[str, Any], open_loop: evaluation.Scored, params: Params
) -> tuple[dict[str, Any], str | None]:
    """Closed-loop results, or none and the reason why."""
    if not params.evaluate.closed_loop_samples:
        return {}, "evaluate.closed_loop_samples is 0"
    if context != "history":
        return {}, "the model uses lidar.context=future, which a robot cannot sense in closed loop"
    return evaluation.evaluate_closed_loop(model, test, open_loop, params.data, params.lidar, params.evaluate), None


def _meta(params: Params, contexts: dict[str, str], closed_loop_note: str | None) -> dict[str, Any]:
    meta = {
        "success_threshold_cm": params.evaluate.success_threshold_cm,
        "heading_threshold_deg": params.evaluate.heading_threshold_deg,
        "collision_substeps": params.evaluate.collision_substeps,
        "replan_every": params.evaluate.replan_every,
        "robot_radius": params.data.robot_radius,
        "arena_size": params.data.arena_size,
        "model_lidar_context": contexts["model"],
        "future_model": "future_model" in contexts,
    }
    if closed_loop_note:
        meta["closed_loop_note"] = closed_loop_note
    return meta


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
    cfg, world = params.evaluate, params.data
    sets = {s: load(splits / s if s in ("val", "test") else generated / s) for s in SETS}
    train = load(splits / "train", columns=[keys.CATEGORY, keys.TASK_PARAMS, keys.ACTIONS])
    models = _models(trajectory, future_trajectory)
    model, context = models["model"]
    results, scored = evaluation.evaluate_open_loop(models, sets, train, world, cfg)
    closed, note = _closed_loop(model, context, sets["test"], scored["test"]["model"], params)
    embedding_model, embedding_params = load_model(embedding, "embedding")
    embedding_results, similarity = evaluation.evaluate_embedding(
        embedding_model,
        embedding_params.lidar.context,
        {s: sets[s] for s in EMBEDDING_SETS},
        train,
        world.held_out_phrasings,
        params.seed,
        cfg.batch_size,
    )
    summary = {
        "meta": _meta(params, {k: c for k, (_, c) in models.items()}, note),
        "trajectory": results,
        "closed_loop": closed,
        "embedding": embedding_results,
        "similarity": similarity,
        "latency": evaluation.measure_latency(model, sets["test"], context, cfg.latency_runs),
    }
    arrays = {s: evaluation.prediction_arrays(sets[s], scored[s], world) for s in SETS}
    for name, content in _metrics_files(summary).items():
        atomic_write_json(metrics_dir / name, content)
    _write_out(out, summary, arrays)
    test = results["model"]["test"]["overall"]
    print(
        f"evaluate: test pose success {test['pose_success_pct']:.1f}%, success {test['success_pct']:.1f}%, "
        f"FPE {test['fpe_cm']:.2f} cm, heading error {test['heading_error_deg']:.1f} deg, "
        f"collision-free {test['collision_free_pct']:.1f}%"
    )
    return summary
