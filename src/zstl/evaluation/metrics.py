"""Evaluation metrics: pure functions, no models and no I/O.

Trajectory metrics are per sample, so that they can be grouped by category:

* velocity MSE / MAE over the valid steps of the two commanded velocities, v and
  omega (channel 1 of ``[v, 0, omega]`` is always 0 and would only dilute them);
* mean and final position error in cm, on poses from ``kinematics.rollout``;
* final heading error in degrees, the wrapped angle between the final headings, so
  that a turn of the wrong angle or direction counts against a plan even where its
  position is right (*pose success* asks for both);
* minimum clearance along the path swept between poses
  (``geometry.swept_sdf``), hence collision-free
  (no point with ``sdf < robot radius``) and success (final error under a threshold);
* the NLL of ``losses.gaussian_nll`` and the calibration of the predicted sigma: the
  fraction of true velocities inside the 1-sigma and 2-sigma intervals;
* stopping: the distance and turn executed after the expert's last step (*overshoot*);
  the stop step and whether the last steps stand still are ``sim.execution.stop_steps``
  and ``sim.execution.stopped``, the rule a robot executes by;
* beside every rate, its 95% interval over the samples (``stats``).

Retrieval metrics take a similarity matrix and a boolean matrix of positives, so
the same code serves sample-level and category-level retrieval in both directions.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from zstl.evaluation import stats
from zstl.schema.names import CI95
from zstl.sim.execution import VELOCITY_CHANNELS
from zstl.sim.kinematics import wrap_angle
from zstl.training.losses import gaussian_nll

RECALL_KS = (1, 5, 10)
MEDIANS = ("fpe_cm", "heading_error_deg", "overshoot_cm", "overshoot_deg", "stop_error_steps")


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Per-sample mean of (N, T, C) values over the valid steps of mask (N, T) -> (N,)."""
    m = mask.to(values.dtype).unsqueeze(-1).expand_as(values)
    return (values * m).sum((1, 2)) / m.sum((1, 2)).clamp_min(1.0)


