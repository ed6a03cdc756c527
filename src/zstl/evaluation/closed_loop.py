"""Closed-loop (receding-horizon) evaluation.

Observe, plan, execute the first ``evaluate.replan_every`` steps, then observe again
with ``sim.sensors``: a fresh depth image at the new pose and the LiDAR history of the
last 51 poses (the scans rendered along the executed steps appended to the approach
scans); repeat until the planner stops (its plan stands still, or ends at its stop head's
step, within the steps about to be executed) or the step budget ``evaluate.max_steps``
runs out. The expert's length is never used. With a guard, every plan is screened by
the safety filter before its first steps are executed, against the scans the robot
holds at that moment.

At step 0 a robot senses what the dataset stored at its start pose (the stored LiDAR
history, and a depth image equal to the stored one to float32 rounding, under 1e-6), so
its first plan is the open-loop plan: ``evaluate_closed_loop`` hands the open-loop plans
in as ``first_plan`` instead of rendering and planning them again for each model row.
Later, a guarded robot whose plans the guard passed unchanged is where the bare robot
is and senses what it sensed, so the model rows share their plans (``SharedPlans``):
each observation is planned once.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor

from zstl.schema import keys


from zstl.schema import names
from zstl.config import CameraConfig, WorldConfig, EvaluateConfig, LidarConfig
from zstl.sim.stored import scene_at
from zstl.evaluation.guards import Guard
from zstl.evaluation.trajectory import Scored, aggregate, score
from zstl.sim.execution import Plan, executed_commands, plan_rows, steps_mask, stop_steps
from zstl.sim.kinematics import execute
from zstl.core.progress import progress
from zstl.inference.policy import Observation, Policy, expert_policy, model_policy, num_samples, subset, to_tensor
from zstl.inference.safety import Screened
from zstl.sim.scene import Scene
from zstl.sim.sensors import depth_image, lidar_scans


class _Robot:
    """One sample's robot in closed loop: its scene, the poses it went through and the scans taken there.

    It keeps its scans as a real robot keeps its scan buffer: starting from the stored
    approach scans, each executed pose adds the ``lidar_scans`` rendered at it.
    """

    def __init__(self, scene: Scene, poses: np.ndarray, scans: np.ndarray) -> None:
        self.scene, self.poses, self.scans = scene, np.asarray(poses, dtype=np.float64), np.asarray(scans)

    def observe(self, camera: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
        """A fresh depth image at the current pose and the latest 51 scans (the LiDAR history)."""
        return depth_image(self.scene, self.poses[-1], camera), self.scans[-keys.NUM_SCANS :]

    def move(self, poses: np.ndarray, lidar: LidarConfig) -> None:
        self.poses = np.concatenate([self.poses, poses])
        self.scans = np.concatenate([self.scans, lidar_scans(self.scene, poses, lidar.num_rays, lidar.max_range)])


@dataclass(frozen=True)
class Executed:
    """What N robots executed in closed loop, over the step budget M."""

    commands: Tensor  # (N, M, 3) the executed commands, zero after the robot halted
    mu: Tensor  # (N, T, 3) over the expert's horizon, each step's mean from the last plan made at or before it
    log_var: Tensor  # (N, T, 3) likewise
    steps: np.ndarray  # (N,) steps executed until the robot halted (M when the budget ran out)
    filtered: np.ndarray  # (N,) float 0/1: some executed plan was not the planner's mu
    fallback: np.ndarray  # (N,) float 0/1: the filter's fallback fired at some replan
    fallback_replans: int  # replans at which it fired, over all robots
    replans: int  # plans made, over all robots


class SharedPlans:
    """A deterministic policy that plans each distinct observation once, for the closed-loop rows
    of one set: an observation already planned (the same sample, step, instruction, depth
    image and LiDAR history, byte for byte) gets the plan made then; the others are planned
    together, in one call of ``policy``."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy
        self.plans: dict[bytes, tuple[Tensor, Tensor, Tensor]] = {}  # key -> mu, log_var (T, 3), stop ()
        self.planned = 0  # observations planned by ``policy``

    @staticmethod
    def key(obs: Observation, j: int) -> bytes:
        """What identifies observation ``j`` of ``obs``: a digest of everything a policy reads."""
        digest = hashlib.blake2b(digest_size=20)
        digest.update(np.asarray([obs.rows[j], obs.steps[j]], dtype=np.int64).tobytes())
        digest.update(obs.instruction[j].encode())
        digest.update(np.ascontiguousarray(obs.depth[j]).tobytes())
        digest.update(np.ascontiguousarray(obs.lidar[j]).tobytes())
        return digest.digest()

    def __call__(self, obs: Observation) -> Plan:
        keys_ = [self.key(obs, j) for j in range(len(obs.rows))]
        new = [j for j, k in enumerate(keys_) if k not in self.plans]
        if new:
            part = Observation(
                rows=obs.rows[new], steps=obs.steps[new], instruction=[obs.instruction[j] for j in new],
                depth=obs.depth[new], lidar=obs.lidar[new],
            )  # fmt: skip
            plan = self.policy(part)
            for i, j in enumerate(new):
                self.plans[keys_[j]] = (plan.mu[i], plan.log_var[i], plan.stop[i])
            self.planned += len(new)
        mu, log_var, stop = zip(*(self.plans[k] for k in keys_))
        return Plan(torch.stack(mu), torch.stack(log_var), torch.stack(stop))


