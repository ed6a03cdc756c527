"""Train-trajectory throughput at several batch sizes, alternated in one process (printed, not asserted).

    python benchmarks/bench_batch_size.py [--samples 256] [--batch-sizes 16,32] [--repeats 2] [--precision fp32]

Generates ``--samples`` samples with the committed params into a temporary directory and
times train-trajectory (``trajectory.freeze_vision`` as committed, the depth features cached)
at each batch size with ``bench_train.bench_stage``: the mean samples/s of two training
epochs after one warm-up epoch, and the validation pass. The sizes alternate, ``--repeats``
rounds, so a machine whose speed drifts shows it in the rounds rather than in the ratio.
The learning rate is the committed one at every size: this times the arithmetic, not a
training recipe.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

from bench_train import _load, bench_stage
from zstl.config import load_params
from zstl.data.generation import write_dataset
from zstl.schema import keys
from zstl.training.batches import load_split

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", type=Path, default=REPO / "params.yaml")
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--batch-sizes", default="16,32")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--precision", default="fp32", help="auto, fp32 or bf16")
    args = parser.parse_args()
    params = load_params(args.params)
    sizes = [int(s) for s in args.batch_sizes.split(",") if s.strip()]
    rates: dict[int, list[float]] = {size: [] for size in sizes}
    with tempfile.TemporaryDirectory() as tmp:
        write_dataset(params, keys.MAIN, args.samples, Path(tmp), params.world.workers)
        data = load_split(Path(tmp) / keys.MAIN, params.lidar.context)
        print(f"load average {_load()}")
        for _ in range(args.repeats):
            for size in sizes:
                cfg = dataclasses.replace(params.trajectory, batch_size=size, precision=args.precision)
                figures = bench_stage("train-trajectory", dataclasses.replace(params, trajectory=cfg), data, 2)
                rates[size].append(figures["train_per_s"])
                print(f"batch {size}: train {figures['train_per_s']:.1f} samples/s, val {figures['val_per_s']:.1f} samples/s", flush=True)
    first = sizes[0]
    for size in sizes:
        ratios = ", ".join(f"{r / f:.2f}" for r, f in zip(rates[size], rates[first]))
        print(f"batch {size}: train x{ratios} of batch {first}, round by round")
    print(f"load average {_load()}")


if __name__ == "__main__":
    main()
