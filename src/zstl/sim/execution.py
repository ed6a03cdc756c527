"""Executing a plan: THE rule for which of a plan's steps a robot runs, and where it stops.

A plan is a Gaussian per step, ``N(mu, sigma^2)`` of shape (B, T, 3), and a *stop step*
(B,): the number of leading steps the planner means to execute. A model with a stop
head ends its plan at the first step whose "still running" probability falls under
0.5; a plan without one runs all T steps, and stops only as far as its own commands
stand still. No ground-truth length enters here: the evaluator, the closed loop, the
safety filter, ``zstl predict`` and serving all execute plans through these functions.

Executing means: the commands clamped to [-1, 1] (what the robot can do), zero from
the stop step on, rolled out with ``kinematics.execute``. ``stop_steps`` and ``stopped``
say where executed commands stand still; ``position_spread`` is the covariance of the
positions that commands sampled from the plan's Gaussian reach.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import torch
from torch import Tensor

from zstl.config import WorldConfig
from zstl.sim.kinematics import execute

VELOCITY_CHANNELS = [0, 2]  # v and omega of [v, 0, omega]
RUNNING_THRESHOLD = 0.5  # the plan ends at the first step whose running probability is below this


class Plan(NamedTuple):
    """A planner's output for B samples."""

    mu: Tensor  # (B, T, 3) normalised commands
    log_var: Tensor  # (B, T, 3)
    stop: Tensor  # (B,) long in [0, T]: steps to execute


def plan_rows(plan: Plan, rows: Any) -> Plan:
    """The plans of ``rows`` (indices into the batch B) of ``plan``."""
    index = torch.as_tensor(rows)
    return Plan(plan.mu[index], plan.log_var[index], plan.stop[index])


def full_length(mu: Tensor) -> Tensor:
    """The stop step of plans (B, T, 3) that run every step: (B,) long, all T."""
    return torch.full(mu.shape[:1], mu.shape[1], dtype=torch.long)


def stop_from_running(running_logit: Tensor, threshold: float = 0.5) -> Tensor:
    """The first step (B,) whose running probability sigmoid(logit) is under ``threshold``, T when none.

    Args:
        running_logit: (B, T) logits of "the task is still running at step t".
        threshold: a probability in (0, 1); 0.5 is the rule every plan is executed with.
    """
    below = running_logit < math.log(threshold / (1.0 - threshold))  # sigmoid(x) < threshold
    horizon = running_logit.shape[1]
    first = below.to(torch.int8).argmax(dim=1)
    return torch.where(below.any(dim=1), first, torch.full_like(first, horizon)).long()


def steps_mask(stop: Tensor, horizon: int, dtype: torch.dtype = torch.float64) -> Tensor:
    """(B, T) 0/1 mask of the steps before each stop step (B,)."""
    return (torch.arange(horizon)[None, :] < stop[:, None]).to(dtype)


def executed_commands(plan: Plan) -> Tensor:
    """What the robot executes of ``plan``: mu clamped to [-1, 1] and zero from the stop step (B, T, 3)."""
    mask = steps_mask(plan.stop, plan.mu.shape[1], plan.mu.dtype)
    return plan.mu.clamp(-1.0, 1.0) * mask[..., None]


def execute_plan(plan: Plan, start: Tensor, world: WorldConfig) -> tuple[Tensor, Tensor]:
    """The executed commands (B, T, 3) of ``plan`` and the poses (B, T + 1, 3) they reach from ``start`` (B, 3)."""
    commands = executed_commands(plan)
    return commands, execute(commands, start, world)


def moving(commands: Tensor, speed: float) -> Tensor:
    """(N, T) bool: the steps of commands (N, T, 3) whose |v| or |omega| reaches ``speed``."""
    return commands[..., VELOCITY_CHANNELS].abs().amax(dim=-1) >= speed


def stop_steps(commands: Tensor, speed: float) -> Tensor:
    """The stop step (N,) long of commands (N, T, 3): one past their last moving step, 0 when none moves."""
    move = moving(commands, speed)
    horizon = move.shape[1]
    last_from_end = move.flip(1).to(torch.int8).argmax(dim=1)  # steps after the last moving one
    return torch.where(move.any(dim=1), horizon - last_from_end, torch.zeros_like(last_from_end)).long()


def stopped(commands: Tensor, speed: float, steps: int, expert: Tensor | None = None) -> Tensor:
    """(N,) bool: the last ``steps`` of commands (N, T, 3) all stand still; with the ``expert``'s
    commands (N, T, 3), only where the expert's do (a task that runs to the end is not asked to stop)."""
    still = ~moving(commands[:, -steps:], speed).any(dim=1)
    if expert is None:
        return still
    return still | moving(expert[:, -steps:], speed).any(dim=1)


def position_spread(
    mu: Tensor, log_var: Tensor, start: Tensor, mask: Tensor, world: WorldConfig, samples: int = 64, seed: int = 0
) -> Tensor:
    """Covariance (N, T + 1, 2, 2) of the positions reached by commands sampled from N(mu, sigma^2).

    Monte Carlo through the shared execution; the 1-sigma ellipses drawn in the galleries.
    """
    generator = torch.Generator().manual_seed(seed)
    noise = torch.randn((samples, *mu.shape), generator=generator, dtype=mu.dtype)
    poses = execute(mu + torch.exp(0.5 * log_var) * noise, start.expand(samples, *start.shape), world, mask=mask)
    xy = poses[..., :2] - poses[..., :2].mean(dim=0)  # (S, N, T + 1, 2)
    return torch.einsum("snti,sntj->ntij", xy, xy) / max(samples - 1, 1)
