"""Open-loop evaluation of planning policies: plans, per-sample metrics, summaries, figure arrays.

The plan made at the start pose from the stored sensors is executed as a robot
executes it (``zstl.sim.execution``): its own steps, all T or up to its predicted stop,
never the dataset's mask. The executed poses are compared with the expert's, whose
poses after its last step stand still; the final pose is the pose after the last
executed step. ``score_masked`` keeps the paper's protocol beside it, labelled as
such: the plan executed for the expert's number of valid steps (the mask).

Reference rows come from the same code: the **expert** (its own zero-padded commands
replayed: 0 cm and 100% by construction under both protocols, a check of the
evaluator) and the **blind** baseline (``policy.blind_policy``). The model's plans are
also scored through the safety filter (``guards``), which screens the steps that will
be executed: against its own LiDAR, and, privileged, against the true scene.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor

from zstl.schema import keys

from zstl.evaluation import metrics
from zstl.evaluation.intent import intent_rates

from zstl.schema import names
from zstl.config import WorldConfig, EvaluateConfig
from zstl.sim.stored import scene_at, scene_batch
from zstl.evaluation.guards import Guard
from zstl.sim.execution import Plan, executed_commands, position_spread, steps_mask, stop_steps, stopped
from zstl.sim.kinematics import execute
from zstl.core.progress import progress
from zstl.inference.policy import Policy, blind_policy, expert_policy, model_policy, num_samples, stored_observation, to_tensor
from zstl.inference.safety import Screened
from zstl.sim.geometry import collision_free, path_clearance
from zstl.sim.instructions import CATEGORIES, PERCEPTION_CATEGORIES
from zstl.sim.scene_json import scene_to_dict

RATES = (
    "collision_free", "success", "pose_success", "intent_success", "within_1sigma", "within_2sigma", "filtered",
    "fallback", "stop_on_time", "stopped",
)  # fmt: skip
FRACTIONAL = ("within_1sigma", "within_2sigma")  # a fraction of each plan's steps, not 0/1: bootstrap intervals


def plan_open_loop(
    policy: Policy, data: Mapping[str, Any], lidar_context: str, batch_size: int, depth_features: Tensor | None = None
) -> Plan:
    """Plans (N, T, 3), with their stop steps (N,), made at the start poses from the stored sensors
    (and, where given, the depth feature maps (N, 512, 7, 7) of ``depth_feature_maps``)."""
    n = num_samples(data)
    plans = [
        policy(stored_observation(data, np.arange(a, min(a + batch_size, n)), lidar_context, depth_features))
        for a in range(0, n, batch_size)
    ]
    return Plan(*(torch.cat(part) for part in zip(*plans)))


def depth_feature_maps(encoder: torch.nn.Module, data: Mapping[str, Any], batch_size: int) -> Tensor:
    """(N, 512, 7, 7) the depth backbone's feature maps of the set's stored depth images, in the
    batches ``plan_open_loop`` plans in: the bits the model's own forward computes from them."""
    n, parts = num_samples(data), []
    for a in range(0, n, batch_size):
        depth = to_tensor(data[keys.DEPTH][a : a + batch_size], torch.float32).unsqueeze(1)  # (B, 1, H, W)
        with torch.inference_mode():
            parts.append(encoder.feature_map(depth))
    return torch.cat(parts)


def _extend(values: Tensor, length: int, dim: int = 1) -> Tensor:
    """``values`` padded along ``dim`` to ``length`` by repeating its last entry (a pose held still)."""
    missing = length - values.shape[dim]
    if missing <= 0:
        return values
    last = values.narrow(dim, values.shape[dim] - 1, 1)
    return torch.cat([values, last.expand(*values.shape[:dim], missing, *values.shape[dim + 1 :])], dim=dim)


def _pad_zeros(values: Tensor, length: int) -> Tensor:
    """(N, T, C) zero-padded along T to ``length`` steps (the expert stands still after its end)."""
    return torch.cat([values, values.new_zeros(values.shape[0], length - values.shape[1], *values.shape[2:])], dim=1)


def _pose_metrics(
    poses: Tensor, expert: Tensor, mask: Tensor, scenes: Any, world: WorldConfig, cfg: EvaluateConfig, at_rest: Tensor | None = None
) -> dict[str, Tensor]:
    """Position, heading, clearance and success of executed poses (N, M + 1, 3) against the expert's,
    the final pose being the one after the last step of ``mask`` (N, M). With ``at_rest`` (N,) bool,
    pose success also asks the robot to have come to rest (``stopped``): a robot still spinning or
    driving when its steps run out has not done the task, wherever it happens to be."""
    mpe, fpe = metrics.position_errors_cm(poses, expert, mask)
    heading = metrics.heading_errors_deg(poses, expert, mask)
    clearance = path_clearance(poses, scenes, world.collision_substeps)
    at_rest = torch.ones_like(fpe, dtype=torch.bool) if at_rest is None else at_rest
    return {
        "mpe_cm": mpe,
        "fpe_cm": fpe,
        "min_clearance_m": clearance,
        "collision_free": collision_free(clearance, world.robot_radius),
        "heading_error_deg": heading,
        "success": fpe < cfg.success_threshold_cm,
        "pose_success": (fpe < cfg.success_threshold_cm) & (heading < cfg.heading_threshold_deg) & at_rest,
    }


