"""Training losses: Gaussian NLL, soft collision, symmetric InfoNCE. No trainable state.

The collision terms integrate the predicted commands with ``kinematics.rollout`` and
measure clearance with ``geometry.sdf``, the same functions the simulator and the
evaluator use. Following open_clip's ``ClipLoss``, the contrastive loss takes the
logit scale from the model; gathering features across ranks is the caller's job.
"""

from __future__ import annotations

import math
from typing import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor

from zstl.sim.kinematics import rollout
from zstl.schema.modalities import split_pair
from zstl.sim.geometry import SceneBatch, swept_sdf

LOG_2PI = math.log(2.0 * math.pi)


def gaussian_nll(mu: Tensor, log_var: Tensor, target: Tensor, mask: Tensor, beta: float = 0.0) -> Tensor:
    """The paper's trajectory NLL with per-dimension variances.

    ``sum_i m_i * 0.5 * (log sigma_i^2 + log 2 pi + (y_i - mu_i)^2 / sigma_i^2)``, summed
    over the 3 dimensions and divided by ``3 * sum_i m_i``: the mean over valid steps
    and dimensions, equal to ``GaussianNLLLoss(full=True, reduction="mean")`` when
    nothing is padded.

    Computed in float32, so it is safe under autocast.

    With ``beta`` > 0 it is the beta-NLL of Seitzer et al. (2022): each term is weighted
    by the detached ``sigma_i^(2 beta)``, so that a dimension the model calls uncertain
    still pulls its mean (beta = 1 gives the mean's gradient of a squared error).

    Args:
        mu, log_var, target: (B, T, 3). mask: (B, T) 0/1. beta: in [0, 1].
    """
    mu, log_var, target = mu.float(), log_var.float(), target.float()
    per_dim = 0.5 * (log_var + LOG_2PI + (target - mu) ** 2 * torch.exp(-log_var))  # (B, T, 3)
    if beta > 0.0:
        per_dim = per_dim * torch.exp(beta * log_var.detach())
    m = mask.to(per_dim.dtype)
    return (per_dim.sum(-1) * m).sum() / (m.sum() * per_dim.shape[-1]).clamp_min(1.0)


def _path_sdf(
    mu: Tensor, start: Tensor, scene: SceneBatch, mask: Tensor, *, dt: float, v_max: float, w_max: float, substeps: int
) -> tuple[Tensor, Tensor]:
    """Signed distance along the rolled-out path and the weight of each point.

    Returns (B, T*substeps + 1) distances and 0/1 weights: the start pose (fixed,
    not the plan's doing) and the points of padded steps weigh 0.
    """
    # float32: half-precision cumulative sums would drift along the path
    poses = rollout(mu.float(), start.float(), dt=dt, v_max=v_max, w_max=w_max, mask=mask)  # (B, T+1, 3)
    # point j >= 1 lies on step (j - 1) // S
    step_mask = mask.to(poses.dtype).repeat_interleave(substeps, dim=-1)  # (B, T*S)
    weights = torch.cat([torch.zeros_like(step_mask[:, :1]), step_mask], dim=-1)
    return swept_sdf(scene, poses, substeps), weights  # (B, T*S+1) each


def _weighted_mean(values: Tensor, weights: Tensor) -> Tensor:
    return (values * weights).sum() / weights.sum().clamp_min(1.0)


def collision_loss(
    mu: Tensor,
    start: Tensor,
    scene: SceneBatch,
    mask: Tensor,
    *,
    dt: float,
    v_max: float,
    w_max: float,
    robot_radius: float,
    margin: float,
    epsilon: float,
    substeps: int = 1,
) -> Tensor:
    """Soft collision penalty: mean over valid path points of ``eps * softplus((r + margin - sdf) / eps)``.

    A smooth hinge on the clearance: about ``r + margin - sdf`` when the disc is closer
    than the margin, and decaying like ``eps * exp(-(sdf - r - margin) / eps)`` away from
    it (below 1e-10 once 1 m clear at eps = 0.05). Gradients reach ``mu`` through the
    rollout and the SDF.

    Args:
        mu: (B, T, 3) normalised commands. start: (B, 3). mask: (B, T) 0/1.
        substeps: points per step along the swept path (1: the poses only).
    """
    distance, weights = _path_sdf(mu, start, scene, mask, dt=dt, v_max=v_max, w_max=w_max, substeps=substeps)
    penalty = epsilon * F.softplus((robot_radius + margin - distance) / epsilon)
    return _weighted_mean(penalty, weights)


def pose_loss(
    mu: Tensor, start: Tensor, expert_poses: Tensor, mask: Tensor, *, dt: float, v_max: float, w_max: float
) -> Tensor:
    """Error of the poses reached by executing ``mu`` against the expert's, over the valid steps.

    The commands go through ``kinematics.rollout`` (differentiable), so every step is
    pulled towards where its whole prefix leads. Per pose: the position error in
    metres plus the heading error ``sqrt(2 (1 - cos dtheta))`` (the chord, equal to
    ``|dtheta|`` for small angles and smooth everywhere but 0), each made smooth at 0
    with a 1 cm / 0.01 rad floor; the final pose is counted once more, since it is
    what success measures.

    Args:
        mu: (B, T, 3) normalised commands. start: (B, 3). expert_poses: (B, T + 1, 3).
        mask: (B, T) 0/1 valid steps, a prefix.
    """
    return _weighted_mean(*_pose_errors(mu, start, expert_poses, mask, dt=dt, v_max=v_max, w_max=w_max))


