"""Closed loop executes what it plans, from fresh observations, until the planner stops."""

from __future__ import annotations


import numpy as np
import torch

from eval_fixtures import params, zs  # noqa: F401  (fixtures)
from zstl.schema import keys
from zstl.inference import policy
from zstl.evaluation import closed_loop, trajectory
from zstl.config import Params
from zstl.sim.execution import Plan
from zstl.sim.instructions import CATEGORIES


def test_expert_in_closed_loop_reproduces_its_path(zs: dict, params: Params) -> None:
    """Replaying the expert through observe/plan/execute rounds checks the executor."""
    executed = _run(policy.expert_policy(zs), zs, params, replan_every=7)
    per_sample = trajectory.score(zs, executed.mu, executed.log_var, executed.commands, params.world, params.evaluate)[0]
    overall = trajectory.aggregate(per_sample, zs[keys.CATEGORY])["overall"]
    assert overall["fpe_cm"] < 1e-3 and overall["pose_success_pct"] == 100.0 and overall["collision_free_pct"] == 100.0
    assert np.all(per_sample["stop_error_steps"] == 0) and np.all(per_sample["overshoot_cm"] == 0)
    assert np.all(executed.steps < params.evaluate.max_steps)  # every robot halted on its own


def _run(
    plan: policy.Policy, data: dict, params: Params, replan_every: int, guard=None, horizon_rule: str = "receding"
) -> closed_loop.Executed:
    cfg = params.evaluate
    return closed_loop.closed_loop(
        plan, data, params.world, params.lidar, replan_every, 4, guard,
        max_steps=cfg.max_steps, stop_speed=cfg.stop_speed, horizon_rule=horizon_rule,
    )  # fmt: skip


def _restarting(first: int, later: int) -> policy.Policy:
    """A policy driving forward at 0.5 whose plans stop ``first`` steps after step 0 and ``later``
    steps after any later observation (a planner that restarts its task at every replan)."""

    def plan(obs: policy.Observation) -> Plan:
        mu = torch.zeros(len(obs.rows), keys.HORIZON, 3, dtype=torch.float64)
        mu[..., 0] = 0.5
        stop = torch.as_tensor(np.where(obs.steps == 0, first, later), dtype=torch.long)
        return Plan(mu, torch.zeros_like(mu), stop)

    return plan


def _constant(speed: float, stop: int | None = None) -> tuple[policy.Policy, list]:
    """A policy driving forward at ``speed`` whose task ends ``stop`` steps after the start (its plans run
    all their steps when None), and its calls."""
    calls = []

    def plan(obs: policy.Observation) -> Plan:
        calls.append((obs.steps.copy(), obs.depth.copy(), obs.lidar.copy()))
        mu = torch.zeros(len(obs.rows), keys.HORIZON, 3, dtype=torch.float64)
        mu[..., 0] = speed
        left = np.full(len(obs.rows), keys.HORIZON) if stop is None else np.maximum(stop - obs.steps, 0)
        ends = torch.as_tensor(left, dtype=torch.long)
        return Plan(mu, torch.zeros_like(mu), ends)

    return plan, calls


def test_closed_loop_replans_from_fresh_observations(zs: dict, params: Params) -> None:
    """A policy that never stops driving forward: the executor asks every k steps until the step
    budget runs out, and what it executes is the plan."""
    forward, calls = _constant(0.3)
    i = CATEGORIES.index("follow_corridor")
    data = policy.subset(zs, [i])
    executed = _run(forward, data, params, replan_every=10)
    budget = params.evaluate.max_steps
    assert [int(c[0][0]) for c in calls] == list(range(0, budget, 10))
    assert torch.all(executed.commands[0, :, 0] == 0.3) and executed.steps[0] == budget
    assert np.array_equal(calls[0][2][0], zs[keys.LIDAR_HISTORY][i])  # first observation: the stored one
    assert not np.array_equal(calls[1][1], calls[0][1])  # later depth images are rendered at the new pose
    assert np.array_equal(calls[1][2][0][:-10], zs[keys.LIDAR_HISTORY][i][10:])  # the history window moves on


def test_closed_loop_halts_when_the_plan_ends_and_never_reads_the_mask(zs: dict, params: Params) -> None:
    """Plans that end after 13 steps: the robot replans at 0 and 10, halts within the second chunk,
    and a corrupted mask changes nothing."""
    i = CATEGORIES.index("forward")
    data = policy.subset(zs, [i])
    corrupt = {**data, keys.MASK: np.zeros_like(data[keys.MASK])}
    runs = []
    for d in (data, corrupt):
        plan, calls = _constant(0.5, stop=13)
        runs.append((_run(plan, d, params, replan_every=10), calls))
    (executed, calls), (again, _) = runs
    assert [int(c[0][0]) for c in calls] == [0, 10]
    assert executed.steps[0] == 20 and int(torch.count_nonzero(executed.commands[0, :, 0])) == 13
    assert torch.equal(executed.commands, again.commands) and np.array_equal(executed.steps, again.steps)


def test_the_shrinking_horizon_ends_a_restarted_task_where_the_first_plan_ends(zs: dict, params: Params) -> None:
    """Plans that restart 13 steps at every replan: the receding horizon drives until the budget runs
    out; the shrinking one executes the first plan's 13 steps and halts."""
    data = policy.subset(zs, [CATEGORIES.index("forward")])
    receding = _run(_restarting(13, 13), data, params, replan_every=10)
    shrinking = _run(_restarting(13, 13), data, params, replan_every=10, horizon_rule="shrinking")
    assert receding.steps[0] == params.evaluate.max_steps
    assert shrinking.steps[0] == 20 and int(torch.count_nonzero(shrinking.commands[0, :, 0])) == 13


