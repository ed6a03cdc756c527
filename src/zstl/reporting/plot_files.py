"""The plot stage's files: evaluate's outputs and the logs read, every output drawn in memory, then written.

Every file is made in memory first, then all are written together (``atomic.write_files``)
and figures of an earlier run that this run does not draw are removed: a failure while
drawing changes none of the outputs. The report links the figures relative to itself.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from zstl.core.atomic import write_files
from zstl.core.errors import UserError
from zstl.reporting import plots, report, tables, vega_offline
from zstl.reporting.render import png_bytes
from zstl.schema.names import TEST, ZERO_SHOT_SETS

SETS = (TEST, *ZERO_SHOT_SETS)


@dataclass(frozen=True)
class PlotInputs:
    """What the plot stage reads: evaluate's directory (``summary.json``, ``<set>.npz``) and the logs."""

    eval: Path
    training_logs: Mapping[str, Path]  # "trajectory", "embedding" -> per-epoch CSV
    data_logs: Mapping[str, Path]  # "split", "generate" -> their stage's metrics JSON, read where present


@dataclass(frozen=True)
class PlotOutputs:
    """What the plot stage writes: the report, the per-category CSV, ``dvc plots``' page and the figures."""

    report: Path
    per_category: Path
    template: Path
    figures: Path  # directory of the PNGs


def load_predictions(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def read_eval(directory: Path) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """Evaluate's ``summary.json`` and the per-sample predictions of each set."""
    summary_path = directory / "summary.json"
    if not summary_path.is_file():
        raise UserError(f"{summary_path} not found: run `zstl evaluate` (or `dvc repro evaluate`) first")
    missing = [s for s in SETS if not (directory / f"{s}.npz").is_file()]
    if missing:
        raise UserError(f"{directory} has no {', '.join(f'{s}.npz' for s in missing)}: rerun `zstl evaluate`")
    return json.loads(summary_path.read_text()), {s: load_predictions(directory / f"{s}.npz") for s in SETS}


def read_data_logs(paths: Mapping[str, Path]) -> dict[str, Any]:
    """Split sizes and generation throughput from the earlier stages' logs, where present."""
    return {name: json.loads(Path(path).read_text()) for name, path in paths.items() if Path(path).is_file()}


def draw(inputs: PlotInputs, outputs: PlotOutputs, *, dpi: int, gallery_per_category: int) -> dict[str, str]:
    """Draw and write every output; returns figure file name -> the path written.

    ``gallery_per_category``: the plans per row of the galleries (best, median, worst for 3).
    """
    summary, predictions = read_eval(inputs.eval)
    summary["data"] = read_data_logs(inputs.data_logs)
    training_logs = {name: plots.read_log(path) for name, path in inputs.training_logs.items()}
    jobs = plots.figure_jobs(summary, predictions, training_logs, gallery_per_category)
    files = {outputs.figures / name: png_bytes(make(), dpi) for name, (_, make) in jobs.items()}
    files[outputs.per_category] = tables.per_category_csv(summary["trajectory"])
    files[outputs.template] = vega_offline.offline_template().encode()
    relative = Path(os.path.relpath(outputs.figures, outputs.report.parent)).as_posix()
    figures = {caption: f"{relative}/{name}" for name, (caption, _) in jobs.items()}
    files[outputs.report] = report.report_markdown(summary, figures).encode()
    write_files(files)
    for stale in set(p.name for p in outputs.figures.glob("*.png")) - set(jobs):
        (outputs.figures / stale).unlink()
    print(f"plot: {len(jobs)} figures and {outputs.report}")
    return {name: str(outputs.figures / name) for name in jobs}
