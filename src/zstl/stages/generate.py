"""Stage ``generate``: the main set, the zero-shot sets and their metadata.

``--metrics`` gets what the params determine (samples, workers, diversity), so that the
same params give the same bytes; ``--timings``, a file outside DVC's care, the seconds
and samples/s.
"""

from __future__ import annotations

from pathlib import Path

from zstl.core.atomic import write_json
from zstl.config import load_params
from zstl.data.generation import generate


def run(params_path: Path, out: Path, metrics: Path, timings: Path | None = None) -> dict:
    params = load_params(params_path)
    figures, times = generate(params, out)
    write_json(metrics, figures)
    if timings is not None:
        write_json(timings, times)
    print(f"generated {figures['samples']} samples in {times['seconds']} s ({times['samples_per_second']} samples/s)")
    return {**figures, **times}
