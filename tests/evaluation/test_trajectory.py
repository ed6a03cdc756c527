"""Open-loop scoring: expert rows are exact under both protocols, collisions, the success threshold
and a plan that does not stop are detected, and the no-label protocol never reads the mask."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from eval_fixtures import params, tiny_models, zs  # noqa: F401  (fixtures)
from zstl.schema import keys
from zstl.schema import names
from zstl.inference import policy
from zstl.evaluation import trajectory
from zstl.evaluation.guards import lidar_guard
from zstl.sim.execution import executed_commands
from zstl.config import Params
from zstl.data.reader import load
from zstl.sim.instructions import CATEGORIES


def _score_plans(data: dict, mu: np.ndarray, params: Params, **evaluate_overrides: float) -> dict[str, np.ndarray]:
    """Plans (N, T, 3) run for all their steps, scored with no ground-truth length."""
    cfg = dataclasses.replace(params.evaluate, **evaluate_overrides)
    mu = torch.as_tensor(mu, dtype=torch.float64)
    return trajectory.score(data, mu, torch.zeros_like(mu), mu.clamp(-1.0, 1.0), params.world, cfg)[0]


def _masked_plans(data: dict, mu: np.ndarray, params: Params) -> dict[str, np.ndarray]:
    mu = torch.as_tensor(mu, dtype=torch.float64)
    return trajectory.score_masked(data, mu, torch.zeros_like(mu), params.world, params.evaluate)


@pytest.mark.parametrize("split", ["test", keys.ZS_INSTRUCTIONS, keys.ZS_LAYOUTS])
def test_expert_gives_zero_error_and_full_rates(tiny_dataset: dict[str, Path], params: Params, split: str) -> None:
    """The expert replayed is exact with no label (its stop, overshoot and stopped included) and
    under the paper's masked protocol."""
    data = load(tiny_dataset["split"] / split if split == "test" else tiny_dataset["generated"] / split)
    plan = trajectory.plan_open_loop(policy.expert_policy(data), data, "history", 4)
    commands = executed_commands(plan)
    no_label = trajectory.score(data, plan.mu, plan.log_var, commands, params.world, params.evaluate)[0]
    masked = trajectory.score_masked(data, plan.mu, plan.log_var, params.world, params.evaluate)
    for per_sample in (no_label, masked):
        overall = trajectory.aggregate(per_sample, data[keys.CATEGORY])["overall"]
        assert overall["fpe_cm"] < 1e-3 and overall["mpe_cm"] < 1e-3 and overall["vel_mse"] == 0.0
        assert overall["heading_error_deg"] < 1e-3
        assert overall["pose_success_pct"] == 100.0 and overall["collision_free_pct"] == 100.0
        assert overall["within_1sigma_pct"] == 100.0
    assert np.all(no_label["stop_error_steps"] == 0) and np.all(no_label["stop_on_time"] == 1.0)
    assert np.all(no_label["overshoot_cm"] == 0) and np.all(no_label["overshoot_deg"] == 0)
    assert np.all(no_label["stopped"] == 1.0)


def test_a_plan_that_keeps_driving_fails_and_the_masked_protocol_hides_it(zs: dict, params: Params) -> None:
    """The forward expert's commands, its last command repeated after its end: the masked protocol
    calls it exact; executed as a robot executes it, it overshoots and fails."""
    i = CATEGORIES.index("forward")
    end = int(zs[keys.MASK][i].sum())
    plan = zs[keys.ACTIONS][[i]].astype(np.float64)
    plan[0, end:] = plan[0, end - 1]
    data = policy.subset(zs, [i])
    masked, no_label = _masked_plans(data, plan, params), _score_plans(data, plan, params)
    assert masked["pose_success"][0] == 1.0 and masked["fpe_cm"][0] < 1e-3
    assert no_label["pose_success"][0] == 0.0 and no_label["stopped"][0] == 0.0
    metres = (keys.HORIZON - end) * abs(plan[0, -1, 0]) * params.world.v_max * params.world.dt
    assert no_label["overshoot_cm"][0] == pytest.approx(100.0 * metres)
    assert no_label["fpe_cm"][0] == pytest.approx(100.0 * metres, rel=1e-6)
    assert no_label["stop_error_steps"][0] == keys.HORIZON - end and no_label["stop_on_time"][0] == 0.0


def test_a_robot_still_turning_when_its_steps_run_out_fails_pose_success(zs: dict, params: Params) -> None:
    """Turning at 0.4 for all 50 steps ends facing the other way (50 x 0.4 x 9 degrees = 180): the
    final pose is the expert's, but the robot never came to rest."""
    i = CATEGORIES.index("turn_around")
    spin = np.zeros((1, keys.HORIZON, 3))
    spin[..., 2] = 0.4 * np.sign(zs[keys.ACTIONS][i, 0, 2])
    result = _score_plans(policy.subset(zs, [i]), spin, params)
    assert result["fpe_cm"][0] < 1e-4 and result["heading_error_deg"][0] < 1e-4 and result["success"][0] == 1.0
    assert result["stopped"][0] == 0.0 and result["pose_success"][0] == 0.0


