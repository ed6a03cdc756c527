"""Stage ``plot``: the paper's figures and the Markdown report, from evaluate's outputs and the training logs.

Writes ``--out``/figures/*.png (declared as DVC plots), ``--out``/per_category.csv (the
model's and the blind baseline's per-category test metrics, drawn by ``dvc plots``),
``--out``/report.md, which shows every figure and the metrics against the paper's
numbers, and ``--out``/dvc_plots_template.html, the page that ``dvc plots show`` fills
(``.dvc/config`` names it) with its charting libraries inlined, so that the charts draw
offline. Everything is drawn in memory first and then written together, so a failure
leaves ``--out`` as it was; figures of an earlier run that this run does not draw are
removed. One MLflow stage run (``zstl.tracking``) keeps the report and the
figures as artifacts; the registered planner version that this workspace's or DVC
experiment's alias points at gets the report's artifact URI as its tag ``zstl.report``
(``serving.link_report``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from zstl import tracking

from zstl.reporting import plots

from zstl.reporting import report

from zstl.inference import serving

from zstl.reporting import vega_offline
from zstl.config import Params, load_params, to_dict
from zstl.core.atomic import write_files
from zstl.core.errors import UserError
from zstl.schema.names import TEST, ZS_INSTRUCTIONS, ZS_LAYOUTS

SETS = (TEST, ZS_INSTRUCTIONS, ZS_LAYOUTS)
LOGS = {"trajectory": "train_trajectory.csv", "embedding": "train_embedding.csv"}
DVC_PLOTS_TEMPLATE = "dvc_plots_template.html"


def _read_eval(directory: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    summary_path = directory / "summary.json"
    if not summary_path.is_file():
        raise UserError(f"{summary_path} not found: run `zstl evaluate` (or `dvc repro evaluate`) first")
    missing = [s for s in SETS if not (directory / f"{s}.npz").is_file()]
    if missing:
        raise UserError(f"{directory} has no {', '.join(f'{s}.npz' for s in missing)}: rerun `zstl evaluate`")
    return json.loads(summary_path.read_text()), {s: plots.load_predictions(directory / f"{s}.npz") for s in SETS}


def _data_section(logs: Path) -> dict[str, Any]:
    """Split sizes and generation throughput from the earlier stages' logs, where present."""
    found = {}
    for name in ("split", "generate"):
        path = logs / f"{name}.json"
        if path.is_file():
            found[name] = json.loads(path.read_text())
    return found


def run(params_path: Path, eval: Path, logs: Path, out: Path) -> dict[str, str]:
    params = load_params(params_path)
    every = tracking.flatten(to_dict(params))
    with tracking.start_run("plot", tracking.select(every, ("plot",)), pipeline_params=every) as run:
        drawn = _draw(params, eval, logs, out)
        run.log_artifact(out / "report.md")
        if run.active:
            serving.link_report(run.client, run.run_id, "report.md", serving.alias_for(os.environ.get("DVC_EXP_NAME")))
        for path in drawn.values():
            run.log_artifact(Path(path), "figures")
    return drawn


def _draw(params: Params, eval: Path, logs: Path, out: Path) -> dict[str, str]:
    """Every file is made in memory first, then all are written together (``atomic.write_files``)
    and stale figures removed: a failure while drawing changes nothing in ``out``."""
    summary, predictions = _read_eval(eval)
    summary["data"] = _data_section(logs)
    training_logs = {name: plots.read_log(logs / file) for name, file in LOGS.items()}
    jobs = plots.figure_jobs(summary, predictions, training_logs, params.plot.gallery_per_category)
    figures_dir = out / "figures"
    files = {figures_dir / name: plots.png_bytes(draw(), params.plot.dpi) for name, (_, draw) in jobs.items()}
    files[out / "per_category.csv"] = plots.per_category_table(summary["trajectory"]).to_csv(index=False).encode()
    files[out / DVC_PLOTS_TEMPLATE] = vega_offline.offline_template().encode()
    markdown = report.report_markdown(summary, {caption: f"figures/{name}" for name, (caption, _) in jobs.items()})
    files[out / "report.md"] = markdown.encode()
    write_files(files)
    for stale in set(p.name for p in figures_dir.glob("*.png")) - set(jobs):
        (figures_dir / stale).unlink()
    print(f"plot: {len(jobs)} figures and {out / 'report.md'}")
    return {name: str(figures_dir / name) for name in jobs}
