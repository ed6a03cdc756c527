"""Seconds of evaluate's closed loop on test: as it runs, without its shared plans, and without
the open-loop first plans either.

    python benchmarks/bench_closed_loop.py [REPEATS]    # default 2

Runs ``evaluation.closed_loop.evaluate_closed_loop`` exactly as evaluate does on test (the
committed ``models/trajectory``, ``evaluate.closed_loop_samples`` rows, the model, expert and
both safety rows), alternately:

* as it is: the model rows start from their open-loop plans and share their plans
  (``closed_loop.SharedPlans``: an observation already planned for one row is not planned
  again for another);
* ``no shared plans``: every row plans each of its observations itself;
* ``no shared or first plans``: and every robot observes and plans at step 0 too.

It prints each run's seconds, the observations planned, and its pose success per row, then
the median of each.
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


class _Unshared(closed_loop.SharedPlans):
    """Plans every observation it is given, as if it had seen none before."""

    def __call__(self, obs: Any) -> Any:
        self.planned += len(obs.rows)
        return self.policy(obs)


MODES = ("as it is", "no shared plans", "no shared or first plans")


def main(repeats: int) -> None:
    params = load_params(REPO / "params.yaml")
    model, _ = load_model(REPO / "models" / "trajectory", "trajectory")
    data = load(REPO / "data" / "split" / "test")
    plan = plan_open_loop(model_policy(model), data, "history", params.evaluate.batch_size)
    commands = executed_commands(plan)
    per_sample, poses = score(data, plan.mu, plan.log_var, commands, params.world, params.evaluate)
    open_loop = Scored(per_sample, plan, commands, poses)
    rows = closed_loop.closed_loop_rows(len(data["sample_id"]), params.evaluate.closed_loop_samples)
    as_is, shared = closed_loop.closed_loop, closed_loop.SharedPlans
    seconds: dict[str, list[float]] = {mode: [] for mode in MODES}
    print(f"{len(rows)} test samples, {torch.get_num_threads()} threads")
    for _ in range(repeats):
        for mode in MODES:
            planners: list[Any] = []
            kind = shared if mode == "as it is" else _Unshared
            closed_loop.SharedPlans = lambda policy, kind=kind: planners.append(kind(policy)) or planners[-1]
            closed_loop.closed_loop = _without_first_plan(as_is) if mode == "no shared or first plans" else as_is
            guards = _guards(params, subset(data, rows))
            start = time.perf_counter()
            out = closed_loop.evaluate_closed_loop(
                model, data, rows, open_loop, guards, params.world, params.lidar, params.evaluate, True, mode
            )
            seconds[mode].append(time.perf_counter() - start)
            rates = {row: round(r["overall"]["pose_success_pct"], 1) for row, r in out.items()}
            planned = sum(p.planned for p in planners)
            print(f"{mode}: {seconds[mode][-1]:.1f} s, {planned} observations planned, pose success % {rates}", flush=True)
    closed_loop.closed_loop, closed_loop.SharedPlans = as_is, shared
    print("median: " + ", ".join(f"{mode} {np.median(s):.1f} s" for mode, s in seconds.items()))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