def test_the_shrinking_horizon_lets_a_later_plan_end_the_task_sooner_never_later(zs: dict, params: Params) -> None:
    """A first plan of 30 steps, and replans that stop 4 steps on (sooner) or 45 on (later)."""
    data = policy.subset(zs, [CATEGORIES.index("forward")])
    sooner = _run(_restarting(30, 4), data, params, replan_every=10, horizon_rule="shrinking")
    later = _run(_restarting(30, 45), data, params, replan_every=10, horizon_rule="shrinking")
    assert int(torch.count_nonzero(sooner.commands[0, :, 0])) == 14 and sooner.steps[0] == 20
    assert int(torch.count_nonzero(later.commands[0, :, 0])) == 30 and later.steps[0] == 30


def test_the_expert_is_exact_under_the_shrinking_horizon(zs: dict, params: Params) -> None:
    executed = _run(policy.expert_policy(zs), zs, params, replan_every=7, horizon_rule="shrinking")
    per_sample = trajectory.score(zs, executed.mu, executed.log_var, executed.commands, params.world, params.evaluate)[0]
    overall = trajectory.aggregate(per_sample, zs[keys.CATEGORY])["overall"]
    assert overall["fpe_cm"] < 1e-3 and overall["pose_success_pct"] == 100.0
    assert np.all(per_sample["stop_error_steps"] == 0)


def test_a_plan_standing_still_ends_the_episode_at_once(zs: dict, params: Params) -> None:
    still, calls = _constant(0.0)
    executed = _run(still, policy.subset(zs, [0]), params, replan_every=10)
    assert len(calls) == 1 and executed.steps[0] == 10 and torch.all(executed.commands == 0)


def test_at_step_0_a_robot_senses_the_stored_sensors(zs: dict, params: Params) -> None:
    """What lets the open-loop plan stand for the first closed-loop plan: the scan buffer's history is the
    stored one, bit for bit, and the fresh depth image at the start pose the stored one to float32 rounding."""
    plan, calls = _constant(0.0)
    _run(plan, zs, params, replan_every=10)
    steps, depth, lidar = calls[0]
    assert np.all(steps == 0)
    assert np.array_equal(lidar, zs[keys.LIDAR_HISTORY][:4])
    np.testing.assert_allclose(depth, zs[keys.DEPTH][:4], rtol=0, atol=1e-6)


def test_a_first_plan_given_is_executed_without_observing_or_planning(zs: dict, params: Params) -> None:
    """Handing in the plans the policy makes at step 0 changes nothing it executes, and step 0 is not asked."""
    plan, calls = _constant(0.5, stop=13)
    without = _run(plan, zs, params, replan_every=10)
    n = policy.num_samples(zs)
    first = plan(policy.stored_observation(zs, np.arange(n), "history"))
    calls.clear()
    cfg = params.evaluate
    given = closed_loop.closed_loop(
        plan, zs, params.world, params.lidar, 10, 4,
        max_steps=cfg.max_steps, stop_speed=cfg.stop_speed, horizon_rule="receding", first_plan=first,
    )  # fmt: skip
    assert all(np.all(c[0] > 0) for c in calls)  # only the replans after step 0 observed and planned
    assert torch.equal(given.commands, without.commands) and np.array_equal(given.steps, without.steps)
    assert torch.equal(given.mu, without.mu) and given.replans == without.replans



def test_shared_plans_plan_each_observation_once(zs: dict, params: Params) -> None:
    """Two closed-loop runs through one ``SharedPlans`` execute what the bare policy executes, and the
    second asks the policy nothing: every robot is where it was and senses what it sensed."""
    plan, calls = _constant(0.5, stop=13)
    bare = _run(plan, zs, params, replan_every=10)
    asked = len(calls)
    calls.clear()
    shared = closed_loop.SharedPlans(plan)
    first, second = (_run(shared, zs, params, replan_every=10) for _ in range(2))
    assert len(calls) == asked and shared.planned == sum(len(c[0]) for c in calls)
    for run in (first, second):
        assert torch.equal(run.commands, bare.commands) and torch.equal(run.mu, bare.mu)
        assert np.array_equal(run.steps, bare.steps) and run.replans == bare.replans


def test_shared_plans_replan_an_observation_that_differs_in_one_value(zs: dict, params: Params) -> None:
    """A changed depth pixel, LiDAR ray, step or instruction is a new observation; the rest are served
    from what was planned, in their order."""
    plan, calls = _constant(0.5, stop=13)
    shared = closed_loop.SharedPlans(plan)
    obs = policy.stored_observation(zs, np.arange(3), "history")
    shared(obs)
    depth, lidar = obs.depth.copy(), obs.lidar.copy()
    depth[0, 5, 5] += 1e-3
    lidar[1, 0, 0] += 1e-3
    changed = policy.Observation(obs.rows, obs.steps + np.array([0, 0, 1]), list(obs.instruction), depth, lidar)
    out = shared(changed)
    assert shared.planned == 6 and len(calls[-1][0]) == 3  # all three new, planned together
    instruction = policy.Observation(obs.rows[::-1], obs.steps[::-1], ["stop", *obs.instruction[1::-1]], obs.depth[::-1], obs.lidar[::-1])
    again = shared(instruction)
    assert shared.planned == 7 and len(calls[-1][0]) == 1  # only the renamed instruction is new
    assert torch.equal(out.stop, torch.tensor([13, 13, 12]))  # the third was planned one step later
    assert torch.equal(again.mu, out.mu) and torch.equal(again.stop, torch.tensor([13, 13, 13]))
