"""Closed loop executes what it plans, from fresh observations."""

from __future__ import annotations


import numpy as np
import torch

from eval_fixtures import params, zs  # noqa: F401  (fixtures)
from zstl import keys, policy
from zstl.evaluation import closed_loop, trajectory
from zstl.config import Params
from zstl.sim.instructions import CATEGORIES


def test_expert_in_closed_loop_reproduces_its_path(zs: dict, params: Params) -> None:
    """Replaying the expert through observe/plan/execute rounds checks the executor."""
    executed = closed_loop.closed_loop(
        policy.expert_policy(zs), zs, params.data, params.lidar, replan_every=7, batch_size=4
    )
    mu, log_var = executed.mu, executed.log_var
    overall = trajectory.aggregate(
        trajectory.score(zs, mu, log_var, params.data, params.evaluate)[0], zs[keys.CATEGORY]
    )["overall"]
    assert overall["fpe_cm"] < 1e-3 and overall["success_pct"] == 100.0 and overall["collision_free_pct"] == 100.0


def test_closed_loop_replans_from_fresh_observations(zs: dict, params: Params) -> None:
    """A policy that always drives forward: the executor asks every k steps, and what it executes is the plan."""
    calls = []

    def forward(obs: policy.Observation) -> policy.Plan:
        calls.append((obs.steps.copy(), obs.depth.copy(), obs.lidar.copy()))
        mu = torch.zeros(len(obs.rows), keys.HORIZON, 3, dtype=torch.float64)
        mu[..., 0] = 0.3
        return mu, torch.zeros_like(mu)

    i = CATEGORIES.index("follow_corridor")
    data = policy.subset(zs, [i])
    mu = closed_loop.closed_loop(forward, data, params.data, params.lidar, replan_every=10, batch_size=4).mu
    steps = int(zs[keys.MASK][i].sum())
    assert [int(c[0][0]) for c in calls] == list(range(0, steps, 10))
    assert torch.all(mu[0, :steps, 0] == 0.3)
    assert np.array_equal(calls[0][2][0], zs[keys.LIDAR_HISTORY][i])  # first observation: the stored one
    assert not np.array_equal(calls[1][1], calls[0][1])  # later depth images are rendered at the new pose
    assert np.array_equal(calls[1][2][0][:-10], zs[keys.LIDAR_HISTORY][i][10:])  # the history window moves on
