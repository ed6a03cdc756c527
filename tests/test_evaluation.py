"""The evaluator: expert rows are exact, collisions and the success threshold are detected,
closed loop executes what it plans, and the evaluate stage writes its metrics."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from eval_fixtures import evaluated, tiny_models  # noqa: F401  (fixtures)
from zstl import evaluation, keys
from zstl.config import Params, load_params
from zstl.data import load, scene_at
from zstl.errors import UserError
from zstl.sim.instructions import CATEGORIES, TEMPLATES
from zstl.stages import evaluate as evaluate_stage


@pytest.fixture(scope="module")
def params(tiny_dataset: dict[str, Path]) -> Params:
    return load_params(tiny_dataset["params"])


@pytest.fixture(scope="module")
def zs(tiny_dataset: dict[str, Path]) -> dict:
    """The zs_instructions set: one sample of each category, in ``CATEGORIES`` order."""
    data = load(tiny_dataset["generated"] / keys.ZS_INSTRUCTIONS)
    assert list(data[keys.CATEGORY]) == list(CATEGORIES)
    return data


def _score_plans(data: dict, mu: np.ndarray, params: Params, **evaluate_overrides: float) -> dict[str, np.ndarray]:
    cfg = dataclasses.replace(params.evaluate, **evaluate_overrides)
    return evaluation.score(
        data, torch.as_tensor(mu, dtype=torch.float64), torch.zeros(mu.shape, dtype=torch.float64), params.data, cfg
    )[0]


@pytest.mark.parametrize("split", ["test", keys.ZS_INSTRUCTIONS, keys.ZS_LAYOUTS])
def test_expert_gives_zero_error_and_full_rates(tiny_dataset: dict[str, Path], params: Params, split: str) -> None:
    data = load(tiny_dataset["split"] / split if split == "test" else tiny_dataset["generated"] / split)
    mu, log_var = evaluation.plan_open_loop(evaluation.expert_policy(data), data, "history", 4)
    result = evaluation.aggregate(
        evaluation.score(data, mu, log_var, params.data, params.evaluate)[0], data[keys.CATEGORY]
    )
    overall = result["overall"]
    assert overall["fpe_cm"] < 1e-3 and overall["mpe_cm"] < 1e-3 and overall["vel_mse"] == 0.0
    assert overall["success_pct"] == 100.0 and overall["collision_free_pct"] == 100.0
    assert overall["within_1sigma_pct"] == 100.0


def test_expert_in_closed_loop_reproduces_its_path(zs: dict, params: Params) -> None:
    """Replaying the expert through observe/plan/execute rounds checks the executor."""
    mu, log_var = evaluation.closed_loop(
        evaluation.expert_policy(zs), zs, params.data, params.lidar, replan_every=7, batch_size=4
    )
    overall = evaluation.aggregate(
        evaluation.score(zs, mu, log_var, params.data, params.evaluate)[0], zs[keys.CATEGORY]
    )["overall"]
    assert overall["fpe_cm"] < 1e-3 and overall["success_pct"] == 100.0 and overall["collision_free_pct"] == 100.0


def test_a_known_collision_is_detected(zs: dict, params: Params) -> None:
    """A cylinder placed on the middle of the forward expert's path: same plan, now a collision."""
    i = CATEGORIES.index("forward")
    middle = zs[keys.EXPERT_POSES][i][int(zs[keys.MASK][i].sum()) // 2]
    blocked = evaluation.subset(zs, [i])
    blocked[keys.CIRCLES] = [np.concatenate([zs[keys.CIRCLES][i], [[middle[0], middle[1], 0.1]]])]
    clear = _score_plans(evaluation.subset(zs, [i]), zs[keys.ACTIONS][[i]], params)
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
    result = _score_plans(evaluation.subset(zs, [i]), plan, params, success_threshold_cm=threshold)
    assert result["fpe_cm"][0] == pytest.approx(short_cm, abs=1e-3)
    assert result["success"][0] == success


def test_blind_baseline_is_the_training_mean_of_the_category_and_parameters(zs: dict) -> None:
    train = {
        keys.CATEGORY: np.array(["stop", "turn_left", "turn_left", "turn_left"]),
        keys.TASK_PARAMS: np.array(["{}", '{"angle": 90}', '{"angle": 90}', '{"angle": 45}']),
        keys.ACTIONS: np.stack(
            [np.zeros((50, 3)), np.full((50, 3), 0.2), np.full((50, 3), 0.4), np.full((50, 3), 1.0)]
        ),
    }
    data = {
        keys.SAMPLE_ID: np.array(["a", "b", "c"]),
        keys.CATEGORY: np.array(["turn_left", "turn_left", "go_around"]),
        keys.TASK_PARAMS: np.array(['{"angle": 90}', '{"angle": 135}', "{}"]),
    }
    mu, log_var = evaluation.blind_plans(train, data)
    assert np.allclose(mu[0], 0.3) and np.allclose(np.exp(log_var[0]), 0.01)  # mean and variance of its group
    assert np.allclose(mu[1], (0.2 + 0.4 + 1.0) / 3)  # unseen parameters: the category's mean
    assert np.allclose(mu[2], 0.0) and np.allclose(log_var[2], 0.0)  # unseen category: stand still


def test_sense_renders_the_stored_observation(zs: dict, params: Params) -> None:
    i = CATEGORIES.index("follow_corridor")
    depth, scans = evaluation.sense(
        scene_at(zs, i, params.data.arena_size),
        zs[keys.APPROACH_POSES][i].astype(np.float64),
        params.data.camera,
        params.lidar,
    )
    assert np.abs(depth - zs[keys.DEPTH][i]).max() < 1e-5
    assert np.abs(scans - zs[keys.LIDAR_HISTORY][i]).max() < 1e-4


def test_closed_loop_replans_from_fresh_observations(zs: dict, params: Params) -> None:
    """A policy that always drives forward: the executor asks every k steps, and what it executes is the plan."""
    calls = []

    def forward(obs: evaluation.Observation) -> evaluation.Plan:
        calls.append((obs.steps.copy(), obs.depth.copy(), obs.lidar.copy()))
        mu = torch.zeros(len(obs.rows), keys.HORIZON, 3, dtype=torch.float64)
        mu[..., 0] = 0.3
        return mu, torch.zeros_like(mu)

    i = CATEGORIES.index("follow_corridor")
    data = evaluation.subset(zs, [i])
    mu, _ = evaluation.closed_loop(forward, data, params.data, params.lidar, replan_every=10, batch_size=4)
    steps = int(zs[keys.MASK][i].sum())
    assert [int(c[0][0]) for c in calls] == list(range(0, steps, 10))
    assert torch.all(mu[0, :steps, 0] == 0.3)
    assert np.array_equal(calls[0][2][0], zs[keys.LIDAR_HISTORY][i])  # first observation: the stored one
    assert not np.array_equal(calls[1][1], calls[0][1])  # later depth images are rendered at the new pose
    assert np.array_equal(calls[1][2][0][:-10], zs[keys.LIDAR_HISTORY][i][10:])  # the history window moves on


def test_position_spread_is_zero_without_noise_and_grows_with_it(zs: dict, params: Params) -> None:
    mu = torch.tensor(zs[keys.ACTIONS][:2], dtype=torch.float64)
    start, mask = (
        torch.tensor(zs[keys.START][:2], dtype=torch.float64),
        torch.tensor(zs[keys.MASK][:2], dtype=torch.float64),
    )
    tight = evaluation.position_spread(mu, torch.full_like(mu, -30.0), start, mask, params.data)
    wide = evaluation.position_spread(mu, torch.full_like(mu, -2.0), start, mask, params.data)
    assert tight.abs().max() < 1e-8
    assert torch.all(wide[:, -1, 0, 0] > 1e-4) and torch.allclose(wide[:, 0], torch.zeros(2, 2, 2, dtype=torch.float64))


def test_retrieval_is_perfect_for_identical_embeddings(zs: dict) -> None:
    rng = np.random.default_rng(0)
    shared = rng.normal(size=(len(CATEGORIES), 8))
    shared /= np.linalg.norm(shared, axis=1, keepdims=True)
    result = evaluation.retrieval_metrics({m: shared for m in evaluation.EMBEDDING_MODALITIES}, zs)
    for level in ("sample", "category"):
        assert all(r["recall_at_1_pct"] == 100.0 and r["median_rank"] == 1.0 for r in result[level].values())
    assert result["cosine"]["text_depth"]["positive"] == pytest.approx(1.0)


def test_zero_shot_prompts_never_use_held_out_phrasings(tiny_dataset: dict[str, Path], params: Params) -> None:
    train = load(tiny_dataset["split"] / "train", columns=[keys.CATEGORY, keys.TASK_PARAMS])
    texts, labels = evaluation.category_prompts(train, params.data.held_out_phrasings, seed=0)
    zs = load(tiny_dataset["generated"] / keys.ZS_INSTRUCTIONS, columns=[keys.INSTRUCTION])
    assert set(texts).isdisjoint(set(zs[keys.INSTRUCTION]))
    held_out = [t for c in CATEGORIES for t in TEMPLATES[c][-params.data.held_out_phrasings :] if "{" not in t]
    assert held_out and not any(h in text for h in held_out for text in texts)
    assert set(labels) <= set(range(len(CATEGORIES)))


def test_evaluate_stage_writes_metrics_and_predictions(evaluated: dict) -> None:
    trajectory = json.loads((evaluated["metrics"] / "trajectory.json").read_text())
    assert set(trajectory) == {"model", "expert", "blind"}
    assert set(trajectory["model"]) == {"val", "test", "test_word", "test_perception", "zs_instructions", "zs_layouts"}
    assert set(trajectory["blind"]) == set(trajectory["expert"]) == {"test", "test_word", "test_perception"}
    assert {"fpe_cm", "collision_free_pct", "success_pct", "pose_success_pct", "heading_error_deg", "nll"} <= set(
        trajectory["model"]["test"]
    )
    expert = trajectory["expert"]["test"]
    assert expert["success_pct"] == expert["pose_success_pct"] == 100.0
    assert expert["fpe_cm"] < 1e-3 and expert["heading_error_deg"] < 1e-3
    closed = json.loads((evaluated["metrics"] / "closed_loop.json").read_text())["closed_loop"]
    assert (
        set(closed) == {"model", "model_perception", "expert", "model_open_loop"} and closed["expert"]["fpe_cm"] < 1e-3
    )
    embedding = json.loads((evaluated["metrics"] / "embedding.json").read_text())["embedding"]
    assert set(embedding) == {"test", "zs_instructions"}
    assert set(embedding["test"]["recall_at_1_pct"]) == {
        f"{a}_to_{b}" for p in evaluation.PAIRS for a, b in (p, p[::-1])
    }
    latency = json.loads((evaluated["metrics"] / "latency.json").read_text())["latency"]
    assert 0 < latency["plan_p50_ms"] <= latency["plan_p95_ms"]
    summary = json.loads((evaluated["eval"] / "summary.json").read_text())
    assert summary["meta"]["model_lidar_context"] == "history"
    assert set(summary["trajectory"]["model"]["test"]) == {"overall", "word", "perception", "per_category"}
    with np.load(evaluated["eval"] / "test.npz") as npz:
        n = len(npz["sample_id"])
        assert npz["pred_poses"].shape == (n, keys.HORIZON + 1, 3) and npz["position_cov"].shape == (
            n,
            keys.HORIZON + 1,
            2,
            2,
        )
        assert np.allclose(npz["expert_fpe_cm"], 0.0, atol=1e-3)


def test_evaluate_reports_the_future_protocol_side_by_side(
    tiny_dataset: dict[str, Path], tiny_models: dict, tmp_path: Path
) -> None:
    args = (
        tiny_dataset["params"],
        tiny_dataset["split"],
        tiny_dataset["generated"],
        tiny_models["trajectory"],
        tiny_models["embedding"],
    )
    summary = evaluate_stage.run(*args, tiny_models["future"], tmp_path / "metrics", tmp_path / "eval")
    assert set(summary["trajectory"]) == {"model", "future_model", "expert", "blind"}
    assert set(json.loads((tmp_path / "metrics" / "trajectory.json").read_text())["future_model"]) >= {
        "test",
        "zs_layouts",
    }
    with pytest.raises(UserError, match="expected future"):
        evaluate_stage.run(*args, tiny_models["trajectory"], tmp_path / "metrics", tmp_path / "eval")
