"""Executing a plan: the stop rule of the running logits, the executed steps, and the rollout of what is executed."""

from __future__ import annotations

import torch

from zstl.config import DataConfig
from zstl.execution import Plan, execute_plan, executed_commands, full_length, steps_mask, stop_from_running
from zstl.kinematics import execute


def test_the_plan_ends_at_the_first_step_under_one_half():
    logits = torch.tensor([[3.0, 2.0, -0.1, 4.0], [1.0, 1.0, 1.0, 1.0], [-2.0, 5.0, 5.0, 5.0]])
    assert stop_from_running(logits).tolist() == [2, 4, 0]  # a later "running" step does not resume it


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
    world = DataConfig()
    commands, poses = execute_plan(plan, start, world)
    torch.testing.assert_close(poses, execute(commands, start, world))
    assert torch.all(poses[1, 18:] == poses[1, 17]) and torch.all(poses[2] == start[2])  # it stands still after the stop
    assert full_length(mu).tolist() == [50, 50, 50]
