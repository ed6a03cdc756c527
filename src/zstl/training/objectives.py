"""The training objectives: the loss of one batch and its detached terms.

* **Embedding.** The weighted sum of symmetric InfoNCE over ``embedding.pairs``.
* **Trajectory.** ``w_t * NLL + w_coll * collision + w_c * contrastive + w_pose * pose``,
  plus ``w_stop * stop`` with a stop head (``losses.total_loss``). With a mixture head
  (``trajectory.modes`` > 1) the trajectory terms are the winning candidate's, the one
  whose executed poses lie nearest the expert's (winner-takes-all), plus ``w_mode`` times
  the scores' cross-entropy against it. With ``trajectory.mode_spread`` = e > 0 they are
  ``(1 - e)`` times the winner's plus ``e`` times their mean over the candidates. With
  ``trajectory.mode_margin`` = m > 0 the scores' cross-entropy of each sample is weighted by
  ``min(1, gap / m)``, the gap being the runner-up's pose error minus the winner's: where the
  candidates plan alike, which one wins is noise, and the score learns from the samples whose
  candidates differ (``go_around``'s sides).

Contrastive features are gathered across ranks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Protocol

import torch
from torch import Tensor

from zstl.config import Params
from zstl.schema.modalities import split_pair
from zstl.training import distributed
from zstl.training.batches import Batch
from zstl.models.trajectory import Mixture, select_mode
from zstl.training.losses import collision_loss, contrastive_loss, gaussian_nll, info_nce, mode_loss, pose_loss
from zstl.training.losses import sample_pose_errors, stop_loss, total_loss


class Objective(Protocol):
    """Loss of one batch: (outputs, batch, logit scale) -> (loss, detached terms)."""

    terms: tuple[str, ...]

    def __call__(self, outputs: Any, batch: Batch, logit_scale: Tensor) -> tuple[Tensor, dict[str, Tensor]]: ...


def _pair_term(pair: str) -> str:
    return "infonce_" + pair.replace("-", "_")


@dataclass(frozen=True)
class EmbeddingObjective:
    """Weighted sum of symmetric InfoNCE over modality pairs; same-group samples are positives."""

    pairs: Mapping[str, float]

    @property
    def terms(self) -> tuple[str, ...]:
        return (*(_pair_term(p) for p in self.pairs), "total")

    def __call__(self, outputs: Mapping[str, Tensor], batch: Batch, logit_scale: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        embeddings = {m: distributed.gather_with_grad(e.float()) for m, e in outputs.items()}  # (world*B, dim)
        groups = distributed.gather(batch["group"])
        losses = {}
        for pair in self.pairs:
            first, second = split_pair(pair)
            losses[pair] = info_nce(embeddings[first], embeddings[second], logit_scale, groups)
        total = sum(weight * losses[pair] for pair, weight in self.pairs.items())
        terms = {_pair_term(p): v.detach() for p, v in losses.items()}
        return total, {**terms, "total": total.detach()}


@dataclass(frozen=True)
class TrajectoryObjective:
    """``w_t * NLL + w_coll * collision + w_c * contrastive + w_pose * pose (+ w_stop * stop)``.

    With ``supervise_padding`` the NLL, collision and pose terms cover every step, the
    expert's padded steps (zero commands, its final pose held) included, so the plan
    learns to stand still once the task is done; otherwise they cover the mask's steps,
    as in the paper. With a stop head, ``stop`` is the BCE of its logits against the mask.
    """

    w_t: float
    w_coll: float
    w_c: float
    w_pose: float
    w_stop: float
    nll_beta: float
    supervise_padding: bool
    stop_head: bool
    pairs: Mapping[str, float]
    collision: Mapping[str, float]  # keyword arguments of ``losses.collision_loss``
    modes: int = 1
    w_mode: float = 0.0
    mode_spread: float = 0.0
    mode_margin: float = 0.0

    @property
    def terms(self) -> tuple[str, ...]:
        optional = (*(("stop",) if self.stop_head else ()), *(("mode",) if self.modes > 1 else ()))
        return ("nll", "collision", "contrastive", "pose", *optional, "total")

    @property
    def kinematic(self) -> dict[str, float]:
        return {k: self.collision[k] for k in ("dt", "v_max", "w_max")}

    def candidate_errors(self, mixture: Mixture, batch: Batch, steps: Tensor) -> Tensor:
        """(B, K), no gradient: each candidate's pose error (``losses.sample_pose_errors``)."""
        b, k = mixture.logits.shape
        rows = torch.arange(b, device=steps.device).repeat_interleave(k)  # (B*K,): the sample of each candidate
        with torch.no_grad():
            flat = mixture.mu.float().flatten(0, 1)  # (B*K, T, 3)
            errors = sample_pose_errors(flat, batch["start"][rows], batch["expert_poses"][rows], steps[rows], **self.kinematic)
        return errors.view(b, k)

    def winners(self, mixture: Mixture, batch: Batch, steps: Tensor) -> Tensor:
        """(B,) long: each sample's candidate whose executed poses lie nearest the expert's."""
        return self.candidate_errors(mixture, batch, steps).argmin(dim=1)

    def score_weights(self, errors: Tensor, margin: float | None = None) -> Tensor | None:
        """(B,) weights of the scores' cross-entropy from the candidates' errors (B, K):
        ``min(1, gap / m)``, gap = runner-up's error - winner's, m = ``margin`` or, by default,
        ``mode_margin``; None where m is 0."""
        margin = self.mode_margin if margin is None else margin
        if margin <= 0:
            return None
        best = errors.topk(2, dim=1, largest=False).values  # (B, 2), ascending
        return ((best[:, 1] - best[:, 0]) / margin).clamp(max=1.0)

    def steps(self, batch: Batch) -> Tensor:
        """(B, T): the steps the trajectory terms cover, every one with ``supervise_padding``, else the mask's."""
        return torch.ones_like(batch["mask"]) if self.supervise_padding else batch["mask"]

    def plan_terms(self, mu: Tensor, log_var: Tensor, batch: Batch, steps: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The NLL, collision and pose terms of plans mu, log_var (B, T, 3) over ``steps`` (B, T)."""
        mu, log_var = mu.float(), log_var.float()
        nll = gaussian_nll(mu, log_var, batch["actions"], steps, beta=self.nll_beta)
        collision = collision_loss(mu, batch["start"], batch["scene"], steps, **self.collision)
        pose = pose_loss(mu, batch["start"], batch["expert_poses"], steps, **self.kinematic) if self.w_pose else mu.new_zeros(())
        return nll, collision, pose

    def spread(
        self, mixture: Mixture, winners: tuple[Tensor, Tensor, Tensor], batch: Batch, steps: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``(1 - e) * winners' terms + e * their mean over the K candidates``, e = ``mode_spread``.
        Each term is a mean over the batch, so the mean of candidate j's terms over j gives every
        candidate of every sample the weight ``e / K``."""
        k = mixture.logits.shape[1]
        every = [
            self.plan_terms(*select_mode(mixture, torch.full_like(mixture.logits[:, 0], j, dtype=torch.long)), batch, steps)
            for j in range(k)
        ]
        return tuple(
            (1.0 - self.mode_spread) * won + self.mode_spread * torch.stack([terms[i] for terms in every]).mean()
            for i, won in enumerate(winners)
        )  # type: ignore[return-value]

    def __call__(self, outputs: Mapping[str, Any], batch: Batch, logit_scale: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        steps = self.steps(batch)  # (B, T)
        mixture, mode = outputs.get("mixture"), None
        if mixture is None:
            mu, log_var = outputs["mu"].float(), outputs["log_var"].float()  # (B, T, 3)
        else:
            errors = self.candidate_errors(mixture, batch, steps)  # (B, K)
            winner = errors.argmin(dim=1)
            mu, log_var = (x.float() for x in select_mode(mixture, winner))  # (B, T, 3)
            mode = mode_loss(mixture.logits, winner, self.score_weights(errors))
        # the terms of ``plan_terms``, inline around the contrastive term: the order the losses
        # were always built in, so that one mode trains bit for bit as before
        nll = gaussian_nll(mu, log_var, batch["actions"], steps, beta=self.nll_beta)
        collision = collision_loss(mu, batch["start"], batch["scene"], steps, **self.collision)
        embeddings = {m: distributed.gather_with_grad(e.float()) for m, e in outputs["embeddings"].items()}
        contrastive = contrastive_loss(embeddings, self.pairs, logit_scale, distributed.gather(batch["group"]))
        pose = pose_loss(mu, batch["start"], batch["expert_poses"], steps, **self.kinematic) if self.w_pose else mu.new_zeros(())
        if mixture is not None and self.mode_spread > 0:
            nll, collision, pose = self.spread(mixture, (nll, collision, pose), batch, steps)
        stop = stop_loss(outputs["running_logit"], batch["mask"]) if self.stop_head else None
        weights = {"w_t": self.w_t, "w_coll": self.w_coll, "w_c": self.w_c, "w_pose": self.w_pose, "w_stop": self.w_stop}
        return total_loss(nll, collision, contrastive, pose, stop, mode, **weights, w_mode=self.w_mode)


def build_embedding_objective(params: Params) -> EmbeddingObjective:
    return EmbeddingObjective(pairs=dict(params.embedding.pairs))


def build_trajectory_objective(params: Params) -> TrajectoryObjective:
    world, cfg = params.world, params.trajectory
    collision = {
        "dt": world.dt,
        "v_max": world.v_max,
        "w_max": world.w_max,
        "robot_radius": world.robot_radius,
        "margin": cfg.collision_margin,
        "epsilon": cfg.collision_epsilon,
    }
    return TrajectoryObjective(
        w_t=params.w_t,
        w_coll=params.w_coll,
        w_c=params.w_c,
        w_pose=params.w_pose,
        w_stop=params.w_stop,
        nll_beta=cfg.nll_beta,
        supervise_padding=cfg.supervise_padding,
        stop_head=cfg.stop_head,
        pairs=dict(cfg.contrastive_pairs),
        collision=collision,
        modes=cfg.modes,
        w_mode=params.w_mode,
        mode_spread=cfg.mode_spread,
        mode_margin=cfg.mode_margin,
    )
