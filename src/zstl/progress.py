"""Progress reporting: a tqdm bar with rate and ETA on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time
from typing import Iterable, Iterator, TypeVar

from tqdm import tqdm

T = TypeVar("T")


def is_terminal() -> bool:
    return sys.stderr.isatty()


def progress(iterable: Iterable[T], total: int, desc: str, unit: str = "it", lines: int = 10) -> Iterator[T]:
    """Yield from ``iterable`` with a progress bar, or about ``lines`` status lines off a terminal."""
    if is_terminal():
        yield from tqdm(iterable, total=total, desc=desc, unit=unit, dynamic_ncols=True, leave=False)
        return
    start = time.perf_counter()
    every = max(total // lines, 1)
    for i, item in enumerate(iterable, 1):
        yield item
        if i % every == 0 or i == total:
            elapsed = time.perf_counter() - start
            rate = i / max(elapsed, 1e-9)
            eta = (total - i) / max(rate, 1e-9)
            print(f"{desc}: {i}/{total} {unit} ({rate:.1f} {unit}/s, ETA {eta:.0f}s)", file=sys.stderr, flush=True)
