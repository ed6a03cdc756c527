"""Losses: Gaussian NLL, soft collision and collision rate, InfoNCE, and their sum."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from zstl.sim.kinematics import execute, interpolate_positions, rollout
from zstl.training.losses import collision_loss, contrastive_loss, gaussian_nll, info_nce, mode_loss, pose_loss, stop_loss, total_loss
from zstl.sim.geometry import SceneBatch, collision_free, path_clearance, sdf

KIN = {"dt": 0.1, "v_max": 1.0, "w_max": math.pi / 2}
SOFT = {"robot_radius": 0.2, "margin": 0.05, "epsilon": 0.05}


# ---------------------------------------------------------------- Gaussian NLL


def test_beta_nll_weights_each_term_by_its_detached_variance():
    g = torch.Generator().manual_seed(2)
    mu, target = torch.randn(2, 50, 3, generator=g), torch.randn(2, 50, 3, generator=g)
    log_var = torch.randn(2, 50, 3, generator=g)
    mask = torch.ones(2, 50)
    assert gaussian_nll(mu, log_var, target, mask, beta=0.0) == gaussian_nll(mu, log_var, target, mask)
    per_dim = 0.5 * (log_var + math.log(2 * math.pi) + (target - mu) ** 2 * torch.exp(-log_var))
    expected = (per_dim * torch.exp(0.5 * log_var)).mean()
    torch.testing.assert_close(gaussian_nll(mu, log_var, target, mask, beta=0.5), expected)
    # beta = 1: the mean's gradient is that of half the squared error, whatever the variance
    mu1 = mu.clone().requires_grad_(True)
    gaussian_nll(mu1, log_var, target, mask, beta=1.0).backward()
    torch.testing.assert_close(mu1.grad, (mu - target) / mu.numel())


def test_nll_equals_torch_gaussian_nll_unmasked():
    g = torch.Generator().manual_seed(0)
    mu, target = torch.randn(4, 50, 3, generator=g), torch.randn(4, 50, 3, generator=g)
    log_var = torch.empty(4, 50, 3).uniform_(-3, 2, generator=g)
    expected = torch.nn.GaussianNLLLoss(full=True, reduction="mean")(mu, target, log_var.exp())
    torch.testing.assert_close(gaussian_nll(mu, log_var, target, torch.ones(4, 50)), expected)


def test_nll_matches_the_paper_formula_per_sample():
    g = torch.Generator().manual_seed(1)
    mu, target = torch.randn(3, 50, 3, generator=g), torch.randn(3, 50, 3, generator=g)
    log_var = torch.randn(3, 50, 3, generator=g)
    lengths = [50, 17, 1]
    mask = torch.zeros(3, 50)
    total, count = 0.0, 0
    for b, n in enumerate(lengths):
        mask[b, :n] = 1.0
        for i in range(n):
            var = log_var[b, i].exp()
            total += float((0.5 * (log_var[b, i] + math.log(2 * math.pi) + (target[b, i] - mu[b, i]) ** 2 / var)).sum())
            count += 3
    assert gaussian_nll(mu, log_var, target, mask).item() == pytest.approx(total / count, rel=1e-5)


def test_nll_ignores_padded_steps():
    g = torch.Generator().manual_seed(2)
    mu, target, log_var = (torch.randn(2, 50, 3, generator=g) for _ in range(3))
    mask = torch.ones(2, 50)
    mask[:, 30:] = 0.0
    changed_mu, changed_var = mu.clone(), log_var.clone()
    changed_mu[:, 30:] = 100.0
    changed_var[:, 30:] = -10.0
    a = gaussian_nll(mu, log_var, target, mask)
    torch.testing.assert_close(gaussian_nll(changed_mu, changed_var, target, mask), a)
    short = gaussian_nll(mu[:, :30], log_var[:, :30], target[:, :30], torch.ones(2, 30))
    torch.testing.assert_close(a, short)


# ---------------------------------------------------------------- collision


def _scene(boxes: list[list[float]]) -> SceneBatch:
    return SceneBatch.from_arrays([np.zeros((0, 4))], [np.asarray(boxes, dtype=float).reshape(-1, 5)], [np.zeros((0, 3))])


WALL = [[1.55, 0.0, 0.1, 2.0, 0.0]]  # a wall 1.45 m .. 1.65 m ahead of the start
FAR_BOX = [[40.0, 40.0, 1.0, 1.0, 0.0]]
START = torch.zeros(1, 3)


def _collides(mu: torch.Tensor, scene: SceneBatch, mask: torch.Tensor, radius: float = 0.2, substeps: int = 1, **kin: float) -> bool:
    """The evaluator's hard check: the executed path's clearance below the robot radius."""
    poses = execute(mu, START, SimpleNamespace(**(kin or KIN)), mask=mask)
    return not bool(collision_free(path_clearance(poses, scene, substeps), radius).item())


def _straight(speed: float = 1.0) -> torch.Tensor:
    mu = torch.zeros(1, 50, 3)
    mu[..., 0] = speed
    return mu


def test_collision_is_zero_far_from_obstacles():
    mu, mask = _straight(), torch.ones(1, 50)
    loss = collision_loss(mu, START, _scene(FAR_BOX), mask, **KIN, **SOFT)
    assert 0.0 <= loss.item() < 1e-10
    assert not _collides(mu, _scene(FAR_BOX), mask)


def test_collision_is_positive_through_a_wall():
    mu, mask = _straight(), torch.ones(1, 50)
    loss = collision_loss(mu, START, _scene(WALL), mask, **KIN, **SOFT)
    # poses every 0.1 m from 0.1 to 5.0 m; the disc overlaps the wall for centres in (1.25, 1.85)
    assert _collides(mu, _scene(WALL), mask)
    assert loss.item() > 0.01


def test_padded_steps_do_not_collide():
    mask = torch.zeros(1, 50)
    mask[:, :8] = 1.0  # 0.8 m, well short of the wall
    mu, stopped = _straight(), _straight() * mask[..., None]
    loss = collision_loss(mu, START, _scene(WALL), mask, **KIN, **SOFT)
    torch.testing.assert_close(loss, collision_loss(stopped, START, _scene(WALL), mask, **KIN, **SOFT))
    assert loss.item() < 1e-4
    assert not _collides(mu, _scene(WALL), mask)


def test_collision_gradient_pushes_the_path_out_of_the_wall():
    scene, mask = _scene(WALL), torch.ones(1, 50)
    mu = _straight(0.3).requires_grad_(True)  # ends at 1.5 m, 5 cm into the wall

    def min_clearance(m: torch.Tensor) -> float:
        return float(sdf(scene, rollout(m, START, **KIN)[..., :2]).min())

    loss = collision_loss(mu, START, scene, mask, **KIN, **SOFT)
    loss.backward()
    assert mu.grad is not None and mu.grad.abs().sum() > 0
    stepped = (mu - 0.5 * mu.grad).detach()
    assert collision_loss(stepped, START, scene, mask, **KIN, **SOFT) < loss
    assert min_clearance(stepped) > min_clearance(mu.detach())


def test_substeps_catch_a_thin_wall_between_poses():
    # 1 m per step over a 4 cm wall: the poses miss it, the swept path does not
    scene, mask = _scene([[0.5, 0.0, 0.02, 2.0, 0.0]]), torch.ones(1, 3)
    mu = torch.tensor([[[1.0, 0.0, 0.0]] * 3])
    kin = {"dt": 1.0, "v_max": 1.0, "w_max": 1.0}
    assert not _collides(mu, scene, mask, radius=0.05, substeps=1, **kin)
    points = interpolate_positions(rollout(mu, START, **kin), 10)
    assert points.shape == (1, 31, 2)
    assert _collides(mu, scene, mask, radius=0.05, substeps=10, **kin)
    assert collision_loss(mu, START, scene, mask, **kin, robot_radius=0.05, margin=0.0, epsilon=0.01, substeps=10) > 0.0


# ---------------------------------------------------------------- InfoNCE


# ---------------------------------------------------------------- pose loss


def _expert(actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return rollout(actions, torch.zeros(actions.shape[0], 3, dtype=actions.dtype), mask=mask, **KIN)


def test_pose_loss_is_zero_for_the_expert_and_ignores_padded_steps():
    g = torch.Generator().manual_seed(3)
    actions = torch.rand(2, 50, 3, generator=g, dtype=torch.float64) * 2 - 1
    mask = (torch.arange(50) < torch.tensor([[50], [12]])).double()
    expert = _expert(actions, mask)
    start = torch.zeros(2, 3, dtype=torch.float64)
    assert pose_loss(actions, start, expert, mask, **KIN).item() == pytest.approx(0.0, abs=1e-7)
    noisy_padding = actions.clone()
    noisy_padding[1, 12:] = 5.0
    assert pose_loss(noisy_padding, start, expert, mask, **KIN).item() == pytest.approx(0.0, abs=1e-7)


def test_pose_loss_penalises_a_turn_of_the_wrong_direction():
    mask = (torch.arange(50) < 10).double()[None]
    left = torch.zeros(1, 50, 3, dtype=torch.float64)
    left[0, :10, 2] = 1.0  # 90 degrees to the left, in place
    expert, start = _expert(left, mask), torch.zeros(1, 3, dtype=torch.float64)
    right = pose_loss(-left, start, expert, mask, **KIN)
    half = pose_loss(0.5 * left, start, expert, mask, **KIN)
    assert right > half > pose_loss(left, start, expert, mask, **KIN)


def test_pose_loss_gradient_matches_finite_differences():
    g = torch.Generator().manual_seed(4)
    mu = (torch.rand(2, 50, 3, generator=g, dtype=torch.float64) * 2 - 1).requires_grad_(True)
    target = torch.rand(2, 50, 3, generator=g, dtype=torch.float64) * 2 - 1
    mask = (torch.arange(50) < torch.tensor([[50], [20]])).double()
    start = torch.tensor([[0.5, -1.0, 0.3], [0.0, 0.0, -2.0]], dtype=torch.float64)
    expert = rollout(target, start, mask=mask, **KIN)

    def loss(m: torch.Tensor) -> torch.Tensor:
        return pose_loss(m, start, expert, mask, **KIN).double()

    # the loss rolls out in float32; compare against finite differences in that precision
    loss(mu).backward()
    for b, t, c in ((0, 0, 0), (0, 25, 2), (1, 5, 0), (1, 19, 2)):
        step = torch.zeros_like(mu)
        step[b, t, c] = 1e-3
        numeric = (loss(mu.detach() + step) - loss(mu.detach() - step)) / 2e-3
        assert mu.grad[b, t, c].item() == pytest.approx(numeric.item(), rel=0.05, abs=1e-4)
    assert mu.grad[1, 20:].abs().max() == 0  # padded steps get no gradient


def test_info_nce_is_zero_for_matching_orthogonal_embeddings():
    a = torch.eye(16, 32)
    assert info_nce(a, a.clone(), 100.0).item() < 1e-6


def test_info_nce_is_log_b_for_random_embeddings():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(256, 512, generator=g), torch.randn(256, 512, generator=g)
    assert info_nce(a, b, 1.0).item() == pytest.approx(math.log(256), abs=0.02)
    # at a high scale random pairs are far worse than chance
    assert info_nce(a, b, 100.0).item() > math.log(256) + 1.0


def test_info_nce_is_symmetric_and_normalises_its_inputs():
    g = torch.Generator().manual_seed(1)
    a, b = torch.randn(8, 16, generator=g), torch.randn(8, 16, generator=g)
    torch.testing.assert_close(info_nce(a, b, 10.0), info_nce(b, a, 10.0))
    torch.testing.assert_close(info_nce(3.0 * a, b, 10.0), info_nce(a, b, 10.0))


def test_unique_groups_equal_no_groups():
    g = torch.Generator().manual_seed(2)
    a, b = torch.randn(8, 16, generator=g), torch.randn(8, 16, generator=g)
    torch.testing.assert_close(info_nce(a, b, 14.0, groups=torch.arange(8)), info_nce(a, b, 14.0))


def test_group_members_are_positives_not_negatives():
    groups = torch.tensor([0, 0, 1, 1, 1, 2, 3, 3])
    prototypes = torch.eye(4, 8)
    a = prototypes[groups]  # identical within a group, orthogonal across groups
    grouped = info_nce(a, a.clone(), 100.0, groups=groups)
    plain = info_nce(a, a.clone(), 100.0)
    sizes = torch.bincount(groups)[groups].float()
    assert grouped.item() < 1e-6  # perfect alignment scores 0 with groups
    assert plain.item() == pytest.approx(sizes.log().mean().item(), rel=1e-4)  # false negatives cost log(k)


def test_permuting_within_groups_does_not_change_the_grouped_loss():
    g = torch.Generator().manual_seed(3)
    groups = torch.tensor([0, 0, 1, 1, 1, 2, 3, 3])
    a, b = torch.randn(8, 16, generator=g), torch.randn(8, 16, generator=g)
    within = torch.tensor([1, 0, 4, 2, 3, 5, 7, 6])  # swaps members of the same group
    torch.testing.assert_close(info_nce(a, b[within], 14.0, groups), info_nce(a, b, 14.0, groups))
    assert not torch.allclose(info_nce(a, b[within], 14.0), info_nce(a, b, 14.0))


def test_contrastive_loss_is_the_weighted_sum_of_pairs():
    g = torch.Generator().manual_seed(4)
    emb = {m: F.normalize(torch.randn(6, 8, generator=g), dim=-1) for m in ("text", "depth", "action")}
    pairs = {"text-action": 1.0, "depth-text": 0.5}
    scale = torch.tensor(14.0)
    expected = info_nce(emb["text"], emb["action"], scale) + 0.5 * info_nce(emb["depth"], emb["text"], scale)
    torch.testing.assert_close(contrastive_loss(emb, pairs, scale), expected)
    assert contrastive_loss(emb, {}, scale).item() == 0.0


def test_total_loss_weights_the_terms():
    nll, coll, con = torch.tensor(2.0, requires_grad=True), torch.tensor(0.5), torch.tensor(1.5)
    total, terms = total_loss(nll, coll, con, w_t=1.0, w_coll=2.1, w_c=0.1)
    assert total.item() == pytest.approx(2.0 + 2.1 * 0.5 + 0.1 * 1.5)
    assert total.requires_grad and not terms["nll"].requires_grad
    assert {k: v.item() for k, v in terms.items()} == pytest.approx(
        {"nll": 2.0, "collision": 0.5, "contrastive": 1.5, "total": total.item()}
    )


def test_total_loss_adds_the_stop_term_when_given():
    zero = torch.tensor(0.0)
    total, terms = total_loss(zero, zero, zero, None, torch.tensor(0.25), w_t=1.0, w_coll=1.0, w_c=1.0, w_stop=2.0)
    assert total.item() == pytest.approx(0.5) and terms["stop"].item() == pytest.approx(0.25)


def test_stop_loss_is_the_bce_of_the_running_logits_against_the_mask():
    mask = torch.tensor([[1.0, 1.0, 0.0, 0.0]])
    confident = stop_loss(torch.tensor([[9.0, 9.0, -9.0, -9.0]]), mask)
    wrong = stop_loss(torch.tensor([[-9.0, -9.0, 9.0, 9.0]]), mask)
    assert confident.item() < 1e-3 and wrong.item() > 8.0
    assert stop_loss(torch.zeros(1, 4), mask).item() == pytest.approx(math.log(2.0))


def test_the_weighted_mode_loss_divides_by_the_weights_sum_at_least_one():
    logits, winner = torch.tensor([[2.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), torch.tensor([0, 0, 1])
    each = F.cross_entropy(logits, winner, reduction="none")
    assert mode_loss(logits, winner).item() == pytest.approx(each.mean().item())
    full = torch.tensor([1.0, 1.0, 0.0])
    assert mode_loss(logits, winner, full).item() == pytest.approx(each[:2].mean().item())
    faint = torch.tensor([0.25, 0.25, 0.0])  # under one sample's weight in all: a weighted sum, not a mean
    assert mode_loss(logits, winner, faint).item() == pytest.approx(0.25 * (each[0] + each[1]).item())