def _observe(robots: list[_Robot], rows: np.ndarray, t: int, data: Mapping[str, Any], camera: CameraConfig) -> Observation:
    views = [robots[i].observe(camera) for i in rows]
    return Observation(
        rows=rows,
        steps=np.full(len(rows), t),
        instruction=[str(data[keys.INSTRUCTION][i]) for i in rows],
        depth=np.stack([v[0] for v in views]),
        lidar=np.stack([v[1] for v in views]),
    )


def _screen(guard: Guard, robots: list[_Robot], rows: np.ndarray, plan: Plan, here: Tensor) -> Screened:
    """The guard's decision on plans (B, T, 3) for the steps they will execute, against the scans the
    B robots hold now and the poses they were taken at."""
    scans = np.stack([r.scans[-keys.NUM_SCANS :] for r in robots])
    scan_poses = np.stack([r.poses[-keys.NUM_SCANS :] for r in robots])
    executed = steps_mask(plan.stop, plan.mu.shape[1], plan.mu.dtype)
    return guard(rows, plan.mu, plan.log_var, here, scans, scan_poses, executed)


def _shrink(plan: Plan, end: np.ndarray, t: int) -> tuple[Plan, np.ndarray]:
    """Plans (B, T, 3) made at step ``t`` cut at the task's end ``end`` (B,), and the ends the
    task keeps: at ``t`` = 0 the first plans' stop steps set them; later a plan stops at
    ``end - t`` or at its own stop step, whichever comes first."""
    stop = plan.stop.numpy()
    end = stop.astype(end.dtype) if t == 0 else np.minimum(end, t + stop)
    return Plan(plan.mu, plan.log_var, torch.as_tensor(end - t, dtype=plan.stop.dtype)), end


