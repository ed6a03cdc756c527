"""Progress reporting: a tqdm bar with rate and ETA on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterable, Iterator, TypeVar

from tqdm import tqdm

T = TypeVar("T")


def is_terminal() -> bool:
    return sys.stderr.isatty()


def progress(
    iterable: Iterable[T], total: int, desc: str, unit: str = "it", lines: int = 10, size: Callable[[T], int] | None = None
) -> Iterator[T]:
    """Yield from ``iterable`` with a progress bar, or about ``lines`` status lines off a terminal.

    ``size(item)`` is how many units an item counts for (1 by default), so that a
    stream of shards can report samples/s.
    """
    size = size or (lambda _: 1)
    if is_terminal():
        with tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, leave=False) as bar:
            for item in iterable:
                yield item
                bar.update(size(item))
        return
    start, done, next_line = time.perf_counter(), 0, max(total // lines, 1)
    for item in iterable:
        yield item
        done += size(item)
        if done >= next_line or done >= total:
            next_line = done + max(total // lines, 1)
            rate = done / max(time.perf_counter() - start, 1e-9)
            eta = (total - done) / max(rate, 1e-9)
            print(f"{desc}: {done}/{total} {unit} ({rate:.1f} {unit}/s, ETA {eta:.0f}s)", file=sys.stderr, flush=True)


class Phases:
    """A stage's phases, each announced on stderr and timed: ``with phases("closed loop, test"):``.

    ``seconds`` maps each finished phase to its wall-clock seconds (timing: kept out of
    anything DVC hashes)."""

    def __init__(self, stage: str) -> None:
        self.stage, self.seconds = stage, {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        print(f"{self.stage}: {name} ...", file=sys.stderr, flush=True)
        start = time.perf_counter()
        yield
        self.seconds[name] = round(time.perf_counter() - start, 2)
        print(f"{self.stage}: {name} done in {self.seconds[name]:.1f} s", file=sys.stderr, flush=True)
