"""Executing a plan: the stop rule of the running logits, the executed steps, the rollout of what is executed, where executed commands stand still, and the spread of the positions they reach."""

from __future__ import annotations

import numpy as np
import torch

from zstl.config import WorldConfig
from zstl.sim.execution import (
    Plan,
    execute_plan,
    executed_commands,
    full_length,
    plan_rows,
    position_spread,
    steps_mask,
    stop_from_running,
    stop_steps,
    stopped,
)
from zstl.sim.kinematics import execute


def test_the_plan_ends_at_the_first_step_under_one_half():
    logits = torch.tensor([[3.0, 2.0, -0.1, 4.0], [1.0, 1.0, 1.0, 1.0], [-2.0, 5.0, 5.0, 5.0]])
    assert stop_from_running(logits).tolist() == [2, 4, 0]  # a later "running" step does not resume it


def test_a_threshold_moves_the_stop_to_the_first_step_under_it():
    p = torch.tensor([[0.9, 0.65, 0.45, 0.2, 0.9]])  # running probabilities
    logits = torch.log(p / (1 - p))
    assert [stop_from_running(logits, t).item() for t in (0.3, 0.5, 0.7, 0.95)] == [3, 2, 1, 0]
    assert stop_from_running(logits, 0.1).item() == 5  # never under it: the whole horizon


def test_executed_commands_are_clamped_and_zero_from_the_stop():
    mu = torch.full((2, 5, 3), 2.0, dtype=torch.float64)
    commands = executed_commands(Plan(mu, torch.zeros_like(mu), torch.tensor([3, 5])))
    assert torch.all(commands[0, :3] == 1.0) and torch.all(commands[0, 3:] == 0.0)
    assert torch.all(commands[1] == 1.0)
    assert steps_mask(torch.tensor([0, 2]), 3).tolist() == [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]]


def test_execute_plan_is_the_rollout_of_the_executed_commands():
    g = torch.Generator().manual_seed(0)
    mu = torch.randn(3, 50, 3, generator=g, dtype=torch.float64)
    plan = Plan(mu, torch.zeros_like(mu), torch.tensor([50, 17, 0]))
    start = torch.randn(3, 3, generator=g, dtype=torch.float64)
    world = WorldConfig()
    commands, poses = execute_plan(plan, start, world)
    torch.testing.assert_close(poses, execute(commands, start, world))
    assert torch.all(poses[1, 18:] == poses[1, 17]) and torch.all(poses[2] == start[2])  # it stands still after the stop
    assert full_length(mu).tolist() == [50, 50, 50]


def test_stop_step_is_one_past_the_last_moving_step() -> None:
    commands = torch.zeros(3, 6, 3)
    commands[0, :4, 0] = 1.0
    commands[1, 2, 2] = -0.5  # one turning step, then still
    commands[1, 4, 0] = 0.01  # below the speed: standing still
    assert stop_steps(commands, 0.05).tolist() == [4, 3, 0]
    assert stopped(commands, 0.05, 2).tolist() == [True, True, True]
    assert stopped(commands, 0.05, 3).tolist() == [False, True, True]
    still_expert, moving_expert = torch.zeros(1, 6, 3), torch.ones(1, 6, 3)
    assert not stopped(commands[:1], 0.05, 3, still_expert)[0]  # the expert stopped, the plan did not
    assert stopped(commands[:1], 0.05, 3, moving_expert)[0]  # the task runs to the end: not asked to stop


def test_position_spread_is_zero_without_noise_and_grows_with_it() -> None:
    g = torch.Generator().manual_seed(0)
    mu = torch.rand(2, 50, 3, generator=g, dtype=torch.float64) * 2 - 1
    start, mask = torch.zeros(2, 3, dtype=torch.float64), torch.ones(2, 50, dtype=torch.float64)
    tight = position_spread(mu, torch.full_like(mu, -30.0), start, mask, WorldConfig())
    wide = position_spread(mu, torch.full_like(mu, -2.0), start, mask, WorldConfig())
    assert tight.abs().max() < 1e-8
    assert torch.all(wide[:, -1, 0, 0] > 1e-4) and torch.allclose(wide[:, 0], torch.zeros(2, 2, 2, dtype=torch.float64))


def test_plan_rows_takes_the_rows_of_every_part():
    mu = torch.arange(4 * 2 * 3, dtype=torch.float64).reshape(4, 2, 3)
    plan = Plan(mu, -mu, torch.tensor([0, 1, 2, 2]))
    picked = plan_rows(plan, np.array([3, 1]))
    assert torch.equal(picked.mu, mu[[3, 1]]) and torch.equal(picked.log_var, -mu[[3, 1]])
    assert picked.stop.tolist() == [2, 1]
