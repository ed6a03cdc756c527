"""Open-loop scoring: expert rows are exact, collisions and the success threshold are detected."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from eval_fixtures import params, zs  # noqa: F401  (fixtures)
from zstl import keys, policy
from zstl.evaluation import trajectory
from zstl.config import Params
from zstl.data import load
from zstl.sim.instructions import CATEGORIES


def _score_plans(data: dict, mu: np.ndarray, params: Params, **evaluate_overrides: float) -> dict[str, np.ndarray]:
    cfg = dataclasses.replace(params.evaluate, **evaluate_overrides)
    return trajectory.score(
        data, torch.as_tensor(mu, dtype=torch.float64), torch.zeros(mu.shape, dtype=torch.float64), params.data, cfg
    )[0]


@pytest.mark.parametrize("split", ["test", keys.ZS_INSTRUCTIONS, keys.ZS_LAYOUTS])
def test_expert_gives_zero_error_and_full_rates(tiny_dataset: dict[str, Path], params: Params, split: str) -> None:
    data = load(tiny_dataset["split"] / split if split == "test" else tiny_dataset["generated"] / split)
    mu, log_var = trajectory.plan_open_loop(policy.expert_policy(data), data, "history", 4)
    result = trajectory.aggregate(
        trajectory.score(data, mu, log_var, params.data, params.evaluate)[0], data[keys.CATEGORY]
    )
    overall = result["overall"]
    assert overall["fpe_cm"] < 1e-3 and overall["mpe_cm"] < 1e-3 and overall["vel_mse"] == 0.0
    assert overall["success_pct"] == 100.0 and overall["collision_free_pct"] == 100.0
    assert overall["within_1sigma_pct"] == 100.0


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
    full_speed = np.tile([1.0, 0.0, 0.0], (len(CATEGORIES), keys.HORIZON, 1))
    data = dict(zs, **{keys.MASK: np.ones_like(zs[keys.MASK])})  # 5 m straight ahead from every start pose
    assert _score_plans(data, full_speed, params)["collision_free"].mean() < 0.5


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


def test_position_spread_is_zero_without_noise_and_grows_with_it(zs: dict, params: Params) -> None:
    mu = torch.tensor(zs[keys.ACTIONS][:2], dtype=torch.float64)
    start, mask = (
        torch.tensor(zs[keys.START][:2], dtype=torch.float64),
        torch.tensor(zs[keys.MASK][:2], dtype=torch.float64),
    )
    tight = trajectory.position_spread(mu, torch.full_like(mu, -30.0), start, mask, params.data)
    wide = trajectory.position_spread(mu, torch.full_like(mu, -2.0), start, mask, params.data)
    assert tight.abs().max() < 1e-8
    assert torch.all(wide[:, -1, 0, 0] > 1e-4) and torch.allclose(wide[:, 0], torch.zeros(2, 2, 2, dtype=torch.float64))
