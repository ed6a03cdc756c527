"""Stage ``plot``: the paper's figures and the Markdown report, from evaluate's outputs and the training logs.

Writes the figures into ``--figures`` (declared as DVC plots), ``--per-category`` (the
model's and the blind baseline's per-category test metrics, drawn by ``dvc plots``),
``--report``, which shows every figure and the metrics against the paper's numbers, and
``--template``, the page that ``dvc plots show`` fills (``.dvc/config`` names it) with its
charting libraries inlined, so that the charts draw offline (``reporting.plot_files``:
a failure leaves the outputs as they were). One MLflow stage run (``zstl.tracking``) keeps
the report and the figures as artifacts; the registered planner version that this
workspace's or DVC experiment's alias points at gets the report's artifact URI as its
tag ``zstl.report`` (``registry.link_report``).
"""

from __future__ import annotations

import os
from pathlib import Path

from zstl import tracking
from zstl.config import load_params, to_dict
from zstl.inference import registry
from zstl.reporting.plot_files import PlotInputs, PlotOutputs, draw


def run(
    params_path: Path,
    eval: Path,
    train_trajectory_log: Path,
    train_embedding_log: Path,
    split_metrics: Path,
    generate_metrics: Path,
    report: Path,
    per_category: Path,
    template: Path,
    figures: Path,
) -> dict[str, str]:
    params = load_params(params_path)
    every = tracking.flatten(to_dict(params))
    inputs = PlotInputs(
        eval,
        {"trajectory": train_trajectory_log, "embedding": train_embedding_log},
        {"split": split_metrics, "generate": generate_metrics},
    )
    outputs = PlotOutputs(report, per_category, template, figures)
    with tracking.start_run("plot", tracking.select(every, tracking.stage_params("plot")), pipeline_params=every) as run:
        drawn = draw(inputs, outputs, dpi=params.plot.dpi, gallery_per_category=params.plot.gallery_per_category)
        run.log_artifact(report)
        if run.active:
            registry.link_report(run.client, run.run_id, report.name, registry.alias_for(os.environ.get("DVC_EXP_NAME")))
        for path in drawn.values():
            run.log_artifact(Path(path), "figures")
    return drawn