def sample_pose_errors(
    mu: Tensor, start: Tensor, expert_poses: Tensor, mask: Tensor, *, dt: float, v_max: float, w_max: float
) -> Tensor:
    """``pose_loss`` of each sample on its own: (B,), the weighted mean of its pose errors (0 for a
    sample without valid steps). Arguments as ``pose_loss``."""
    error, weights = _pose_errors(mu, start, expert_poses, mask, dt=dt, v_max=v_max, w_max=w_max)
    return (error * weights).sum(1) / weights.sum(1).clamp_min(1.0)


def _pose_errors(
    mu: Tensor, start: Tensor, expert_poses: Tensor, mask: Tensor, *, dt: float, v_max: float, w_max: float
) -> tuple[Tensor, Tensor]:
    """The error of the pose after each step (B, T) and its weight (B, T): the mask, the last valid step twice."""
    poses = rollout(mu.float(), start.float(), dt=dt, v_max=v_max, w_max=w_max, mask=mask)  # (B, T+1, 3)
    expert = expert_poses.float()
    position = ((poses[..., :2] - expert[..., :2]).square().sum(-1) + 1e-4).sqrt() - 1e-2  # (B, T+1)
    heading = (2.0 * (1.0 - torch.cos(poses[..., 2] - expert[..., 2])) + 1e-4).sqrt() - 1e-2  # (B, T+1)
    error = (position + heading)[:, 1:]  # (B, T): the pose after each step
    m = mask.to(error.dtype)
    last = F.one_hot(m.sum(1).round().long().clamp_min(1) - 1, m.shape[1]).to(error.dtype)  # (B, T)
    return error, m + last * (m.sum(1, keepdim=True) > 0)


def mode_loss(logits: Tensor, winner: Tensor, weights: Tensor | None = None) -> Tensor:
    """Cross-entropy of the candidates' scores (B, K) against the winning candidate (B,) long: the
    mean over the batch, or with ``weights`` (B,) their weighted sum over the weights' sum, at least 1."""
    if weights is None:
        return F.cross_entropy(logits.float(), winner)
    per_sample = F.cross_entropy(logits.float(), winner, reduction="none")  # (B,)
    return (per_sample * weights).sum() / weights.sum().clamp_min(1.0)


def stop_loss(running_logit: Tensor, mask: Tensor) -> Tensor:
    """Binary cross-entropy of the per-step "still running" logits (B, T) against the mask (B, T),
    the mean over every step: the expert's valid steps are running, its padded ones are not."""
    return F.binary_cross_entropy_with_logits(running_logit.float(), mask.float())


def info_nce(a: Tensor, b: Tensor, logit_scale: Tensor | float, groups: Tensor | None = None) -> Tensor:
    """Symmetric InfoNCE, ``0.5 * (CE(a -> b) + CE(b -> a))``, logits ``scale * a @ b.T``.

    ``a`` and ``b`` (B, D) are L2-normalised here (a no-op for unit inputs). With
    ``groups`` (B,) long, samples that share a group id (same instruction, or same
    category and parameters) are all positives of each other, not false negatives:
    each row's target is uniform over its group's columns. The loss is reported as
    the cross-entropy to that target minus the target's entropy (log of the group
    size), i.e. the KL divergence, so perfect alignment scores 0 with or without
    groups; the gradient is the cross-entropy's. ``groups=None``: the diagonal only.
    """
    a, b = F.normalize(a.float(), dim=-1), F.normalize(b.float(), dim=-1)
    logits = logit_scale * a @ b.T  # (B, B)
    if groups is None:
        target = torch.arange(len(a), device=a.device)
        return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target))
    positive = (groups[:, None] == groups[None, :]).to(logits.dtype)  # (B, B), symmetric
    target = positive / positive.sum(dim=1, keepdim=True)
    entropy = torch.log(positive.sum(dim=1)).mean()
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target)) - entropy


def contrastive_loss(
    embeddings: Mapping[str, Tensor],
    pairs: Mapping[str, float],
    logit_scale: Tensor | float,
    groups: Tensor | None = None,
) -> Tensor:
    """Weighted sum of ``info_nce`` over pairs keyed ``"a-b"`` (e.g. ``{"text-action": 1.0}``)."""
    terms = []
    for key, weight in pairs.items():
        first, second = split_pair(key)
        terms.append(weight * info_nce(embeddings[first], embeddings[second], logit_scale, groups))
    if not terms:
        return torch.zeros(())
    return torch.stack(terms).sum()


def total_loss(
    nll: Tensor,
    collision: Tensor,
    contrastive: Tensor,
    pose: Tensor | None = None,
    stop: Tensor | None = None,
    mode: Tensor | None = None,
    *,
    w_t: float,
    w_coll: float,
    w_c: float,
    w_pose: float = 0.0,
    w_stop: float = 0.0,
    w_mode: float = 0.0,
) -> tuple[Tensor, dict[str, Tensor]]:
    """``w_t * nll + w_coll * collision + w_c * contrastive + w_pose * pose + w_stop * stop + w_mode * mode``,
    and the terms, detached, for logging (``pose``, ``stop`` and ``mode`` only when given).

    The logged terms stay tensors (unweighted, on the device), so logging forces no sync.
    """
    total = w_t * nll + w_coll * collision + w_c * contrastive
    terms = {"nll": nll, "collision": collision, "contrastive": contrastive}
    if pose is not None:
        total = total + w_pose * pose
        terms["pose"] = pose
    if stop is not None:
        total = total + w_stop * stop
        terms["stop"] = stop
    if mode is not None:
        total = total + w_mode * mode
        terms["mode"] = mode
    terms["total"] = total
    return total, {k: v.detach() for k, v in terms.items()}