def _distribution_metrics(mu: Tensor, log_var: Tensor, target: Tensor, mask: Tensor) -> dict[str, Tensor]:
    """NLL and sigma coverage of the plans (N, T, 3) against the expert's commands, over ``mask`` (N, T)."""
    return {
        "nll": metrics.per_sample_nll(mu, log_var, target, mask),
        "within_1sigma": metrics.sigma_coverage(mu, log_var, target, mask, 1.0),
        "within_2sigma": metrics.sigma_coverage(mu, log_var, target, mask, 2.0),
    }


def _stop_metrics(commands: Tensor, target: Tensor, world: WorldConfig, cfg: EvaluateConfig) -> dict[str, Tensor]:
    """Stop step, its error against the expert's, on time, overshoot and stopped, of executed commands
    (N, M, 3) against the expert's zero-padded ones (N, M, 3). The expert's end is its own stop step,
    found by the same rule, so the expert row scores exactly 0 and nothing reads the mask."""
    stop, expert_end = stop_steps(commands, cfg.stop_speed), stop_steps(target, cfg.stop_speed)
    error = stop - expert_end
    distance, turn = metrics.overshoot(
        commands, expert_end, metres_per_step=world.v_max * world.dt, radians_per_step=world.w_max * world.dt
    )
    return {
        "stop_step": stop,
        "stop_error_steps": error,
        "stop_on_time": error.abs() <= cfg.stop_tolerance_steps,
        "overshoot_cm": distance,
        "overshoot_deg": turn,
        "stopped": stopped(commands, cfg.stop_speed, cfg.stopped_steps, target),
    }


def score(
    data: Mapping[str, Any], mu: Tensor, log_var: Tensor, commands: Tensor, world: WorldConfig, cfg: EvaluateConfig
) -> tuple[dict[str, np.ndarray], Tensor]:
    """Per-sample metrics of executed commands against the dataset's experts, with no ground-truth length.

    Intent success (``evaluation.intent``, the perception categories only, NaN elsewhere)
    checks the task from the scene and the executed path, the robot at rest at its end.

    Every executed step counts: the final pose is the one after the last of the M
    executed steps, compared with the expert's final pose (held after its last step),
    and pose success also needs the robot at rest there wherever the expert is;
    velocity errors cover all M steps against the expert's zero-padded commands. The
    NLL and calibration score the plan's Gaussian (mu, log_var (N, T, 3), its raw mean)
    on all T steps of the expert's zero-padded commands. The dataset's mask is not read.

    Args:
        commands: (N, M, 3) what was executed, M >= T (``execution.executed_commands``,
            the safety filter's choice, or closed loop's steps).

    Returns:
        metric name -> (N,) array, and the executed poses (N, M + 1, 3).
    """
    n, m = commands.shape[:2]
    actions = to_tensor(data[keys.ACTIONS])
    target = _pad_zeros(actions, m)  # (N, M, 3)
    expert = _extend(to_tensor(data[keys.EXPERT_POSES]), m + 1)  # (N, M + 1, 3)
    every_step = torch.ones(n, m, dtype=commands.dtype)
    poses = execute(commands, to_tensor(data[keys.START]), world)
    mse, mae = metrics.velocity_errors(commands, target, every_step)
    stopping = _stop_metrics(commands, target, world, cfg)
    per_sample = {
        "vel_mse": mse,
        "vel_mae": mae,
        **_pose_metrics(poses, expert, every_step, scene_batch(data, range(n)), world, cfg, stopping["stopped"]),
        **_distribution_metrics(mu, log_var, actions, torch.ones(actions.shape[:2], dtype=actions.dtype)),
        **stopping,
    }
    out = {k: v.double().numpy() for k, v in per_sample.items()}
    clear = out["collision_free"].astype(bool)  # the same check intent asks first
    intent = intent_rates(data, poses.double().numpy(), world, clear)  # (N,), NaN outside the perception categories
    out["intent_success"] = np.where(np.isnan(intent), intent, intent * out["stopped"])  # and come to rest there
    return out, poses


