"""Stage ``generate``: the main set, the zero-shot sets and their metadata."""

from __future__ import annotations

from pathlib import Path

from zstl.atomic import write_json
from zstl.config import load_params
from zstl.generation import generate


def run(params_path: Path, out: Path, metrics: Path) -> dict:
    params = load_params(params_path)
    figures = generate(params, out)
    write_json(metrics, figures)
    print(f"generated {figures['samples']} samples in {figures['seconds']} s ({figures['samples_per_second']} samples/s)")
    return figures
