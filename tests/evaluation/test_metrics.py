"""Metrics on hand-made inputs: masking, rollout-based errors, collisions between poses, calibration, recall@K."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from zstl.evaluation import metrics, stats
from zstl.sim.kinematics import rollout
from zstl.training.losses import gaussian_nll
from zstl.sim.geometry import SceneBatch, path_clearance

DT, V_MAX, W_MAX = 0.1, 1.0, np.pi / 2


def _poses(actions: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    start = torch.zeros(actions.shape[0], 3, dtype=actions.dtype)
    return rollout(actions, start, dt=DT, v_max=V_MAX, w_max=W_MAX, mask=mask)


def test_velocity_errors_ignore_padded_steps_and_the_zero_channel() -> None:
    target = torch.zeros(1, 4, 3)
    commands = torch.tensor([[[0.5, 9.0, 0.0], [0.0, 9.0, -0.5], [7.0, 9.0, 7.0], [7.0, 9.0, 7.0]]])
    mask = torch.tensor([[1.0, 1.0, 0.0, 0.0]])
    mse, mae = metrics.velocity_errors(commands, target, mask)
    assert mse.item() == pytest.approx(0.125)  # (0.25 + 0 + 0 + 0.25) / 4 valid v/omega entries
    assert mae.item() == pytest.approx(0.25)


def test_position_errors_are_in_cm_and_final_is_after_the_last_valid_step() -> None:
    mask = torch.tensor([[1.0] * 10 + [0.0] * 5])
    expert = _poses(torch.tensor([[[1.0, 0.0, 0.0]] * 15]), mask)  # 1 m straight ahead
    short = _poses(torch.tensor([[[0.9, 0.0, 0.0]] * 15]), mask)  # 0.9 m
    mean, final = metrics.position_errors_cm(short, expert, mask)
    assert final.item() == pytest.approx(10.0, abs=1e-4)
    assert mean.item() == pytest.approx(np.mean([1.0 * k for k in range(1, 11)]), abs=1e-4)  # 1 cm more each step


def test_expert_against_itself_is_zero() -> None:
    actions = torch.rand(3, 50, 3) * 2 - 1
    mask = (torch.arange(50) < torch.tensor([[50], [20], [1]])).float()
    poses = _poses(actions, mask)
    mean, final = metrics.position_errors_cm(poses, poses, mask)
    assert mean.abs().max() == 0 and final.abs().max() == 0


def _turn(angle_deg: float, steps: int = 50) -> tuple[torch.Tensor, torch.Tensor]:
    """Commands of an in-place turn of ``angle_deg`` (positive: left) at full speed, and its mask."""
    per_step = W_MAX * DT
    n = int(np.ceil(np.radians(abs(angle_deg)) / per_step - 1e-9))
    omega = torch.zeros(1, steps, 3, dtype=torch.float64)
    omega[0, :n, 2] = np.sign(angle_deg)
    omega[0, n - 1, 2] *= np.radians(abs(angle_deg)) / per_step - (n - 1)  # fractional last step: exact angle
    mask = (torch.arange(steps) < n).double()[None]
    return omega, mask


def test_heading_error_is_wrapped_and_in_degrees() -> None:
    left_90, mask = _turn(90.0)
    expert = _poses(left_90, mask)
    for executed, expected in ((left_90, 0.0), (left_90 * 0.5, 45.0), (-left_90, 180.0), (torch.zeros_like(left_90), 90.0)):
        error = metrics.heading_errors_deg(_poses(executed, mask), expert, mask)
        assert error.item() == pytest.approx(expected, abs=1e-6)
    # 350 degrees to the left ends 10 degrees from 0: wrapped, not 350
    wrapped = expert.clone()
    wrapped[..., 2] += np.radians(350.0)
    assert metrics.heading_errors_deg(wrapped, expert, mask).item() == pytest.approx(10.0, abs=1e-6)


def test_pose_success_fails_a_turn_of_the_wrong_angle_or_direction_and_passes_the_expert() -> None:
    """An in-place turn ends at its start position whatever it turns: only the heading tells."""
    right_135, mask = _turn(-135.0)
    expert = _poses(right_135, mask)
    for executed in (right_135, -right_135, right_135 * 45 / 135):
        poses = _poses(executed, mask)
        _, fpe = metrics.position_errors_cm(poses, expert, mask)
        heading = metrics.heading_errors_deg(poses, expert, mask)
        assert fpe.item() == pytest.approx(0.0, abs=1e-9)  # position-only success passes all three
        pose_success = bool((fpe < 10.0) & (heading < 10.0))
        assert pose_success == (executed is right_135)


def _wall_scene() -> SceneBatch:
    """A thin solid box across x = 1 (0.02 m thick), nothing else."""
    return SceneBatch.from_arrays([np.zeros((0, 4))], [np.array([[1.0, 0.0, 0.01, 2.0, 0.0]])], [np.zeros((0, 3))])


def test_collision_between_poses_needs_substeps() -> None:
    """Two poses 0.6 m apart straddle the wall; only the sub-stepped path sees the crossing."""
    poses = torch.tensor([[[0.7, 3.0, 0.0], [0.7, 0.0, 0.0], [1.3, 0.0, 0.0]]])  # far above, then across the wall
    scene, radius = _wall_scene(), 0.2
    assert path_clearance(poses, scene, substeps=1).item() >= 0.2  # both poses 0.29 m from the wall
    assert path_clearance(poses, scene, substeps=5).item() < radius


def test_a_path_clear_of_the_wall_is_collision_free() -> None:
    poses = _poses(torch.tensor([[[1.0, 0.0, 0.0]] * 5]))  # 0.5 m: stops 0.49 m from the wall
    assert path_clearance(poses, _wall_scene(), substeps=5).item() == pytest.approx(0.49, abs=1e-5)


def test_per_sample_nll_is_gaussian_nll_of_each_sample() -> None:
    mu, log_var, target = torch.randn(4, 6, 3), torch.randn(4, 6, 3), torch.randn(4, 6, 3)
    mask = (torch.arange(6) < torch.tensor([[6], [3], [1], [5]])).float()
    nll = metrics.per_sample_nll(mu, log_var, target, mask)
    for i in range(4):
        assert nll[i].item() == pytest.approx(
            gaussian_nll(mu[i : i + 1], log_var[i : i + 1], target[i : i + 1], mask[i : i + 1]).item()
        )


def test_sigma_coverage_counts_errors_inside_k_sigma() -> None:
    sigma = 0.2
    target = torch.zeros(1, 4, 3)
    mu = torch.tensor(
        [[[0.5 * sigma, 0.0, 1.5 * sigma], [0.5 * sigma, 0.0, 2.5 * sigma], [9.0, 9.0, 9.0], [9.0, 9.0, 9.0]]]
    )
    log_var = torch.full_like(mu, 2 * np.log(sigma))
    mask = torch.tensor([[1.0, 1.0, 0.0, 0.0]])
    assert metrics.sigma_coverage(mu, log_var, target, mask, 1.0).item() == pytest.approx(0.5)
    assert metrics.sigma_coverage(mu, log_var, target, mask, 2.0).item() == pytest.approx(0.75)


def _unit(degrees: list[float]) -> np.ndarray:
    rad = np.radians(degrees)
    return np.stack([np.cos(rad), np.sin(rad)], axis=1)


def test_recall_at_k_on_hand_made_embeddings() -> None:
    """Text i pairs with depth i; depth 1 points away from text 1, so that pair ranks 3rd of 4."""
    text, depth = _unit([0, 90, 180, 270]), _unit([0, 200, 180, 270])
    similarity = text @ depth.T
    ranks = metrics.retrieval_ranks(similarity, np.eye(4, dtype=bool))
    assert ranks.tolist() == [1.0, 3.0, 1.0, 1.0]  # text 1 sees depth 0 and 2 (cos 90) above depth 1 (cos 110)
    assert metrics.retrieval_summary(ranks, ks=(1, 2, 5)) == {
        "recall_at_1_pct": 75.0, "recall_at_2_pct": 75.0, "recall_at_5_pct": 100.0, "median_rank": 1.0,
    }  # fmt: skip
    reverse = metrics.retrieval_ranks(similarity.T, np.eye(4, dtype=bool))
    assert reverse.tolist() == [1.0, 3.0, 1.0, 1.0]  # depth 1 (200 deg) is nearer text 2 and 3


def test_ties_rank_at_chance_and_group_positives_count_once() -> None:
    constant = np.ones((5, 5))
    assert metrics.retrieval_ranks(constant, np.eye(5, dtype=bool)).tolist() == [3.0] * 5  # 1 + 4 ties / 2
    groups = np.array([0, 0, 1, 1, 1])
    similarity = np.eye(5)
    similarity[0, 1] = 2.0  # the other member of the group scores higher: still rank 1
    ranks = metrics.retrieval_ranks(similarity, groups[:, None] == groups[None, :])
    assert ranks[0] == 1.0


def test_cosine_by_pair_type() -> None:
    a = np.array([[1.0, 0.0], [0.0, 1.0]])
    result = metrics.cosine_by_pair_type(a, a, np.eye(2, dtype=bool))
    assert result == {"positive": 1.0, "negative": 0.0}


def test_zero_shot_prototypes_classify_by_nearest_mean() -> None:
    texts = np.array([[1.0, 0.1], [1.0, -0.1], [0.0, 1.0]])
    prototypes = metrics.class_prototypes(texts, np.array([0, 0, 2]), 3)
    assert np.allclose(prototypes[0], [1.0, 0.0]) and np.allclose(prototypes[1], 0.0)
    assert metrics.nearest_prototype(np.array([[0.9, 0.2], [0.1, 0.9]]), prototypes).tolist() == [0, 2]


def test_class_similarity_is_the_mean_over_pairs() -> None:
    rng = np.random.default_rng(0)
    a, b, labels = rng.normal(size=(6, 3)), rng.normal(size=(6, 3)), np.array([0, 0, 1, 1, 1, 0])
    matrix = metrics.class_similarity(a, b, labels, 2)
    assert matrix[0, 1] == pytest.approx((a[labels == 0] @ b[labels == 1].T).mean())


def test_overshoot_is_what_is_executed_after_the_experts_end() -> None:
    commands = torch.zeros(2, 10, 3)
    commands[:, :, 0] = 0.5
    commands[:, :, 2] = -1.0
    distance, turn = metrics.overshoot(commands, torch.tensor([10, 6]), metres_per_step=0.1, radians_per_step=0.1)
    assert distance.tolist() == [0.0, pytest.approx(4 * 0.5 * 0.1 * 100)]
    assert turn[0] == 0.0 and turn[1] == pytest.approx(float(np.degrees(0.4)))


def test_latency_percentiles() -> None:
    result = metrics.latency_ms([0.001 * k for k in range(1, 101)])
    assert result["p50_ms"] == pytest.approx(50.5) and result["p95_ms"] == pytest.approx(95.05)


def test_summarize_turns_rates_into_percentages() -> None:
    result = metrics.summarize(
        {"fpe_cm": np.array([1.0, 3.0, 20.0]), "success": np.array([1.0, 1.0, 0.0])}, rates=("success",)
    )
    assert result == {
        "n": 3, "fpe_cm": 8.0, "success_pct": pytest.approx(200 / 3), "success_pct_ci95": list(stats.wilson_interval(2, 3)),
        "fpe_cm_median": 3.0,
    }  # fmt: skip
    assert metrics.summarize({"fpe_cm": np.zeros(0)}, rates=()) == {"n": 0}


def test_summarize_gives_a_fractional_rate_a_bootstrap_interval_and_refuses_a_fraction_as_0_1() -> None:
    coverage = np.array([0.25, 0.5, 1.0, 0.75, 0.0, 1.0])
    result = metrics.summarize({"within_1sigma": coverage}, rates=("within_1sigma",), fractional=("within_1sigma",))
    assert result["within_1sigma_pct"] == pytest.approx(100 * coverage.mean())
    assert result["within_1sigma_pct_ci95"] == list(stats.bootstrap_interval(coverage))
    with pytest.raises(ValueError, match="0/1"):
        metrics.summarize({"within_1sigma": coverage}, rates=("within_1sigma",))
