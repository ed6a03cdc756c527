"""The safety filter's added latency, and what it does when the LiDAR cannot see an obstacle.

    python benchmarks/safety.py latency [--samples 32] [--threads 1]
    python benchmarks/safety.py invisible

``latency``: batch-1 CPU time of ``safety.filter_plan`` on top of a plan, timed on
each of the first 100 test samples' plans (after one untimed call each); prints p50,
p95 and mean in ms. The time depends on how close the candidates pass to what the
LiDAR saw, so the spread over scenes is the figure that matters.

``invisible``: the test set with a LiDAR that cannot see the box obstacles, as a 2-D
LiDAR mounted above the boxes would see the world: every scan is rendered with the
boxes removed (the depth camera still sees them). Open loop, the filter screens
against such scans; closed loop, the robot's whole scan buffer is such scans, so the
planner reads them too. Collisions are scored against the true scene. The simulated
LiDAR of the pipeline sees every primitive, so this is the measurement of a sensor
that misses a class of obstacles. Reads ``data/split`` and ``models/trajectory`` of ``dvc repro``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from zstl.schema import keys
from zstl.models.checkpoint import load_model
from zstl.config import load_params
from zstl.data.reader import load
from zstl.sim.stored import scene_at
from zstl.evaluation import closed_loop
from zstl.evaluation.guards import lidar_guard
from zstl.evaluation.trajectory import guard_open_loop, plan_open_loop, score
from zstl.sim.execution import executed_commands, steps_mask
from zstl.inference.policy import model_policy, stored_observation, to_tensor
from zstl.inference.safety import filter_plan
from zstl.sim.scene import Scene
from zstl.sim.sensors import lidar_scans


def latency(samples: int, runs: int) -> None:
    params = load_params("params.yaml")
    model, _ = load_model("models/trajectory", "trajectory")
    data, policy = load("data/split/test"), model_policy(model)
    cfg = dataclasses.replace(params.safety, samples=samples)
    times = []
    for i in range(min(runs, len(data[keys.SAMPLE_ID]))):
        rows = np.arange(i, i + 1)
        plan = policy(stored_observation(data, rows, params.lidar.context))
        args = (plan.mu, plan.log_var, to_tensor(data[keys.START][rows]), data[keys.LIDAR_HISTORY][rows], data[keys.APPROACH_POSES][rows])
        rest = (params.world, params.lidar.max_range, cfg, params.world.collision_substeps, steps_mask(plan.stop, plan.mu.shape[1]))
        filter_plan(*args, *rest)  # untimed: the first call of a shape
        start = time.perf_counter()
        filter_plan(*args, *rest)
        times.append(1000.0 * (time.perf_counter() - start))
    ms = np.asarray(times)
    print(
        f"safety filter, K = {samples}, batch 1, {torch.get_num_threads()} thread(s), {len(ms)} plans: "
        f"p50 {np.percentile(ms, 50):.2f} ms, p95 {np.percentile(ms, 95):.2f} ms, mean {ms.mean():.2f} ms"
    )


def _without_boxes(scene: Scene) -> Scene:
    return dataclasses.replace(scene, boxes=scene.boxes[: scene.wall_boxes])


def _boxless_scans(data: dict, params) -> np.ndarray:
    """The stored LiDAR histories rendered again with every box removed (N, 51, R)."""
    scans = []
    for i in range(len(data[keys.SAMPLE_ID])):
        scene = _without_boxes(scene_at(data, i, params.world.arena_size))
        scans.append(lidar_scans(scene, data[keys.APPROACH_POSES][i], params.lidar.num_rays, params.lidar.max_range))
    return np.stack(scans)


def _closed_loop_collision_free(model, data: dict, params, boxless: bool) -> float:
    """Collision-free % of the filtered model in closed loop, with the robot's LiDAR seeing the boxes or not."""
    if boxless:
        data = {**data, keys.LIDAR_HISTORY: _boxless_scans(data, params)}
        closed_loop.lidar_scans = lambda scene, *args: lidar_scans(_without_boxes(scene), *args)
    try:
        guard = lidar_guard(params.world, params.lidar, params.safety, params.world.collision_substeps)
        cfg = params.evaluate
        executed = closed_loop.closed_loop(
            model_policy(model), data, params.world, params.lidar, cfg.replan_every, cfg.batch_size, guard,
            max_steps=cfg.max_steps, stop_speed=cfg.stop_speed, horizon_rule=cfg.replan_horizon,
        )  # fmt: skip
    finally:
        closed_loop.lidar_scans = lidar_scans
    return 100.0 * score(data, executed.mu, executed.log_var, executed.commands, params.world, cfg)[0]["collision_free"].mean()


def invisible() -> None:
    params = load_params("params.yaml")
    model, _ = load_model("models/trajectory", "trajectory")
    data = load("data/split/test")
    plan = plan_open_loop(model_policy(model), data, params.lidar.context, params.evaluate.batch_size)
    guard = lidar_guard(params.world, params.lidar, params.safety, params.world.collision_substeps)
    has_box = np.asarray([len(b) > w for b, w in zip(data[keys.BOXES], data[keys.WALL_BOXES])])
    for label, history in (("LiDAR sees the boxes", data[keys.LIDAR_HISTORY]), ("boxes invisible", _boxless_scans(data, params))):
        commands, extra, _ = guard_open_loop(guard, {**data, keys.LIDAR_HISTORY: history}, plan, params.evaluate.batch_size)
        free = score(data, commands, plan.log_var, commands, params.world, params.evaluate)[0]["collision_free"]
        print(
            f"{label:22s} collision-free {100 * free.mean():.1f}% of {len(free)} test plans; "
            f"{100 * free[has_box].mean():.1f}% of the {int(has_box.sum())} in scenes with boxes; "
            f"fallback {100 * extra['fallback'].mean():.1f}%"
        )
    bare = score(data, plan.mu, plan.log_var, executed_commands(plan), params.world, params.evaluate)[0]["collision_free"]
    print(f"{'no filter':22s} collision-free {100 * bare.mean():.1f}%; {100 * bare[has_box].mean():.1f}% in scenes with boxes")
    for boxless in (False, True):
        label = "boxes invisible" if boxless else "LiDAR sees the boxes"
        print(f"closed loop, filter, {label}: collision-free {_closed_loop_collision_free(model, data, params, boxless):.1f}%")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("latency")
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--runs", type=int, default=100)
    sub.add_parser("invisible")
    args = parser.parse_args()
    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)
    latency(args.samples, args.runs) if args.command == "latency" else invisible()


if __name__ == "__main__":
    main()