def closed_loop(
    policy: Policy,
    data: Mapping[str, Any],
    world: WorldConfig,
    lidar: LidarConfig,
    replan_every: int,
    batch_size: int,
    guard: Guard | None = None,
    *,
    max_steps: int,
    stop_speed: float,
    horizon_rule: str,
    first_plan: Plan | None = None,
) -> Executed:
    """Receding-horizon execution of N samples, with no ground-truth length.

    Every robot replans at steps 0, k, 2k, ... (k = ``replan_every``) from a fresh
    observation and executes the first k steps of the plan's executed commands
    (``execution.executed_commands``: up to its stop step). It halts after a chunk whose
    plan stands still from within that chunk on (the plan's commands, from their stop
    step ``execution.stop_steps`` at ``stop_speed``, fall inside the k steps: the planner
    is done), or when ``max_steps`` are executed. A ``guard`` screens each plan for
    the steps it will execute, against the scans the robot holds at that moment.
    ``first_plan`` (N rows), where given, is what ``policy`` plans from the observations
    at step 0 (the stored sensors): it is used there instead of observing and planning.

    ``horizon_rule`` says where a replanned task ends (``evaluate.replan_horizon``): ``receding``,
    at the stop step of the plan made last; ``shrinking``, at the step where the first
    plan stops (its stop step, at most ``world.horizon``), or earlier where a later plan
    stops first: each replan plans the rest of the task and is executed up to that end.
    """
    n, horizon = num_samples(data), keys.HORIZON
    robots = [
        _Robot(scene_at(data, i, world.arena_size), data[keys.APPROACH_POSES][i], data[keys.LIDAR_HISTORY][i])
        for i in range(n)
    ]
    commands_exec = torch.zeros(n, max_steps, 3, dtype=torch.float64)
    mu_exec, log_var_exec = (torch.zeros(n, horizon, 3, dtype=torch.float64) for _ in range(2))
    halted, steps = np.zeros(n, dtype=bool), np.full(n, max_steps)
    end = np.full(n, max_steps)  # (N,) with the shrinking rule, the step at which each task ends
    filtered, fallback, fallback_replans, replans = np.zeros(n), np.zeros(n), 0, 0
    for t in range(0, max_steps, replan_every):
        k = min(replan_every, max_steps - t)
        active = np.flatnonzero(~halted)
        for a in range(0, len(active), batch_size):
            rows = active[a : a + batch_size]
            if t == 0 and first_plan is not None:
                plan = plan_rows(first_plan, rows)
            else:
                plan = policy(_observe(robots, rows, t, data, world.camera))
            if horizon_rule == "shrinking":
                plan, end[rows] = _shrink(plan, end[rows], t)
            here = to_tensor(np.stack([robots[i].poses[-1] for i in rows]))
            commands = executed_commands(plan)
            if guard is not None:
                screened = _screen(guard, [robots[i] for i in rows], rows, plan, here)
                commands = screened.commands
                filtered[rows] = np.maximum(filtered[rows], screened.filtered.numpy())
                fallback[rows] = np.maximum(fallback[rows], screened.fallback.numpy())
                fallback_replans += int(screened.fallback.sum())
            replans += len(rows)
            commands_exec[rows, t : t + k] = commands[:, :k]
            if t < horizon:
                mu_exec[rows, t:], log_var_exec[rows, t:] = plan.mu[:, : horizon - t], plan.log_var[:, : horizon - t]
            done = (stop_steps(commands, stop_speed) <= k).numpy()
            halted[rows[done]], steps[rows[done]] = True, t + k
            poses = execute(commands[:, :k], here, world)
            for j, i in enumerate(rows):
                robots[i].move(poses[j, 1:].numpy(), lidar)
    return Executed(commands_exec, mu_exec, log_var_exec, steps, filtered, fallback, fallback_replans, replans)


def closed_loop_rows(n: int, count: int) -> np.ndarray:
    """``count`` rows evenly spaced over ``range(n)`` (all of them when ``count >= n``)."""
    return (
        np.unique(np.round(np.linspace(0, n - 1, min(count, n))).astype(int)) if count and n else np.zeros(0, dtype=int)
    )


def evaluate_closed_loop(
    model: torch.nn.Module,
    data: Mapping[str, Any],
    rows: np.ndarray,
    open_loop: Scored,
    guards: Mapping[str, Guard],
    world: WorldConfig,
    lidar: LidarConfig,
    cfg: EvaluateConfig,
    expert: bool = True,
    desc: str = "evaluate: closed loop",
) -> dict[str, Any]:
    """The model (bare and through each guard, built for ``subset(data, rows)``) and, with ``expert``,
    the replayed expert in closed loop on the rows ``rows``, beside the model's open loop there.
    The model rows start from the model's open-loop plans (``open_loop.plan``) of those rows."""
    part = subset(data, rows)
    first, planner = plan_rows(open_loop.plan, rows), SharedPlans(model_policy(model))
    runs = {names.MODEL: (planner, None, first)}
    if expert:
        runs[names.EXPERT] = (expert_policy(part), None, None)
    runs.update({row: (planner, guard, first) for row, guard in guards.items()})
    results = {}
    for name, (policy, guard, first_plan) in progress(runs.items(), len(rows) * len(runs), desc, "robots", lines=len(runs), size=lambda _: len(rows)):
        executed = closed_loop(
            policy, part, world, lidar, cfg.replan_every, cfg.batch_size, guard,
            max_steps=cfg.max_steps, stop_speed=cfg.stop_speed, first_plan=first_plan, horizon_rule=cfg.replan_horizon,
        )  # fmt: skip
        per_sample = score(part, executed.mu, executed.log_var, executed.commands, world, cfg)[0]
        per_sample["executed_steps"] = executed.steps.astype(np.float64)
        if guard is not None:
            per_sample.update(filtered=executed.filtered, fallback=executed.fallback)
        results[name] = aggregate(per_sample, part[keys.CATEGORY])
        if guard is not None:  # one episode's replans are not independent trials: no binomial interval
            results[name][names.OVERALL]["fallback_replans_pct"] = 100.0 * executed.fallback_replans / max(executed.replans, 1)
    results[names.MODEL_OPEN_LOOP] = aggregate(
        {k: v[rows] for k, v in open_loop.per_sample.items()}, part[keys.CATEGORY]
    )
    return results
