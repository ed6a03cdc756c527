"""Evaluation of planning policies (open and closed loop), reference rows, embedding retrieval, latency.

A *policy* maps an ``Observation`` (what the robot senses at its pose, and how many
steps it has executed since the start pose) to a Gaussian plan ``(mu, log_var)`` of
shape (B, T, 3). The trained trajectory model, the expert and the blind baseline
are all policies, scored by the same ``score``:

* **Open loop.** The plan made at the start pose from the stored sensors is executed
  for the ground-truth number of valid steps (the mask), ``rollout(clamp(mu, -1, 1),
  start, mask=mask)``, and compared with the expert's stored poses.
* **Closed loop** (receding horizon). Observe, plan, execute the first
  ``evaluate.replan_every`` steps, then observe again with ``sim.sensors``: a fresh
  depth image at the new pose and the LiDAR history of the last 51 poses (the scans
  rendered along the executed steps appended to the approach scans); repeat until
  the ground-truth number of steps is executed.

Reference rows, computed by the same code: the **expert** (its own commands replayed:
0 cm and 100% by construction, a check of the evaluator) and a **blind** baseline
that ignores perception (the mean expert commands of the instruction's category and
parameters in the training set, with their per-step variance as sigma).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from zstl import keys, metrics
from zstl.config import CameraConfig, DataConfig, EvaluateConfig, LidarConfig
from zstl.data import scene_at, scene_batch
from zstl.kinematics import rollout
from zstl.models.trajectory import LOG_VAR_MAX, LOG_VAR_MIN
from zstl.predict import scene_to_dict
from zstl.sim.instructions import CATEGORIES, PERCEPTION_CATEGORIES, phrasings, render
from zstl.sim.scene import Scene
from zstl.sim.sensors import depth_image, lidar_scans

RATES = ("collision_free", "success", "pose_success", "within_1sigma", "within_2sigma")
PAIRS = (("text", "depth"), ("text", "lidar"), ("text", "action"), ("depth", "lidar"))
EMBEDDING_MODALITIES = ("text", "depth", "lidar", "action")


@dataclass(frozen=True)
class Observation:
    """What a policy sees for a batch of B samples."""

    rows: np.ndarray  # (B,) rows of the dataset
    steps: np.ndarray  # (B,) steps executed since the start pose (0 in open loop)
    instruction: list[str]
    depth: np.ndarray  # (B, H, W) in [0, 1]
    lidar: np.ndarray  # (B, 51, R) in [-1, 1]


Plan = tuple[Tensor, Tensor]  # mu, log_var: (B, T, 3) float64
Policy = Callable[[Observation], Plan]


def _t(x: Any, dtype: torch.dtype = torch.float64) -> Tensor:
    """A copy as a tensor (the dataset's arrays are read-only Arrow buffers)."""
    return torch.tensor(np.asarray(x), dtype=dtype)


def subset(data: Mapping[str, Any], rows: Sequence[int]) -> dict[str, Any]:
    """The rows ``rows`` of a loaded dataset (arrays and per-sample lists alike)."""
    idx = np.asarray(rows, dtype=int)
    return {k: (v[idx] if isinstance(v, np.ndarray) else [v[i] for i in idx]) for k, v in data.items()}


def num_samples(data: Mapping[str, Any]) -> int:
    return len(data[keys.SAMPLE_ID])


# ----- observations and policies ------------------------------------------------------


def stored_observation(data: Mapping[str, Any], rows: np.ndarray, lidar_context: str) -> Observation:
    """The dataset's own sensors at the start pose; ``lidar_context`` picks the history or future scans."""
    return Observation(
        rows=rows,
        steps=np.zeros(len(rows), dtype=int),
        instruction=[str(s) for s in data[keys.INSTRUCTION][rows]],
        depth=data[keys.DEPTH][rows],
        lidar=data[keys.LIDAR_COLUMN[lidar_context]][rows],
    )


def sense(scene: Scene, trail: np.ndarray, camera: CameraConfig, lidar: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Render from scratch the depth image at the last pose of ``trail`` (P, 3) and the LiDAR
    history along its last 51 poses, as the generator does.

    Returns:
        depth (H, W), scans (51, R): the same layout as the dataset's ``lidar_history``.
    """
    history = trail[-keys.NUM_SCANS :]
    if len(history) < keys.NUM_SCANS:  # a short trail: the robot stood still before it
        history = np.concatenate([np.repeat(history[:1], keys.NUM_SCANS - len(history), axis=0), history])
    return depth_image(scene, trail[-1], camera), lidar_scans(scene, history, lidar.num_rays, lidar.max_range)


def model_policy(model: torch.nn.Module) -> Policy:
    """The trajectory model as a policy: depth, LiDAR and text in, (mu, log_var) out, on CPU."""
    model.eval()

    def plan(obs: Observation) -> Plan:
        batch = {
            "instruction": obs.instruction,
            "depth": _t(obs.depth, torch.float32).unsqueeze(1),  # (B, 1, H, W)
            "lidar": _t(obs.lidar, torch.float32),  # (B, 51, R)
        }
        with torch.inference_mode():
            mu, log_var = decode_plan(model, batch)
        return mu.double(), log_var.double()

    return plan


def decode_plan(model: torch.nn.Module, batch: Mapping[str, Any]) -> Plan:
    """A ``TrajectoryModel``'s Gaussian plan without its contrastive embeddings, which would
    need the expert's actions: what a deployed robot can compute."""
    return model.plan(batch)


def replay_policy(mu: np.ndarray, log_var: np.ndarray) -> Policy:
    """A fixed plan per dataset row (N, T, 3), advanced by the steps already executed."""

    def plan(obs: Observation) -> Plan:
        return _t(_advance(mu[obs.rows], obs.steps)), _t(_advance(log_var[obs.rows], obs.steps))

    return plan


def _advance(plans: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Drop the first ``steps[i]`` steps of plan i (B, T, 3) and zero-pad at the end."""
    out = np.zeros_like(plans)
    horizon = plans.shape[1]
    for i, s in enumerate(steps):
        out[i, : horizon - s] = plans[i, s:]
    return out


def expert_policy(data: Mapping[str, Any]) -> Policy:
    """The expert's own commands, with the smallest sigma the model can express."""
    actions = np.asarray(data[keys.ACTIONS], dtype=np.float64)
    return replay_policy(actions, np.full_like(actions, LOG_VAR_MIN))


def blind_plans(train: Mapping[str, Any], data: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and log-variance (N, T, 3) of the training experts' commands per category and parameters.

    A (category, parameters) pair absent from the training set falls back to the
    category's mean, and one seen once takes the category's variance; a category
    absent altogether falls back to standing still with sigma 1.
    """
    actions = np.asarray(train[keys.ACTIONS], dtype=np.float64)
    by_task = _group_rows([f"{c}|{p}" for c, p in zip(train[keys.CATEGORY], train[keys.TASK_PARAMS])])
    by_category = _group_rows(list(train[keys.CATEGORY]))
    n, shape = num_samples(data), actions.shape[1:]
    mu, log_var = np.zeros((n, *shape)), np.zeros((n, *shape))
    for i, (category, task) in enumerate(zip(data[keys.CATEGORY], data[keys.TASK_PARAMS])):
        same_category = by_category.get(category)
        rows = by_task.get(f"{category}|{task}", same_category)
        if rows is None:
            continue
        spread = rows if len(rows) > 1 else same_category  # one sample has no variance
        mu[i] = actions[rows].mean(axis=0)
        log_var[i] = np.clip(np.log(actions[spread].var(axis=0) + 1e-12), LOG_VAR_MIN, LOG_VAR_MAX)
    return mu, log_var


def _group_rows(labels: Sequence[str]) -> dict[str, np.ndarray]:
    names, inverse = np.unique(np.asarray(labels), return_inverse=True)
    return {str(name): np.flatnonzero(inverse == k) for k, name in enumerate(names)}


def blind_policy(train: Mapping[str, Any], data: Mapping[str, Any]) -> Policy:
    return replay_policy(*blind_plans(train, data))


# ----- execution ----------------------------------------------------------------------


def plan_open_loop(policy: Policy, data: Mapping[str, Any], lidar_context: str, batch_size: int) -> Plan:
    """Plans (N, T, 3) made at the start poses from the stored sensors."""
    n = num_samples(data)
    plans = [
        policy(stored_observation(data, np.arange(a, min(a + batch_size, n)), lidar_context))
        for a in range(0, n, batch_size)
    ]
    return torch.cat([p[0] for p in plans]), torch.cat([p[1] for p in plans])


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


def closed_loop(
    policy: Policy,
    data: Mapping[str, Any],
    world: DataConfig,
    lidar: LidarConfig,
    replan_every: int,
    batch_size: int,
) -> Plan:
    """Receding-horizon execution; returns the executed commands and their log-variances (N, T, 3).

    Every sample replans at steps 0, k, 2k, ... (k = ``replan_every``) from a fresh
    observation until its ground-truth number of valid steps is executed; each
    executed step keeps the mean and log-variance of the plan it came from, so
    ``score`` applies unchanged.
    """
    n, horizon = num_samples(data), data[keys.ACTIONS].shape[1]
    total = data[keys.MASK].sum(axis=1).round().astype(int)
    robots = [
        _Robot(scene_at(data, i, world.arena_size), data[keys.APPROACH_POSES][i], data[keys.LIDAR_HISTORY][i])
        for i in range(n)
    ]
    mu_exec, log_var_exec = (
        torch.zeros(n, horizon, 3, dtype=torch.float64),
        torch.zeros(n, horizon, 3, dtype=torch.float64),
    )
    for t in range(0, horizon, replan_every):
        k = min(replan_every, horizon - t)
        active = np.flatnonzero(total > t)
        for a in range(0, len(active), batch_size):
            rows = active[a : a + batch_size]
            views = [robots[i].observe(world.camera) for i in rows]
            obs = Observation(
                rows=rows,
                steps=np.full(len(rows), t),
                instruction=[str(data[keys.INSTRUCTION][i]) for i in rows],
                depth=np.stack([v[0] for v in views]),
                lidar=np.stack([v[1] for v in views]),
            )
            mu, log_var = policy(obs)
            mu_exec[rows, t : t + k], log_var_exec[rows, t : t + k] = mu[:, :k], log_var[:, :k]
            here = _t(np.stack([robots[i].poses[-1] for i in rows]))
            poses = rollout(mu[:, :k].clamp(-1.0, 1.0), here, dt=world.dt, v_max=world.v_max, w_max=world.w_max)
            for j, i in enumerate(rows):
                robots[i].move(poses[j, 1:].numpy(), lidar)
    return mu_exec, log_var_exec


def score(
    data: Mapping[str, Any], mu: Tensor, log_var: Tensor, world: DataConfig, cfg: EvaluateConfig
) -> tuple[dict[str, np.ndarray], Tensor]:
    """Per-sample metrics of plans (N, T, 3) against the dataset's experts, and the executed poses.

    The commands are clamped to [-1, 1] (what the robot can execute) for the rollout
    and the velocity errors; the NLL and calibration use the raw Gaussian.

    Returns:
        metric name -> (N,) array, and the executed poses (N, T + 1, 3).
    """
    target, mask = _t(data[keys.ACTIONS]), _t(data[keys.MASK])
    commands = mu.clamp(-1.0, 1.0)
    poses = rollout(commands, _t(data[keys.START]), dt=world.dt, v_max=world.v_max, w_max=world.w_max, mask=mask)
    mse, mae = metrics.velocity_errors(commands, target, mask)
    expert = _t(data[keys.EXPERT_POSES])
    mpe, fpe = metrics.position_errors_cm(poses, expert, mask)
    heading = metrics.heading_errors_deg(poses, expert, mask)
    clearance = metrics.path_clearance(poses, scene_batch(data, range(num_samples(data))), cfg.collision_substeps)
    per_sample = {
        "vel_mse": mse,
        "vel_mae": mae,
        "mpe_cm": mpe,
        "fpe_cm": fpe,
        "min_clearance_m": clearance,
        "collision_free": clearance >= world.robot_radius,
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
        "overall": rows(np.ones(len(categories), dtype=bool)),
        "word": rows(~np.isin(categories, PERCEPTION_CATEGORIES)),
        "perception": rows(np.isin(categories, PERCEPTION_CATEGORIES)),
        "per_category": {c: rows(categories == c) for c in CATEGORIES if np.any(categories == c)},
    }


def position_spread(
    mu: Tensor, log_var: Tensor, start: Tensor, mask: Tensor, world: DataConfig, samples: int = 64, seed: int = 0
) -> Tensor:
    """Covariance (N, T + 1, 2, 2) of the positions reached by commands sampled from N(mu, sigma^2).

    Monte Carlo through the shared rollout; the 1-sigma ellipses drawn in the galleries.
    """
    generator = torch.Generator().manual_seed(seed)
    noise = torch.randn((samples, *mu.shape), generator=generator, dtype=mu.dtype)
    commands = (mu + torch.exp(0.5 * log_var) * noise).clamp(-1.0, 1.0)  # (S, N, T, 3)
    poses = rollout(
        commands, start.expand(samples, *start.shape), dt=world.dt, v_max=world.v_max, w_max=world.w_max, mask=mask
    )
    xy = poses[..., :2] - poses[..., :2].mean(dim=0)  # (S, N, T + 1, 2)
    return torch.einsum("snti,sntj->ntij", xy, xy) / max(samples - 1, 1)


# ----- embedding mode -----------------------------------------------------------------


def embed(
    model: torch.nn.Module, data: Mapping[str, Any], lidar_context: str, batch_size: int
) -> dict[str, np.ndarray]:
    """Unit embeddings (N, D) of the four modalities from the embedding model."""
    model.eval()
    n, parts = num_samples(data), []
    for a in range(0, n, batch_size):
        rows = np.arange(a, min(a + batch_size, n))
        batch = {
            "instruction": [str(s) for s in data[keys.INSTRUCTION][rows]],
            "depth": _t(data[keys.DEPTH][rows], torch.float32).unsqueeze(1),  # (B, 1, H, W)
            "lidar": _t(data[keys.LIDAR_COLUMN[lidar_context]][rows], torch.float32),
            "actions": _t(data[keys.ACTIONS][rows], torch.float32),
            "mask": _t(data[keys.MASK][rows], torch.float32),
        }
        with torch.inference_mode():
            parts.append({m: e.double().numpy() for m, e in model(batch).items()})
    return {m: np.concatenate([p[m] for p in parts]) for m in EMBEDDING_MODALITIES}


def _sample_groups(data: Mapping[str, Any], pair: tuple[str, str]) -> np.ndarray:
    """Sample-level positives: the sample itself, and for pairs with text every sample of the
    same instruction, since identical instructions have identical text embeddings."""
    if "text" in pair:
        return np.unique(np.asarray(data[keys.INSTRUCTION]), return_inverse=True)[1]
    return np.arange(num_samples(data))


def retrieval_metrics(emb: Mapping[str, np.ndarray], data: Mapping[str, Any]) -> dict[str, Any]:
    """Recall@1/5/10 and median rank for each pair in both directions, at sample and category level,
    and the mean cosine similarity of positive and negative (sample-level) pairs."""
    out: dict[str, Any] = {"sample": {}, "category": {}, "cosine": {}}
    categories = np.asarray(data[keys.CATEGORY_ID])
    for a, b in PAIRS:
        similarity = emb[a] @ emb[b].T  # (N, N)
        samples = _sample_groups(data, (a, b))
        for level, groups in (("sample", samples), ("category", categories)):
            positive = groups[:, None] == groups[None, :]
            out[level][f"{a}_to_{b}"] = metrics.retrieval_summary(metrics.retrieval_ranks(similarity, positive))
            out[level][f"{b}_to_{a}"] = metrics.retrieval_summary(metrics.retrieval_ranks(similarity.T, positive.T))
        out["cosine"][f"{a}_{b}"] = metrics.cosine_by_pair_type(emb[a], emb[b], samples[:, None] == samples[None, :])
    return out


def category_prompts(train: Mapping[str, Any], held_out: int, seed: int) -> tuple[list[str], np.ndarray]:
    """Every seen phrasing of every category, rendered with each task parameter set of the training data.

    These texts, embedded and averaged per category, are the zero-shot classifier;
    the held-out phrasings of ``zs_instructions`` are never among them.
    """
    rng = np.random.default_rng(seed)
    texts, labels = [], []
    for label, category in enumerate(CATEGORIES):
        tasks = sorted({p for c, p in zip(train[keys.CATEGORY], train[keys.TASK_PARAMS]) if c == category})
        for template in phrasings(category, held_out, zero_shot=False):
            for task in tasks:
                texts.append(render(category, json.loads(task), template, rng))
                labels.append(label)
    return texts, np.asarray(labels, dtype=int)


def embed_texts(model: torch.nn.Module, texts: Sequence[str], batch_size: int) -> np.ndarray:
    """Unit text embeddings (M, D) of free-standing texts, through the model's text tower."""
    model.eval()
    parts = []
    for a in range(0, len(texts), batch_size):
        with torch.inference_mode():
            features = model.proj["text"](model.text(list(texts[a : a + batch_size])))
        parts.append(torch.nn.functional.normalize(features, dim=-1).double().numpy())
    return np.concatenate(parts) if parts else np.zeros((0, 1))


def zero_shot_accuracy(emb: Mapping[str, np.ndarray], labels: np.ndarray, prototypes: np.ndarray) -> dict[str, float]:
    """Per modality, the percentage of samples whose nearest category prototype is their category."""
    return {
        m: float(100.0 * np.mean(metrics.nearest_prototype(emb[m], prototypes) == labels)) for m in EMBEDDING_MODALITIES
    }


def similarity_matrices(emb: Mapping[str, np.ndarray], labels: np.ndarray) -> dict[str, list[list[float | None]]]:
    """Per pair, the (11, 11) mean cosine similarity between categories, for the figure.

    Rows and columns of categories absent from the set are null.
    """
    absent = ~np.isin(np.arange(len(CATEGORIES)), labels)
    out = {}
    for a, b in PAIRS:
        matrix = metrics.class_similarity(emb[a], emb[b], labels, len(CATEGORIES)).astype(object)
        matrix[absent, :] = None
        matrix[:, absent] = None
        out[f"{a}_{b}"] = matrix.tolist()
    return out


# ----- latency ------------------------------------------------------------------------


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


# ----- the evaluate stage's sections ----------------------------------------------------


@dataclass(frozen=True)
class Scored:
    """One policy on one dataset: per-sample metrics, the plans and the executed poses."""

    per_sample: dict[str, np.ndarray]
    mu: Tensor  # (N, T, 3)
    log_var: Tensor  # (N, T, 3)
    poses: Tensor  # (N, T + 1, 3)


def evaluate_open_loop(
    models: Mapping[str, tuple[torch.nn.Module, str]],
    sets: Mapping[str, Mapping[str, Any]],
    train: Mapping[str, Any],
    world: DataConfig,
    cfg: EvaluateConfig,
) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Scored]]]:
    """Every model (name -> (model, its lidar.context)), the expert and the blind baseline on every set.

    Returns:
        row -> set -> ``aggregate`` results, and set -> row -> ``Scored``.
    """
    results: dict[str, dict[str, Any]] = {}
    scored: dict[str, dict[str, Scored]] = {}
    for split, data in sets.items():
        policies = {name: (model_policy(model), context) for name, (model, context) in models.items()}
        policies["expert"] = (expert_policy(data), "history")
        policies["blind"] = (blind_policy(train, data), "history")
        scored[split] = {}
        for row, (policy, context) in policies.items():
            mu, log_var = plan_open_loop(policy, data, context, cfg.batch_size)
            per_sample, poses = score(data, mu, log_var, world, cfg)
            scored[split][row] = Scored(per_sample, mu, log_var, poses)
            results.setdefault(row, {})[split] = aggregate(per_sample, data[keys.CATEGORY])
    return results, scored


def closed_loop_rows(n: int, count: int) -> np.ndarray:
    """``count`` rows evenly spaced over ``range(n)`` (all of them when ``count >= n``)."""
    return (
        np.unique(np.round(np.linspace(0, n - 1, min(count, n))).astype(int)) if count and n else np.zeros(0, dtype=int)
    )


def evaluate_closed_loop(
    model: torch.nn.Module,
    data: Mapping[str, Any],
    open_loop: Scored,
    world: DataConfig,
    lidar: LidarConfig,
    cfg: EvaluateConfig,
) -> dict[str, Any]:
    """The model and the replayed expert in closed loop on a subset, beside the model's open loop there."""
    rows = closed_loop_rows(num_samples(data), cfg.closed_loop_samples)
    part = subset(data, rows)
    results = {}
    for name, policy in (("model", model_policy(model)), ("expert", expert_policy(part))):
        mu, log_var = closed_loop(policy, part, world, lidar, cfg.replan_every, cfg.batch_size)
        results[name] = aggregate(score(part, mu, log_var, world, cfg)[0], part[keys.CATEGORY])
    results["model_open_loop"] = aggregate({k: v[rows] for k, v in open_loop.per_sample.items()}, part[keys.CATEGORY])
    return results


def evaluate_embedding(
    model: torch.nn.Module,
    lidar_context: str,
    sets: Mapping[str, Mapping[str, Any]],
    train: Mapping[str, Any],
    held_out: int,
    seed: int,
    batch_size: int,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Retrieval, cosine and zero-shot classification per set, and the category similarity matrices."""
    texts, labels = category_prompts(train, held_out, seed)
    prototypes = metrics.class_prototypes(embed_texts(model, texts, batch_size), labels, len(CATEGORIES))
    results, similarity = {}, {}
    for split, data in sets.items():
        emb = embed(model, data, lidar_context, batch_size)
        categories = np.asarray(data[keys.CATEGORY_ID])
        results[split] = {"n": num_samples(data), **retrieval_metrics(emb, data)}
        results[split]["zero_shot_accuracy_pct"] = zero_shot_accuracy(emb, categories, prototypes)
        similarity[split] = similarity_matrices(emb, categories)
    return results, similarity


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


def prediction_arrays(data: Mapping[str, Any], rows: Mapping[str, Scored], world: DataConfig) -> dict[str, np.ndarray]:
    """Per-sample arrays of the model's plans for the figures: scenes, paths, 1-sigma spreads, metrics.

    The model's metrics keep their names; every other row's (``blind``, ...) are prefixed with it.
    """
    model = rows["model"]
    start, mask = _t(data[keys.START]), _t(data[keys.MASK])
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
    for row, scored in rows.items():
        prefix = "" if row == "model" else f"{row}_"
        arrays.update({prefix + k: v for k, v in scored.per_sample.items()})
    return arrays