def score_masked(
    data: Mapping[str, Any], mu: Tensor, log_var: Tensor, world: WorldConfig, cfg: EvaluateConfig
) -> dict[str, np.ndarray]:
    """Per-sample metrics under the paper's protocol: plans (N, T, 3) executed for the expert's number
    of valid steps (the dataset's mask, a label no robot has), errors and NLL over those steps."""
    target, mask = to_tensor(data[keys.ACTIONS]), to_tensor(data[keys.MASK])
    commands = mu.clamp(-1.0, 1.0)
    poses = execute(mu, to_tensor(data[keys.START]), world, mask=mask)
    mse, mae = metrics.velocity_errors(commands, target, mask)
    expert = to_tensor(data[keys.EXPERT_POSES])
    per_sample = {
        "vel_mse": mse,
        "vel_mae": mae,
        **_pose_metrics(poses, expert, mask, scene_batch(data, range(num_samples(data))), world, cfg),
        **_distribution_metrics(mu, log_var, target, mask),
    }
    return {k: v.double().numpy() for k, v in per_sample.items()}


def aggregate(per_sample: Mapping[str, np.ndarray], categories: np.ndarray) -> dict[str, Any]:
    """Overall, word-determined, perception-dependent and per-category means of per-sample metrics,
    each rate with its 95% interval (``metrics.summarize``)."""
    categories = np.asarray(categories)

    def rows(selected: np.ndarray) -> dict[str, float]:
        return metrics.summarize({k: np.asarray(v)[selected] for k, v in per_sample.items()}, RATES, FRACTIONAL)

    return {
        names.OVERALL: rows(np.ones(len(categories), dtype=bool)),
        names.WORD: rows(~np.isin(categories, PERCEPTION_CATEGORIES)),
        names.PERCEPTION: rows(np.isin(categories, PERCEPTION_CATEGORIES)),
        names.PER_CATEGORY: {c: rows(categories == c) for c in CATEGORIES if np.any(categories == c)},
    }


def _example(parts: list[Screened]) -> dict[str, np.ndarray]:
    """The candidates of the first plan the filter changed (the first plan when none), for the figure."""
    filtered = torch.cat([p.filtered for p in parts])
    index = int(filtered.nonzero()[0, 0]) if filtered.any() else 0
    offsets = np.cumsum([0] + [len(p.filtered) for p in parts])
    part = int(np.searchsorted(offsets, index, side="right") - 1)
    row = index - offsets[part]
    return {
        "index": np.asarray(index),
        "candidate_poses": parts[part].candidate_poses[row].float().numpy(),  # (K, T + 1, 3)
        "candidate_clear": parts[part].clear[row].numpy(),  # (K,)
    }


