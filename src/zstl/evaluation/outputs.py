"""What the evaluate stage writes and logs, from an ``Evaluated`` (``pipeline.evaluate_inputs``).

``--out`` holds ``summary.json`` (every metric, per category too), ``tables.json`` (every
aggregate table, short names) and ``<set>.npz`` (the model's per-sample plans, for the plot
stage): the same bytes for the same params, data and models. The headline files hold
``Evaluated.headline``. ``--out`` is replaced as a whole, then the headline files are
written together. Timing (latency, each phase's seconds) goes to MLflow only, and to the
stage's ``--timings``.
"""

from __future__ import annotations

import io
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from zstl import tracking
from zstl.core import atomic
from zstl.core.progress import Phases
from zstl.evaluation.pipeline import Evaluated

SUMMARY, TABLES = "summary.json", "tables.json"


def out_files(evaluated: Evaluated) -> dict[str, bytes]:
    """``--out``'s files by name: ``summary.json``, ``tables.json`` and one ``<set>.npz`` per set."""
    files = {SUMMARY: atomic.json_bytes(evaluated.summary), TABLES: atomic.json_bytes(evaluated.tables)}
    for split, values in evaluated.arrays.items():
        buf = io.BytesIO()
        np.savez_compressed(buf, **values)
        files[f"{split}.npz"] = buf.getvalue()
    return files


def _phase_metrics(phases: Phases) -> dict[str, float]:
    return {f"seconds/{name.replace(' ', '_')}": seconds for name, seconds in phases.seconds.items()}


def log_run(run: tracking.Run, evaluated: Evaluated, phases: Phases, summary_json: bytes) -> None:
    """The stage run's headline metrics (on the pipeline run too), tables' numbers (not their
    intervals), timing and ``summary.json``."""
    run.log_headline({k: v for content in evaluated.headline.values() for k, v in tracking.flatten(content).items()})
    numbers = {k: v for k, v in tracking.flatten(evaluated.tables).items() if isinstance(v, (int, float))}
    run.log_metrics(numbers, step=0)  # the intervals are lists: summary.json, logged below, holds them
    run.log_metrics({**{f"latency/{k}": v for k, v in evaluated.latency.items()}, **_phase_metrics(phases)}, step=0)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / SUMMARY).write_bytes(summary_json)
        run.log_artifact(Path(tmp) / SUMMARY)


def write_outputs(out: Path, files: dict[str, bytes], headline: dict[Path, Any]) -> None:
    """``out`` swapped in as a whole, then the ``headline`` files (path -> content) written together
    (``atomic.write_files``)."""
    with atomic.replace_dir(out) as build:
        atomic.write_files({build / name: data for name, data in files.items()})
    atomic.write_files({path: atomic.json_bytes(content) for path, content in headline.items()})
