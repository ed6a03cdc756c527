"""Open-loop evaluation of planning policies: plans, per-sample metrics, summaries, figure arrays.

The plan made at the start pose from the stored sensors is executed for the
ground-truth number of valid steps (the mask) with ``kinematics.execute`` and compared
with the expert's stored poses. Reference rows come from the same code: the **expert**
(its own commands replayed: 0 cm and 100% by construction, a check of the evaluator)
and the **blind** baseline (``policy.blind_policy``). The model's plans are also
scored through the safety filter (``guards``): screened against its own LiDAR, and,
privileged, against the true scene.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor

from zstl import keys, metrics, names
from zstl.config import DataConfig, EvaluateConfig
from zstl.data import scene_at, scene_batch
from zstl.evaluation.guards import Guard
from zstl.kinematics import execute
from zstl.policy import Plan, Policy, blind_policy, expert_policy, model_policy, num_samples, stored_observation, to_tensor
from zstl.safety import Screened
from zstl.sim.geometry import collision_free, path_clearance
from zstl.sim.instructions import CATEGORIES, PERCEPTION_CATEGORIES
from zstl.sim.scene_json import scene_to_dict

RATES = ("collision_free", "success", "pose_success", "within_1sigma", "within_2sigma", "filtered", "fallback")


def plan_open_loop(policy: Policy, data: Mapping[str, Any], lidar_context: str, batch_size: int) -> Plan:
    """Plans (N, T, 3) made at the start poses from the stored sensors."""
    n = num_samples(data)
    plans = [
        policy(stored_observation(data, np.arange(a, min(a + batch_size, n)), lidar_context))
        for a in range(0, n, batch_size)
    ]
    return torch.cat([p[0] for p in plans]), torch.cat([p[1] for p in plans])


def score(
    data: Mapping[str, Any], mu: Tensor, log_var: Tensor, world: DataConfig, cfg: EvaluateConfig
) -> tuple[dict[str, np.ndarray], Tensor]:
    """Per-sample metrics of plans (N, T, 3) against the dataset's experts, and the executed poses.

    The commands are clamped to [-1, 1] (what the robot can execute) for the rollout
    and the velocity errors; the NLL and calibration use the raw Gaussian.

    Returns:
        metric name -> (N,) array, and the executed poses (N, T + 1, 3).
    """
    target, mask = to_tensor(data[keys.ACTIONS]), to_tensor(data[keys.MASK])
    commands = mu.clamp(-1.0, 1.0)
    poses = execute(mu, to_tensor(data[keys.START]), world, mask=mask)
    mse, mae = metrics.velocity_errors(commands, target, mask)
    expert = to_tensor(data[keys.EXPERT_POSES])
    mpe, fpe = metrics.position_errors_cm(poses, expert, mask)
    heading = metrics.heading_errors_deg(poses, expert, mask)
    clearance = path_clearance(poses, scene_batch(data, range(num_samples(data))), world.collision_substeps)
    per_sample = {
        "vel_mse": mse,
        "vel_mae": mae,
        "mpe_cm": mpe,
        "fpe_cm": fpe,
        "min_clearance_m": clearance,
        "collision_free": collision_free(clearance, world.robot_radius),
        "heading_error_deg": heading,
        "success": fpe < cfg.success_threshold_cm,
        "pose_success": (fpe < cfg.success_threshold_cm) & (heading < cfg.heading_threshold_deg),
        "nll": metrics.per_sample_nll(mu, log_var, target, mask),
        "within_1sigma": metrics.sigma_coverage(mu, log_var, target, mask, 1.0),
        "within_2sigma": metrics.sigma_coverage(mu, log_var, target, mask, 2.0),
    }
    return {k: v.double().numpy() for k, v in per_sample.items()}, poses


def aggregate(per_sample: Mapping[str, np.ndarray], categories: np.ndarray) -> dict[str, Any]:
    """Overall, word-determined, perception-dependent and per-category means of per-sample metrics."""
    categories = np.asarray(categories)

    def rows(selected: np.ndarray) -> dict[str, float]:
        return metrics.summarize({k: np.asarray(v)[selected] for k, v in per_sample.items()}, RATES)

    return {
        names.OVERALL: rows(np.ones(len(categories), dtype=bool)),
        names.WORD: rows(~np.isin(categories, PERCEPTION_CATEGORIES)),
        names.PERCEPTION: rows(np.isin(categories, PERCEPTION_CATEGORIES)),
        names.PER_CATEGORY: {c: rows(categories == c) for c in CATEGORIES if np.any(categories == c)},
    }


def position_spread(
    mu: Tensor, log_var: Tensor, start: Tensor, mask: Tensor, world: DataConfig, samples: int = 64, seed: int = 0
) -> Tensor:
    """Covariance (N, T + 1, 2, 2) of the positions reached by commands sampled from N(mu, sigma^2).

    Monte Carlo through the shared execution; the 1-sigma ellipses drawn in the galleries.
    """
    generator = torch.Generator().manual_seed(seed)
    noise = torch.randn((samples, *mu.shape), generator=generator, dtype=mu.dtype)
    poses = execute(mu + torch.exp(0.5 * log_var) * noise, start.expand(samples, *start.shape), world, mask=mask)
    xy = poses[..., :2] - poses[..., :2].mean(dim=0)  # (S, N, T + 1, 2)
    return torch.einsum("snti,sntj->ntij", xy, xy) / max(samples - 1, 1)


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
    guard: Guard, data: Mapping[str, Any], mu: Tensor, log_var: Tensor, batch_size: int
) -> tuple[Tensor, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Plans (N, T, 3) screened at their start poses with the stored scans, for the steps the evaluator executes.

    Returns:
        the executed commands (N, T, 3); per sample: ``filtered`` (not mu), ``fallback``
        (no candidate was clear) and ``candidates_clear`` (a count); and one example's candidates.
    """
    n, parts = num_samples(data), []
    for a in range(0, n, batch_size):
        rows = np.arange(a, min(a + batch_size, n))
        parts.append(
            guard(
                rows,
                mu[rows],
                log_var[rows],
                to_tensor(data[keys.START][rows]),
                data[keys.LIDAR_HISTORY][rows],
                data[keys.APPROACH_POSES][rows],
                to_tensor(data[keys.MASK][rows]),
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
    """One policy on one dataset: per-sample metrics, the plans and the executed poses."""

    per_sample: dict[str, np.ndarray]
    mu: Tensor  # (N, T, 3)
    log_var: Tensor  # (N, T, 3)
    poses: Tensor  # (N, T + 1, 3)
    example: dict[str, np.ndarray] | None = None  # a guarded row's example candidates


def _policies(
    models: Mapping[str, tuple[torch.nn.Module, str]], data: Mapping[str, Any], train: Mapping[str, Any]
) -> dict[str, tuple[Policy, str]]:
    policies = {name: (model_policy(model), context) for name, (model, context) in models.items()}
    policies[names.EXPERT] = (expert_policy(data), "history")
    policies[names.BLIND] = (blind_policy(train, data), "history")
    return policies


def _guarded_rows(
    model: Scored, guards: Mapping[str, Guard], data: Mapping[str, Any], world: DataConfig, cfg: EvaluateConfig
) -> dict[str, Scored]:
    """The model's plans through each guard, scored like any row."""
    rows = {}
    for row, guard in guards.items():
        commands, extra, example = guard_open_loop(guard, data, model.mu, model.log_var, cfg.batch_size)
        per_sample, poses = score(data, commands, model.log_var, world, cfg)
        rows[row] = Scored({**per_sample, **extra}, commands, model.log_var, poses, example)
    return rows


def evaluate_open_loop(
    models: Mapping[str, tuple[torch.nn.Module, str]],
    sets: Mapping[str, Mapping[str, Any]],
    train: Mapping[str, Any],
    guards: Mapping[str, Mapping[str, Guard]],
    world: DataConfig,
    cfg: EvaluateConfig,
) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Scored]]]:
    """Every model (name -> (model, its lidar.context)), the expert, the blind baseline and the
    safety-filtered model (set -> row -> guard) on every set.

    Returns:
        row -> set -> ``aggregate`` results, and set -> row -> ``Scored``.
    """
    results: dict[str, dict[str, Any]] = {}
    scored: dict[str, dict[str, Scored]] = {}
    for split, data in sets.items():
        scored[split] = {}
        for row, (policy, context) in _policies(models, data, train).items():
            mu, log_var = plan_open_loop(policy, data, context, cfg.batch_size)
            per_sample, poses = score(data, mu, log_var, world, cfg)
            scored[split][row] = Scored(per_sample, mu, log_var, poses)
        scored[split].update(_guarded_rows(scored[split][names.MODEL], guards.get(split, {}), data, world, cfg))
        for row, s in scored[split].items():
            results.setdefault(row, {})[split] = aggregate(s.per_sample, data[keys.CATEGORY])
    return results, scored


def prediction_arrays(data: Mapping[str, Any], rows: Mapping[str, Scored], world: DataConfig) -> dict[str, np.ndarray]:
    """Per-sample arrays of the model's plans for the figures: scenes, paths, 1-sigma spreads, metrics.

    The model's metrics keep their names; every other row's (``blind``, ...) are prefixed with it.
    """
    model = rows[names.MODEL]
    start, mask = to_tensor(data[keys.START]), to_tensor(data[keys.MASK])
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
        "mu": model.mu.float().numpy(),
        "sigma": torch.exp(0.5 * model.log_var).float().numpy(),
        "position_cov": position_spread(model.mu, model.log_var, start, mask, world).float().numpy(),
    }
    if names.MODEL_SAFETY in rows:
        guarded = rows[names.MODEL_SAFETY]
        arrays["safety_poses"] = guarded.poses.float().numpy()
        arrays.update({f"safety_example_{k}": v for k, v in (guarded.example or {}).items()})
    for row, scored in rows.items():
        prefix = "" if row == names.MODEL else f"{row}_"
        arrays.update({prefix + k: v for k, v in scored.per_sample.items()})
    return arrays