def guard_open_loop(
    guard: Guard, data: Mapping[str, Any], plan: Plan, batch_size: int
) -> tuple[Tensor, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Plans (N, T, 3) screened at their start poses with the stored scans, for the steps they will execute
    (up to their own stop steps).

    Returns:
        the executed commands (N, T, 3); per sample: ``filtered`` (not mu), ``fallback``
        (no candidate was clear) and ``candidates_clear`` (a count); and one example's candidates.
    """
    n, parts = num_samples(data), []
    executed = steps_mask(plan.stop, plan.mu.shape[1], plan.mu.dtype)  # (N, T)
    for a in range(0, n, batch_size):
        rows = np.arange(a, min(a + batch_size, n))
        parts.append(
            guard(
                rows,
                plan.mu[rows],
                plan.log_var[rows],
                to_tensor(data[keys.START][rows]),
                data[keys.LIDAR_HISTORY][rows],
                data[keys.APPROACH_POSES][rows],
                executed[rows],
            )
        )
    extra = {
        "filtered": torch.cat([p.filtered for p in parts]).numpy().astype(np.float64),
        "fallback": torch.cat([p.fallback for p in parts]).numpy().astype(np.float64),
        "candidates_clear": torch.cat([p.clear.sum(-1) for p in parts]).numpy().astype(np.float64),
    }
    return torch.cat([p.commands for p in parts]), extra, _example(parts)


@dataclass(frozen=True)
class Scored:
    """One policy on one dataset: per-sample metrics, the plan, what was executed and the poses reached."""

    per_sample: dict[str, np.ndarray]
    plan: Plan  # mu, log_var (N, T, 3), stop (N,)
    commands: Tensor  # (N, T, 3) executed
    poses: Tensor  # (N, T + 1, 3)
    example: dict[str, np.ndarray] | None = None  # a guarded row's example candidates
    depth_features: Tensor | None = None  # a model row's depth feature maps (N, 512, 7, 7), which it planned from


def _policies(
    models: Mapping[str, tuple[torch.nn.Module, str]], data: Mapping[str, Any], train: Mapping[str, Any]
) -> dict[str, tuple[Policy, str]]:
    policies = {name: (model_policy(model), context) for name, (model, context) in models.items()}
    policies[names.EXPERT] = (expert_policy(data), "history")
    policies[names.BLIND] = (blind_policy(train, data), "history")
    return policies


def _guarded_rows(
    model: Scored, guards: Mapping[str, Guard], data: Mapping[str, Any], world: WorldConfig, cfg: EvaluateConfig
) -> dict[str, Scored]:
    """The model's plans through each guard, scored like any row."""
    rows = {}
    for row, guard in guards.items():
        commands, extra, example = guard_open_loop(guard, data, model.plan, cfg.batch_size)
        per_sample, poses = score(data, commands, model.plan.log_var, commands, world, cfg)
        rows[row] = Scored({**per_sample, **extra}, model.plan, commands, poses, example)
    return rows


def evaluate_open_loop(
    models: Mapping[str, tuple[torch.nn.Module, str]],
    sets: Mapping[str, Mapping[str, Any]],
    train: Mapping[str, Any],
    guards: Mapping[str, Mapping[str, Guard]],
    world: WorldConfig,
    cfg: EvaluateConfig,
) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Scored]]]:
    """Every model (name -> (model, its lidar.context)), the expert, the blind baseline and the
    safety-filtered model (set -> row -> guard) on every set, with no ground-truth length; and
    the models, the expert and the blind baseline under the paper's masked protocol
    (rows ``names.masked(row)``).

    Returns:
        row -> set -> ``aggregate`` results, and set -> row -> ``Scored`` (the no-label rows).
    """
    results: dict[str, dict[str, Any]] = {}
    scored: dict[str, dict[str, Scored]] = {}
    for split, data in sets.items():
        scored[split], masked = {}, {}
        policies = _policies(models, data, train)
        n = num_samples(data)
        for row, (policy, context) in progress(policies.items(), n * len(policies), f"evaluate: open loop, {split}", "plans", lines=2, size=lambda _: n):
            features = depth_feature_maps(models[row][0].depth, data, cfg.batch_size) if row in models else None
            plan = plan_open_loop(policy, data, context, cfg.batch_size, features)
            commands = executed_commands(plan)
            per_sample, poses = score(data, plan.mu, plan.log_var, commands, world, cfg)
            scored[split][row] = Scored(per_sample, plan, commands, poses, depth_features=features)
            masked[names.masked(row)] = score_masked(data, plan.mu, plan.log_var, world, cfg)
        scored[split].update(_guarded_rows(scored[split][names.MODEL], guards.get(split, {}), data, world, cfg))
        rows = {**{row: s.per_sample for row, s in scored[split].items()}, **masked}
        for row, per_sample in rows.items():
            results.setdefault(row, {})[split] = aggregate(per_sample, data[keys.CATEGORY])
    return results, scored


def prediction_arrays(data: Mapping[str, Any], rows: Mapping[str, Scored], world: WorldConfig) -> dict[str, np.ndarray]:
    """Per-sample arrays of the model's plans for the figures: scenes, paths, 1-sigma spreads, metrics.

    The model's metrics keep their names; every other row's (``blind``, ...) are prefixed with it.
    """
    model = rows[names.MODEL]
    start, executed = to_tensor(data[keys.START]), steps_mask(model.plan.stop, model.plan.mu.shape[1])
    n = num_samples(data)
    arrays = {
        "sample_id": np.asarray(data[keys.SAMPLE_ID]).astype(str),
        "category": np.asarray(data[keys.CATEGORY]).astype(str),
        "family": np.asarray(data[keys.FAMILY]).astype(str),
        "instruction": np.asarray(data[keys.INSTRUCTION]).astype(str),
        "scene": np.asarray([json.dumps(scene_to_dict(scene_at(data, i, world.arena_size))) for i in range(n)]).astype(
            str
        ),
        "mask": np.asarray(data[keys.MASK]),
        "expert_poses": np.asarray(data[keys.EXPERT_POSES]),
        "pred_poses": model.poses.float().numpy(),
        "mu": model.plan.mu.float().numpy(),
        "sigma": torch.exp(0.5 * model.plan.log_var).float().numpy(),
        "position_cov": position_spread(model.plan.mu, model.plan.log_var, start, executed, world).float().numpy(),
    }
    if names.MODEL_SAFETY in rows:
        guarded = rows[names.MODEL_SAFETY]
        arrays["safety_poses"] = guarded.poses.float().numpy()
        arrays.update({f"safety_example_{k}": v for k, v in (guarded.example or {}).items()})
    for row, scored in rows.items():
        prefix = "" if row == names.MODEL else f"{row}_"
        arrays.update({prefix + k: v for k, v in scored.per_sample.items()})
    return arrays
