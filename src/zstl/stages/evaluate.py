"""Stage ``evaluate``: trajectory metrics (open and closed loop, with and without the safety
filter, beside the expert and blind reference rows), embedding retrieval and latency.

Writes the headline files (``--trajectory-metrics``, ``--safety-metrics``,
``--reference-metrics``, ``--embedding-metrics``), ``--out`` (``evaluation.outputs``) and
the timing to ``--timings``, outside DVC's care. One MLflow stage run records the sets, the
metrics and ``summary.json``; the planner is registered as ``zstl-planner``
(``inference.registry``). Everything is computed and the planner registered before anything
is written: a failure (a metric that is not finite, the registry refusing) changes neither.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from zstl import tracking
from zstl.config import load_params, to_dict
from zstl.core import atomic
from zstl.core.progress import Phases
from zstl.evaluation import loading, outputs, pipeline, summary
from zstl.inference import registry


def run(
    params_path: Path, train: Path, val: Path, test: Path, zs_instructions: Path, zs_layouts: Path,
    zs_values: Path, zs_val: Path,
    trajectory: Path, embedding: Path, future_trajectory: Path | None,
    trajectory_metrics: Path, safety_metrics: Path, reference_metrics: Path, embedding_metrics: Path,
    out: Path, timings: Path | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Evaluate and register the planner, then write ``out`` and each headline file, its content
    (``summary.metrics_files``) named by its argument."""
    params = load_params(params_path)
    sets = dict(zip(loading.SETS, (val, test, zs_instructions, zs_layouts, zs_values, zs_val)))
    inputs = loading.load_inputs(sets, train, trajectory, embedding, future_trajectory)
    every = tracking.flatten(to_dict(params))
    tracked = tracking.select(every, tracking.stage_params("evaluate"))
    with tracking.start_run("evaluate", tracked, pipeline_params=every, datasets=inputs.datasets) as run:
        phases = Phases("evaluate")
        evaluated = pipeline.evaluate_inputs(params, inputs, phases)
        files = outputs.out_files(evaluated)
        outputs.log_run(run, evaluated, phases, files[outputs.SUMMARY])
        version, alias = registry.publish_from_stage(run, trajectory, evaluated.summary, evaluated.headline, inputs.training_data)
        paths = {"trajectory": trajectory_metrics, "safety": safety_metrics, "reference": reference_metrics, "embedding": embedding_metrics}
        outputs.write_outputs(out, files, {path: evaluated.headline[name] for name, path in paths.items()})
        if timings is not None:
            atomic.write_json(timings, {"latency": evaluated.latency, "phase_seconds": phases.seconds})
    print(summary.headline(evaluated.summary))
    print(f"evaluate: the planner is {registry.MODEL_NAME} version {version.version}, models:/{registry.MODEL_NAME}@{alias}")
    return evaluated.summary
