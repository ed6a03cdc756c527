"""Open loop of several experiments' planners on the workspace's own val and zs_val samples.

    python benchmarks/same_samples.py NAME [NAME ...]

An experiment that changes the data (``world.uniform_values``, say) is evaluated by its own
``dvc exp run`` on its own val and zs_val, which are other samples than the committed
planner's. This scores the planners that experiments registered
(``models:/zstl-planner@<alias>``, as ``closed_loop_val.py`` loads them; ``candidate``: the
workspace's) on the workspace's ``data/split/val`` and ``data/generated/zs_val``, with
evaluate's open-loop code and no length given, and prints each planner's pose success per
value category and overall, and its paired difference from the first planner on the same
samples (bootstrap interval, exact McNemar p). Both are selection sets.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from ablation import REPO
from closed_loop_val import _model
from zstl.config import load_params
from zstl.data.reader import load
from zstl.evaluation import stats
from zstl.evaluation.trajectory import aggregate, plan_open_loop, score
from zstl.inference.policy import model_policy
from zstl.schema import keys, names
from zstl.sim.execution import executed_commands
from zstl.sim.tasks import VALUE_CATEGORIES

SETS = {"val": REPO / "data" / "split" / "val", "zs_val": REPO / "data" / "generated" / "zs_val"}


def _pose_success(model: torch.nn.Module, data: dict) -> tuple[dict, np.ndarray]:
    """``aggregate`` of the model's open loop on ``data`` and its per-sample pose success (N,)."""
    params = load_params(REPO / "params.yaml")
    plan = plan_open_loop(model_policy(model), data, "history", params.evaluate.batch_size)
    per_sample = score(data, plan.mu, plan.log_var, executed_commands(plan), params.world, params.evaluate)[0]
    return aggregate(per_sample, data[keys.CATEGORY]), per_sample["pose_success"]


def _paired(outcome: np.ndarray, first: np.ndarray) -> list[str]:
    difference = stats.paired_bootstrap(outcome, first)
    p = stats.mcnemar_exact(outcome, first)
    return [f"{difference.difference_pts:+.1f} [{difference.low_pts:+.1f}, {difference.high_pts:+.1f}]", "<0.001" if p < 0.001 else f"{p:.3f}"]


def main(aliases: list[str]) -> None:
    if not aliases:
        sys.exit("usage: python benchmarks/same_samples.py NAME [NAME ...]")
    torch.set_num_threads(int(os.environ.get("ZSTL_THREADS", "2")))
    header = ["planner", "set", *VALUE_CATEGORIES, "all", "vs first, pts [95%]", "McNemar p"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    sets = {name: load(path) for name, path in SETS.items()}
    first: dict[str, np.ndarray] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for alias in aliases:
            model = _model(alias, Path(tmp))
            for name, data in sets.items():
                result, outcome = _pose_success(model, data)
                first.setdefault(name, outcome)
                cells = [f"{result[names.PER_CATEGORY][c]['pose_success_pct']:.1f}" for c in VALUE_CATEGORIES]
                cells.append(f"{result[names.OVERALL]['pose_success_pct']:.1f}")
                lines.append("| " + " | ".join([alias, name, *cells, *_paired(outcome, first[name])]) + " |")
    print("pose success %, open loop, no length given, on the workspace's samples")
    print("\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1:])
