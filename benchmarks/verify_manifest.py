"""Time the manifest checks of a dataset: SHA-256 of every shard, then the full verified read.

    python benchmarks/verify_manifest.py                       # generates 1,500 samples first
    python benchmarks/verify_manifest.py --data data/generated/main

Prints the size, the seconds to verify the hashes (``zstl.data.reader.verify``) and the seconds
of ``zstl.data.reader.read_table`` (hashes, Parquet page checksums, schema and content checks).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from zstl.schema import keys
from zstl.config import load_params
from zstl.data.reader import read_table, verify
from zstl.data.shards import shard_files
from zstl.data.generation import write_dataset


def best_of(runs: int, func, *args) -> tuple[float, object]:
    """The fastest of ``runs`` calls (the first one also warms the page cache) and its result."""
    times, result = [], None
    for _ in range(runs):
        start = time.perf_counter()
        result = func(*args)
        times.append(time.perf_counter() - start)
    return min(times), result


def report(data: Path, runs: int) -> None:
    hash_s, size = best_of(runs, verify, data)
    read_s, table = best_of(runs, read_table, data)
    print(f"{data}: {len(table)} samples in {len(shard_files(data))} shards, {size / 1e6:.1f} MB")
    print(f"verify SHA-256 of every shard: {hash_s:.3f} s ({size / 1e6 / hash_s:.0f} MB/s)")
    print(f"read_table (hashes, page checksums, schema, content checks): {read_s:.3f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="a dataset directory (default: generate one)")
    parser.add_argument("--samples", type=int, default=1500, help="samples to generate without --data")
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--runs", type=int, default=3, help="timed runs; the best is printed")
    args = parser.parse_args()
    if args.data is not None:
        report(args.data, args.runs)
        return
    params = load_params(args.params)
    with tempfile.TemporaryDirectory() as tmp:
        print(f"generating {args.samples} samples with {params.world.workers} workers ...")
        write_dataset(params, keys.MAIN, args.samples, Path(tmp), params.world.workers)
        report(Path(tmp) / keys.MAIN, args.runs)


if __name__ == "__main__":
    main()