def test_standing_still_fails_every_moving_task(zs: dict, params: Params) -> None:
    """A do-nothing plan passes only the stop task: pose success is not fooled by standing still."""
    result = _score_plans(zs, np.zeros((len(CATEGORIES), keys.HORIZON, 3)), params)
    moving = [c != "stop" for c in CATEGORIES]
    assert np.all(result["pose_success"][moving] == 0.0)
    assert np.all(result["stop_error_steps"][moving] < 0)


def test_the_no_label_rows_never_read_the_mask(tiny_dataset: dict[str, Path], tiny_models: dict[str, Path], params: Params) -> None:
    """Corrupting the mask of the evaluated data changes the paper's masked rows only."""
    from zstl.models.checkpoint import load_model

    model, _ = load_model(tiny_models["trajectory"], "trajectory")
    data, train = load(tiny_dataset["split"] / "test"), load(tiny_dataset["split"] / "train")
    corrupt = {**data, keys.MASK: np.ones_like(data[keys.MASK])}
    guards = {"test": {names.MODEL_SAFETY: lidar_guard(params.world, params.lidar, params.safety, 1)}}
    models = {names.MODEL: (model, "history")}
    runs = [
        trajectory.evaluate_open_loop(models, {"test": d}, train, guards, params.world, params.evaluate)
        for d in (data, corrupt)
    ]
    (results, scored), (corrupt_results, corrupt_scored) = runs
    for row in scored["test"]:
        assert results[row]["test"] == corrupt_results[row]["test"], row
        assert torch.equal(scored["test"][row].commands, corrupt_scored["test"][row].commands)
    assert results[names.masked(names.EXPERT)]["test"] != corrupt_results[names.masked(names.EXPERT)]["test"]


def test_plans_from_precomputed_depth_features_are_the_same_bits(
    tiny_dataset: dict[str, Path], tiny_models: dict[str, Path]
) -> None:
    """The open loop plans from ``depth_feature_maps`` exactly what the model plans from the images."""
    from zstl.models.checkpoint import load_model

    model, _ = load_model(tiny_models["trajectory"], "trajectory")
    data = load(tiny_dataset["split"] / "test")
    features = trajectory.depth_feature_maps(model.depth, data, batch_size=3)
    assert features.shape == (len(data[keys.SAMPLE_ID]), 512, 7, 7)
    direct = trajectory.plan_open_loop(policy.model_policy(model), data, "history", 3)
    reused = trajectory.plan_open_loop(policy.model_policy(model), data, "history", 3, features)
    for a, b in zip(direct, reused):
        assert torch.equal(a, b)
    shifted = trajectory.plan_open_loop(policy.model_policy(model), data, "history", 3, features + 1.0)
    assert not torch.equal(shifted.mu, direct.mu)  # the plans read the features, not the images


def test_a_known_collision_is_detected(zs: dict, params: Params) -> None:
    """A cylinder placed on the middle of the forward expert's path: same plan, now a collision."""
    i = CATEGORIES.index("forward")
    middle = zs[keys.EXPERT_POSES][i][int(zs[keys.MASK][i].sum()) // 2]
    blocked = policy.subset(zs, [i])
    blocked[keys.CIRCLES] = [np.concatenate([zs[keys.CIRCLES][i], [[middle[0], middle[1], 0.1]]])]
    clear = _score_plans(policy.subset(zs, [i]), zs[keys.ACTIONS][[i]], params)
    hit = _score_plans(blocked, zs[keys.ACTIONS][[i]], params)
    assert clear["collision_free"][0] == 1.0 and hit["collision_free"][0] == 0.0
    assert hit["min_clearance_m"][0] < 0.0 and hit["success"][0] == 1.0  # on target, through the obstacle


def test_driving_into_the_wall_collides(zs: dict, params: Params) -> None:
    full_speed = np.tile([1.0, 0.0, 0.0], (len(CATEGORIES), keys.HORIZON, 1))  # 5 m straight ahead from every start pose
    assert _score_plans(zs, full_speed, params)["collision_free"].mean() < 0.5


@pytest.mark.parametrize(("short_cm", "threshold", "success"), [(9.0, 10.0, 1.0), (11.0, 10.0, 0.0), (9.0, 8.0, 0.0)])
def test_success_threshold_is_respected(
    zs: dict, params: Params, short_cm: float, threshold: float, success: float
) -> None:
    """Scaling the forward expert's speed stops it ``short_cm`` before its goal, straight ahead."""
    i = CATEGORIES.index("forward")
    distance = json.loads(zs[keys.TASK_PARAMS][i])["distance"]
    plan = zs[keys.ACTIONS][[i]].astype(np.float64) * (1.0 - short_cm / 100.0 / distance)
    result = _score_plans(policy.subset(zs, [i]), plan, params, success_threshold_cm=threshold)
    assert result["fpe_cm"][0] == pytest.approx(short_cm, abs=1e-3)
    assert result["success"][0] == success