def velocity_errors(commands: Tensor, target: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Per-sample masked MSE and MAE of v and omega.

    Args:
        commands, target: (N, T, 3) normalised commands. mask: (N, T) 0/1.

    Returns:
        mse (N,), mae (N,).
    """
    diff = (commands - target)[..., VELOCITY_CHANNELS]  # (N, T, 2)
    return _masked_mean(diff**2, mask), _masked_mean(diff.abs(), mask)


def position_errors_cm(poses: Tensor, reference: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Mean (over the valid steps) and final position errors between two rollouts, in cm.

    Args:
        poses, reference: (N, T + 1, 3) poses, the start pose first.
        mask: (N, T) 0/1 valid steps, a prefix; the final pose is the one after the last valid step.

    Returns:
        mean error (N,), final error (N,).
    """
    dist = (poses[..., :2] - reference[..., :2]).norm(dim=-1) * 100.0  # (N, T + 1)
    m = mask.to(dist.dtype)
    mean = (dist[:, 1:] * m).sum(1) / m.sum(1).clamp_min(1.0)
    last = final_index(mask)
    final = dist.gather(1, last[:, None]).squeeze(1)
    return mean, final


def final_index(mask: Tensor) -> Tensor:
    """Index of the pose after the last valid step of a prefix mask (N, T) -> (N,) long."""
    return mask.sum(1).round().long()


def heading_errors_deg(poses: Tensor, reference: Tensor, mask: Tensor) -> Tensor:
    """Absolute final heading error in degrees, wrapped to [0, 180].

    Args:
        poses, reference: (N, T + 1, 3) poses ``[x, y, theta]``, the start pose first.
        mask: (N, T) 0/1 valid steps, a prefix.

    Returns:
        (N,) degrees.
    """
    last = final_index(mask)[:, None]  # (N, 1)
    delta = poses[..., 2].gather(1, last) - reference[..., 2].gather(1, last)  # (N, 1)
    wrapped = wrap_angle(delta).abs()
    return torch.rad2deg(wrapped.squeeze(1))


def overshoot(commands: Tensor, expert_end: Tensor, *, metres_per_step: float, radians_per_step: float) -> tuple[Tensor, Tensor]:
    """Distance (cm) and turn (deg) executed after the expert's last step, (N,) each.

    Args:
        commands: (N, T, 3) executed normalised commands. expert_end: (N,) long, the step after
            the expert's last step (its stop step). metres_per_step / radians_per_step: ``v_max * dt``, ``w_max * dt``.
    """
    after = (torch.arange(commands.shape[1])[None, :] >= expert_end[:, None]).to(commands.dtype)  # (N, T)
    distance = (commands[..., 0].abs() * after).sum(1) * metres_per_step * 100.0
    turn = torch.rad2deg((commands[..., 2].abs() * after).sum(1) * radians_per_step)
    return distance, turn


def per_sample_nll(mu: Tensor, log_var: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """``losses.gaussian_nll`` of each sample on its own: (N, T, 3) x 3, (N, T) -> (N,)."""
    return torch.stack(
        [gaussian_nll(mu[i : i + 1], log_var[i : i + 1], target[i : i + 1], mask[i : i + 1]) for i in range(len(mu))]
    )


def sigma_coverage(mu: Tensor, log_var: Tensor, target: Tensor, mask: Tensor, k: float) -> Tensor:
    """Per-sample fraction of valid v and omega targets within ``k`` predicted sigmas of mu -> (N,).

    For a calibrated Gaussian this is 68.3% at k = 1 and 95.4% at k = 2.
    """
    sigma = torch.exp(0.5 * log_var)
    inside = ((target - mu).abs() <= k * sigma)[..., VELOCITY_CHANNELS]  # (N, T, 2)
    return _masked_mean(inside.to(mu.dtype), mask)


def retrieval_ranks(similarity: np.ndarray, positive: np.ndarray) -> np.ndarray:
    """1-based rank of the best-scoring positive key for each query.

    Negatives that tie with it count half, so a model that scores everything alike
    ranks at chance, not first.

    Args:
        similarity: (Q, K) query-key scores. positive: (Q, K) bool, at least one per row.

    Returns:
        (Q,) ranks (multiples of 0.5).
    """
    best = np.where(positive, similarity, -np.inf).max(axis=1, keepdims=True)  # (Q, 1)
    negative = ~positive
    above = ((similarity > best) & negative).sum(axis=1)
    ties = ((similarity == best) & negative).sum(axis=1)
    return 1.0 + above + 0.5 * ties


def retrieval_summary(ranks: np.ndarray, ks: Sequence[int] = RECALL_KS) -> dict[str, float]:
    """Recall@K in percent and the median rank."""
    out = {f"recall_at_{k}_pct": float(100.0 * np.mean(ranks <= k)) for k in ks}
    out["median_rank"] = float(np.median(ranks))
    return out


def cosine_by_pair_type(a: np.ndarray, b: np.ndarray, positive: np.ndarray) -> dict[str, float | None]:
    """Mean cosine similarity of positive and of negative pairs of unit embeddings a, b (N, D)."""
    similarity = a @ b.T  # (N, N)
    negative = ~positive
    return {
        "positive": float(similarity[positive].mean()),
        "negative": float(similarity[negative].mean()) if negative.any() else None,
    }


def class_means(embeddings: np.ndarray, labels: np.ndarray, num_classes: int) -> np.ndarray:
    """Mean embedding of each class: (M, D), (M,) -> (num_classes, D); zeros for an empty class."""
    means = np.zeros((num_classes, embeddings.shape[1]))
    for c in range(num_classes):
        if np.any(labels == c):
            means[c] = embeddings[labels == c].mean(axis=0)
    return means


def class_prototypes(embeddings: np.ndarray, labels: np.ndarray, num_classes: int) -> np.ndarray:
    """Unit mean embedding of each class, the zero-shot classifier's prototypes -> (num_classes, D)."""
    means = class_means(embeddings, labels, num_classes)
    norms = np.linalg.norm(means, axis=1, keepdims=True)
    return means / np.where(norms > 0, norms, 1.0)


def class_similarity(a: np.ndarray, b: np.ndarray, labels: np.ndarray, num_classes: int) -> np.ndarray:
    """(C, C) mean cosine similarity between a-embeddings of class r and b-embeddings of class c.

    The mean of the dot products over all pairs is the dot product of the class means.
    """
    return class_means(a, labels, num_classes) @ class_means(b, labels, num_classes).T


def nearest_prototype(embeddings: np.ndarray, prototypes: np.ndarray) -> np.ndarray:
    """Index of the most similar prototype for each embedding: (N, D), (C, D) -> (N,)."""
    return np.argmax(embeddings @ prototypes.T, axis=1)


def latency_ms(seconds: Sequence[float]) -> dict[str, float]:
    """p50, p95 and mean of timings given in seconds, in milliseconds."""
    ms = 1000.0 * np.asarray(seconds, dtype=np.float64)
    return {"p50_ms": float(np.percentile(ms, 50)), "p95_ms": float(np.percentile(ms, 95)), "mean_ms": float(ms.mean())}


def rate_interval(values: np.ndarray, fractional: bool) -> list[float] | None:
    """95% interval in percent of a rate over per-sample values (N,): Wilson for 0/1 outcomes, the
    seeded bootstrap over samples for a fraction per sample; None for no samples."""
    interval = stats.bootstrap_interval(values) if fractional else stats.binary_interval(values)
    return None if interval is None else list(interval)


def summarize(
    per_sample: Mapping[str, np.ndarray], rates: Sequence[str], fractional: Sequence[str] = ()
) -> dict[str, Any]:
    """Means of per-sample metrics; the 0/1 or fractional ``rates`` become ``<name>_pct``, each with
    its 95% interval ``<name>_pct_ci95`` (``[low, high]``, percent): Wilson for a 0/1 rate, the
    bootstrap over samples for a rate named in ``fractional`` (a fraction per sample).

    A rate that is NaN for a sample is undefined there (intent success outside the perception
    categories): it is averaged over the samples where it is defined, with their count
    ``<name>_n``, and left out where it is defined for none.

    Also the sample count ``n`` (alone when it is 0) and the medians (``<name>_median``) of
    the final position and heading errors, the overshoot and the stop error.
    """
    n = len(next(iter(per_sample.values())))
    out: dict[str, Any] = {"n": n}
    if n == 0:
        return out
    for name, values in per_sample.items():
        values = np.asarray(values, dtype=np.float64)
        if name in rates and np.isnan(values).any():
            values = values[~np.isnan(values)]
            if not len(values):
                continue
            out[f"{name}_n"] = len(values)
        if name in rates:
            out[f"{name}_pct"] = float(100.0 * values.mean())
            out[f"{name}_pct{CI95}"] = rate_interval(values, name in fractional)
        else:
            out[name] = float(values.mean())
    for name in MEDIANS:
        if name in per_sample:
            out[f"{name}_median"] = float(np.median(per_sample[name]))
    return out
