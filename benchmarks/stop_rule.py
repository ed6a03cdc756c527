"""Where a stop-head plan ends: the first step under a running probability of 0.5
(``zstl.sim.execution``), under other thresholds, and at the rounded expected number of running
steps, scored on a split with no length given.

    python benchmarks/stop_rule.py [--checkpoint models/trajectory] [--data data/split/val]

Prints each rule's pose success (overall and for the categories whose misses are the stop step)
and stop-on-time rate through the evaluator's ``score``, and how often its stop step equals the
expert's number of valid steps. Choose on ``val``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from zstl.schema import keys
from zstl.models.checkpoint import load_model
from zstl.data.reader import load
from zstl.evaluation.trajectory import score
from zstl.sim.execution import Plan, executed_commands, stop_from_running
from zstl.inference.policy import model_batch, stored_observation, to_tensor


# running-probability thresholds scored; 0.5 is the rule plans are executed with
THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7)
# the categories whose misses are the stop step
STOP_CATEGORIES = ("forward", "backward", "approach")


def _decode(model: torch.nn.Module, data: dict, context: str, batch_size: int = 64) -> tuple[torch.Tensor, ...]:
    """mu, log_var (N, T, 3) and the running logits (N, T) of every sample at its start pose."""
    n, parts = len(data[keys.SAMPLE_ID]), []
    for a in range(0, n, batch_size):
        obs = stored_observation(data, np.arange(a, min(a + batch_size, n)), context)
        with torch.inference_mode():
            parts.append(model.decode(model.tokens(model_batch(obs)))[:3])
    mu, log_var, running = (torch.cat(p) for p in zip(*parts))
    return mu.double(), log_var.double(), running


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=Path("models/trajectory"))
    parser.add_argument("--data", type=Path, default=Path("data/split/val"))
    args = parser.parse_args()
    model, params = load_model(args.checkpoint, "trajectory")
    if not params.trajectory.stop_head:
        raise SystemExit(f"error: {args.checkpoint} has no stop head (trajectory.stop_head: false)")
    data = load(args.data)
    mu, log_var, running = _decode(model, data, params.lidar.context)
    rules = {
        **{f"first step under {t}": stop_from_running(running, t) for t in THRESHOLDS},
        "round(sum of p)": torch.sigmoid(running).sum(1).round().long(),
    }
    expert = to_tensor(data[keys.MASK]).sum(1).round().long()
    categories = np.asarray(data[keys.CATEGORY])
    for name, stop in rules.items():
        per_sample = score(data, mu, log_var, executed_commands(Plan(mu, log_var, stop)), params.world, params.evaluate)[0]
        pose = np.asarray(per_sample["pose_success"])  # (N,) 0/1
        by_category = ", ".join(f"{c} {100 * pose[categories == c].mean():.1f}" for c in STOP_CATEGORIES)
        print(
            f"{name:22s} pose success {100 * pose.mean():.1f}%, "
            f"stop on time {100 * per_sample['stop_on_time'].mean():.1f}%, "
            f"stop step = the expert's length {100 * (stop == expert).double().mean():.1f}% of {len(stop)} ({args.data}); "
            f"{by_category}"
        )


if __name__ == "__main__":
    main()
