"""Where evaluate's open loop spends its time: a cProfile of ``evaluate_open_loop`` on one set.

    python benchmarks/profile_open_loop.py [--samples 128] [--split test] [--top 0]

Runs the open loop of the evaluate stage (every row: the model, the expert, the blind
baseline, the masked protocol, the LiDAR filter and the oracle) on the first
``--samples`` samples of ``data/split/<split>`` with the committed model, under cProfile,
and prints the seconds and share of its phases: the ResNet-18 feature maps, the rest of
the model's planning, the two safety rows' screening, and scoring. Run it alone on the
machine: the shares are what it measures, and other work changes them.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time
from pathlib import Path

import torch

from zstl.config import load_params
from zstl.data.reader import load
from zstl.evaluation import trajectory
from zstl.evaluation.loading import TRAIN_COLUMNS
from zstl.evaluation.pipeline import _guards
from zstl.inference.policy import num_samples, subset
from zstl.models.checkpoint import load_model
from zstl.schema import keys, names

# phase -> (file suffix, function name) whose cumulative time it is
PHASES = {
    "ResNet-18 feature maps": ("evaluation/trajectory.py", "depth_feature_maps"),
    "planning (all rows)": ("evaluation/trajectory.py", "plan_open_loop"),
    "safety filter and oracle": ("evaluation/trajectory.py", "guard_open_loop"),
    "scoring (no-label protocol)": ("evaluation/trajectory.py", "score"),
    "scoring (masked protocol)": ("evaluation/trajectory.py", "score_masked"),
}


def _cumulative(stats: pstats.Stats, suffix: str, function: str) -> float:
    return sum(
        entry[3] for (file, _, name), entry in stats.stats.items() if file.endswith(suffix) and name == function  # type: ignore[attr-defined]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=128)
    parser.add_argument("--split", default="test")
    parser.add_argument("--checkpoint", type=Path, default=Path("models/trajectory"))
    parser.add_argument("--top", type=int, default=0, help="also print the top functions by own time")
    args = parser.parse_args()
    params = load_params("params.yaml")
    data = load(Path("data/split") / args.split)
    data = subset(data, range(min(args.samples, num_samples(data))))
    train = load("data/split/train", columns=list(TRAIN_COLUMNS))
    model, model_params = load_model(args.checkpoint, "trajectory")
    models = {names.MODEL: (model, model_params.lidar.context)}
    guards = {args.split: _guards(params, data)}
    profile = cProfile.Profile()
    start = time.perf_counter()
    profile.enable()
    trajectory.evaluate_open_loop(models, {args.split: data}, train, guards, params.world, params.evaluate)
    profile.disable()
    total = time.perf_counter() - start
    stats = pstats.Stats(profile)
    print(f"open loop, {len(data[keys.CATEGORY])} {args.split} samples: {total:.2f} s ({torch.get_num_threads()} threads)")
    for phase, (suffix, function) in PHASES.items():
        seconds = _cumulative(stats, suffix, function)
        print(f"  {phase}: {seconds:.2f} s ({100 * seconds / total:.0f}%)")
    if args.top:
        stats.sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()
