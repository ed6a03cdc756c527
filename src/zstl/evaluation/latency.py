"""Batch-1 CPU latency of planning, and of the safety filter on top of it."""

from __future__ import annotations

import time
from typing import Any, Callable, Mapping

import numpy as np
import torch

from zstl.schema import keys

from zstl.evaluation import metrics
from zstl.config import WorldConfig, LidarConfig, SafetyConfig
from zstl.sim.execution import steps_mask
from zstl.inference.policy import model_policy, stored_observation, to_tensor
from zstl.inference.safety import filter_plan


def time_calls(call: Callable[[], object], runs: int, warmup: int = 5) -> list[float]:
    """Wall-clock seconds of ``runs`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        call()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return times


def measure_latency(model: torch.nn.Module, data: Mapping[str, Any], lidar_context: str, runs: int) -> dict[str, Any]:
    """Batch-1 CPU latency of one plan from sensors to (mu, log_var), the text encoded afresh each time."""
    obs = stored_observation(data, np.arange(1), lidar_context)
    policy = model_policy(model)

    def plan_fresh() -> None:
        model.text.clear_cache()  # a new instruction: no cached text features
        policy(obs)

    return {
        "plan": metrics.latency_ms(time_calls(plan_fresh, runs)),
        "device": "cpu",
        "threads": torch.get_num_threads(),
        "runs": runs,
    }


def measure_safety_latency(
    model: torch.nn.Module,
    data: Mapping[str, Any],
    world: WorldConfig,
    lidar: LidarConfig,
    cfg: SafetyConfig,
    substeps: int,
    runs: int,
) -> dict[str, Any]:
    """Batch-1 CPU time the safety filter adds to a plan, over the first ``runs`` samples' plans
    (the time depends on how close the candidates pass to what the LiDAR saw)."""
    policy, times = model_policy(model), []
    for i in range(min(runs, len(data[keys.SAMPLE_ID]))):
        rows = np.arange(i, i + 1)
        plan = policy(stored_observation(data, rows, lidar.context))
        start, scans, poses = to_tensor(data[keys.START][rows]), data[keys.LIDAR_HISTORY][rows], data[keys.APPROACH_POSES][rows]
        executed = steps_mask(plan.stop, plan.mu.shape[1], plan.mu.dtype)

        def screen() -> None:
            filter_plan(plan.mu, plan.log_var, start, scans, poses, world, lidar.max_range, cfg, substeps, executed)

        times.extend(time_calls(screen, runs=1, warmup=1))
    return {"filter": metrics.latency_ms(times), "samples": cfg.samples, "threads": torch.get_num_threads(), "runs": len(times)}
