"""``zstl bench``: throughput figures, printed (not asserted)."""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

from zstl.schema import keys
from zstl.config import load_params
from zstl.data.generation import write_dataset


def run(what: str, params_path: Path, samples: int, workers: int) -> None:
    params = load_params(params_path)
    params = dataclasses.replace(params, world=dataclasses.replace(params.world, workers=workers))
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        write_dataset(params, keys.MAIN, samples, Path(tmp), workers)
        seconds = time.perf_counter() - start
    rate = samples / seconds
    print(f"generate: {samples} samples with {workers} workers in {seconds:.1f} s = {rate:.1f} samples/s")
    print(f"generate: projected time for 5,000 samples: {5000 / rate:.0f} s")
