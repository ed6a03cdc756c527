"""Peak memory of ``zstl generate`` against the number of samples: it should stay flat.

    python benchmarks/generate_memory.py                    # 200, 400 and 800 samples
    python benchmarks/generate_memory.py --samples 500 2000

Each size runs ``zstl generate`` in a fresh process on the committed params with only the
main set (``world.workers``: 1, so that one process does all the work and its peak RSS is
the whole cost), into a temporary directory, and prints the seconds and the peak resident
memory (``ru_maxrss``) of that process. The shard size stays the committed one, so a
flat column means that nothing is kept per sample beyond a shard.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def peak_rss_mb(params: dict, root: Path) -> tuple[float, float]:
    """Seconds and peak RSS (MB) of one ``zstl generate`` with ``params``, in a child process."""
    path = root / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    code = (
        "import resource, sys; from zstl.cli import main; rc = main(sys.argv[1:]); "
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(rc)"
    )
    args = ["generate", "--params", str(path), "--out", str(root / "out"), "--metrics", str(root / "m.json")]
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, check=True)
    return time.perf_counter() - start, int(done.stdout.split()[-1]) / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, nargs="+", default=[200, 400, 800])
    parser.add_argument("--params", type=Path, default=REPO / "params.yaml")
    args = parser.parse_args()
    raw = yaml.safe_load(args.params.read_text())
    print(f"shard_size {raw['world']['shard_size']}, 1 worker; {resource.getpagesize()} B pages")
    print("samples  seconds  peak RSS (MB)")
    for n in args.samples:
        raw["world"].update(num_samples=n, zs_instructions_samples=0, zs_layouts_samples=0, zs_values_samples=0, zs_val_samples=0, workers=1)
        with tempfile.TemporaryDirectory() as tmp:
            seconds, rss = peak_rss_mb(raw, Path(tmp))
        print(f"{n:7d}  {seconds:7.1f}  {rss:13.0f}")


if __name__ == "__main__":
    main()
