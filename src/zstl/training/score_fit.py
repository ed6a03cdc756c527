"""The mixture head's scores, refit on the trained planner's frozen step states (``trajectory.score_fit_steps``).

Trained jointly with the planner, the scores stay near chance: the candidates they choose
between, and the step states they read, move under them every step. Once the planner is
trained both are fixed, so the scores become a plain classification problem, solved
apart from the representation (decoupled classifier retraining):

1. One pass over the training split's start views (``trajectory.score_fit_views: start``), or
   its start and mid-task views (``all``: the states a replanning robot plans from), in eval
   mode (no dropout, no text noise: as the planner plans) records each sample's score input, the mean step state
   (N, d), and each candidate's pose error as the training objective measures it (N, K).
2. The score layer is refit from zero, full batch, by Adam on the cross-entropy against the
   winner (the candidate with the smallest error), each sample weighted by
   ``min(1, gap / score_fit_margin)``, the gap being the runner-up's error minus the
   winner's (``TrajectoryObjective.score_weights``): where the candidates plan alike, which
   one wins is noise.

Only the score layer changes; every candidate plan is the planner's own. The fit starts from
zero and reads only states that the score does not feed, so refitting twice gives the
same weights.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zstl.models.trajectory import MixtureHead
from zstl.training.batches import SplitData
from zstl.training.objectives import TrajectoryObjective


@dataclass(frozen=True)
class ScoreFit:
    """What a refit measured on the training rows it read."""

    samples: int
    loss: float  # the weighted cross-entropy at the last step
    before: float  # share of samples whose highest trained score is the winner
    after: float  # the same after the refit
    weighted_after: float  # the same, weighted by each sample's weight

    def metrics(self) -> dict[str, float]:
        return {f"score_fit/{k}": float(v) for k, v in self.__dict__.items()}


def mixture_head(model: nn.Module) -> MixtureHead:
    """The model's ``MixtureHead``; ValueError when it has none (``trajectory.modes``: 1)."""
    head = next((m for m in model.modules() if isinstance(m, MixtureHead)), None)
    if head is None:
        raise ValueError("the model has no mixture head (trajectory.modes: 1)")
    return head


@torch.no_grad()
def score_inputs(
    model: nn.Module, objective: TrajectoryObjective, data: SplitData, rows: int, batch_size: int
) -> tuple[Tensor, Tensor, Tensor]:
    """The score layer's inputs (N, d), its trained logits (N, K) and the candidates' pose
    errors (N, K) over ``data``'s first N = ``rows`` rows, in order, the model in eval mode."""
    head = mixture_head(model)
    inputs: list[Tensor] = []
    hook = head.score.register_forward_hook(lambda _m, args, _out: inputs.append(args[0].float()))
    logits, errors = [], []
    was_training = model.training
    model.eval()
    try:
        for a in range(0, rows, batch_size):
            batch = data.batch(torch.arange(a, min(a + batch_size, rows), device=data.lidar.device))
            mixture = model(batch)["mixture"]
            logits.append(mixture.logits.float())
            errors.append(objective.candidate_errors(mixture, batch, objective.steps(batch)))
    finally:
        hook.remove()
        model.train(was_training)
    return torch.cat(inputs), torch.cat(logits), torch.cat(errors)


def fit_linear(x: Tensor, target: Tensor, weights: Tensor, classes: int, steps: int, lr: float) -> tuple[nn.Linear, float]:
    """A linear classifier x (N, d) -> (N, ``classes``) from zero, full-batch Adam on the
    cross-entropy against ``target`` (N,) weighted by ``weights`` (N,) (their sum, at least 1,
    divides); returns it and the last step's loss."""
    linear = nn.Linear(x.shape[1], classes).to(x.device)
    nn.init.zeros_(linear.weight)
    nn.init.zeros_(linear.bias)
    optimizer = torch.optim.Adam(linear.parameters(), lr=lr)
    loss = torch.zeros(())
    for _ in range(steps):
        loss = (F.cross_entropy(linear(x), target, reduction="none") * weights).sum() / weights.sum().clamp_min(1.0)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return linear, float(loss.detach())


def refit_scores(
    model: nn.Module, objective: TrajectoryObjective, data: SplitData, *,
    rows: int | None = None, steps: int, lr: float, margin: float, batch_size: int = 64,
) -> ScoreFit:
    """Refit ``model``'s score layer in place on ``data``'s first ``rows`` rows (all by default;
    the start views, where mid-task views follow them), as the module docstring says."""
    head = mixture_head(model)
    x, logits, errors = score_inputs(model, objective, data, len(data) if rows is None else rows, batch_size)
    winner = errors.argmin(dim=1)  # (N,)
    weights = objective.score_weights(errors, margin)
    weights = torch.ones_like(winner, dtype=torch.float32) if weights is None else weights
    with torch.enable_grad():
        linear, loss = fit_linear(x, winner, weights, head.modes, steps, lr)
    with torch.no_grad():
        head.score.weight.copy_(linear.weight)
        head.score.bias.copy_(linear.bias)
        hit = (linear(x).argmax(dim=1) == winner).float()
    return ScoreFit(
        samples=len(winner),
        loss=loss,
        before=float((logits.argmax(dim=1) == winner).float().mean()),
        after=float(hit.mean()),
        weighted_after=float((hit * weights).sum() / weights.sum().clamp_min(1e-12)),
    )
