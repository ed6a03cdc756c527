"""Seconds of evaluate's closed loop on test, with and without the open-loop first plans.

    python benchmarks/bench_closed_loop.py [REPEATS]    # default 2

Runs ``evaluation.closed_loop.evaluate_closed_loop`` exactly as evaluate does on test (the
committed ``models/trajectory``, ``evaluate.closed_loop_samples`` rows, the model, expert and
both safety rows), alternately as it is (the model rows start from their open-loop plans)
and with ``first_plan`` withheld (every robot observes and plans at step 0 too), and prints
each run's seconds with its pose success per row, then the median of each.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
import torch

from ablation import REPO
from zstl.config import load_params
from zstl.data.reader import load
from zstl.evaluation import closed_loop
from zstl.evaluation.pipeline import _guards
from zstl.evaluation.trajectory import Scored, plan_open_loop, score
from zstl.inference.policy import model_policy, subset
from zstl.models.checkpoint import load_model
from zstl.sim.execution import executed_commands


def _without_first_plan(run: Any) -> Any:
    def call(*args: Any, **kwargs: Any) -> Any:
        return run(*args, **{**kwargs, "first_plan": None})

    return call


def main(repeats: int) -> None:
    params = load_params(REPO / "params.yaml")
    model, _ = load_model(REPO / "models" / "trajectory", "trajectory")
    data = load(REPO / "data" / "split" / "test")
    plan = plan_open_loop(model_policy(model), data, "history", params.evaluate.batch_size)
    commands = executed_commands(plan)
    per_sample, poses = score(data, plan.mu, plan.log_var, commands, params.world, params.evaluate)
    open_loop = Scored(per_sample, plan, commands, poses)
    rows = closed_loop.closed_loop_rows(len(data["sample_id"]), params.evaluate.closed_loop_samples)
    as_is = closed_loop.closed_loop
    seconds: dict[str, list[float]] = {"first plans": [], "no first plans": []}
    print(f"{len(rows)} test samples, {torch.get_num_threads()} threads")
    for _ in range(repeats):
        for mode in seconds:
            closed_loop.closed_loop = as_is if mode == "first plans" else _without_first_plan(as_is)
            guards = _guards(params, subset(data, rows))
            start = time.perf_counter()
            out = closed_loop.evaluate_closed_loop(
                model, data, rows, open_loop, guards, params.world, params.lidar, params.evaluate, True, mode
            )
            seconds[mode].append(time.perf_counter() - start)
            rates = {row: round(r["overall"]["pose_success_pct"], 1) for row, r in out.items()}
            print(f"{mode}: {seconds[mode][-1]:.1f} s, pose success % {rates}", flush=True)
    closed_loop.closed_loop = as_is
    medians = {mode: float(np.median(s)) for mode, s in seconds.items()}
    print(f"median: {medians['first plans']:.1f} s with first plans, {medians['no first plans']:.1f} s without")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
