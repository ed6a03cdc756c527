"""The safety filter: it never executes a plan that its LiDAR shows colliding, it sees only scans,
it leaves a clear plan alone, and it is deterministic."""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest
import torch

from zstl.inference import safety
from zstl.config import Params, params_from_dict
from zstl.sim.kinematics import execute
from zstl.sim.geometry import SceneBatch, path_clearance, sdf
from zstl.sim.scene import Scene
from zstl.sim.scene_json import scene_from_dict
from zstl.sim.sensors import lidar_scans, scan_points

T = 50
START = torch.zeros(1, 3, dtype=torch.float64)  # at the origin, facing +x


@pytest.fixture
def params(params_dict: dict) -> Params:
    return params_from_dict(params_dict)


def _wall_ahead(distance: float = 0.5) -> Scene:
    """A 4 m wall across the robot's heading, ``distance`` m ahead of its centre, in an 8 m arena."""
    return scene_from_dict({"segments": [[distance, -2.0, distance, 2.0]]}, default_arena=8.0)


def _sensed(scene: Scene, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """What a robot that stood at the start saw: 51 scans, and the poses they were taken at."""
    poses = np.zeros((51, 3))
    return lidar_scans(scene, poses, params.lidar.num_rays, params.lidar.max_range)[None], poses[None]


def _plan(v: float, omega: float, log_var: float) -> tuple[torch.Tensor, torch.Tensor]:
    mu = torch.zeros(1, T, 3, dtype=torch.float64)
    mu[..., 0], mu[..., 2] = v, omega
    return mu, torch.full_like(mu, log_var)


def _filter(params: Params, mu: torch.Tensor, log_var: torch.Tensor, scene: Scene, **cfg: object) -> safety.Screened:
    scans, poses = _sensed(scene, params)
    settings = dataclasses.replace(params.safety, **cfg)
    substeps = params.world.collision_substeps
    return safety.filter_plan(mu, log_var, START, scans, poses, params.world, params.lidar.max_range, settings, substeps)


def _true_clearance(screened: safety.Screened, scene: Scene, params: Params) -> float:
    return float(path_clearance(screened.poses, scene.batch, params.world.collision_substeps)[0])


@pytest.mark.parametrize("log_var", [math.log(1e-4), math.log(0.25), 0.0])
@pytest.mark.parametrize("fallback", ["stop", "slow"])
def test_a_plan_into_a_wall_is_never_executed(params: Params, log_var: float, fallback: str) -> None:
    scene = _wall_ahead(0.5)
    mu, lv = _plan(1.0, 0.0, log_var)  # 5 m at full speed, straight into the wall
    unfiltered = path_clearance(execute(mu, START, params.world), scene.batch, params.world.collision_substeps)
    assert unfiltered.item() < params.world.robot_radius
    screened = _filter(params, mu, lv, scene, fallback=fallback)
    assert screened.filtered.item()
    assert _true_clearance(screened, scene, params) >= params.world.robot_radius
    if screened.fallback.item():  # no clear candidate: it stopped before contact, having moved towards the goal
        assert screened.clear.sum() == 0 and screened.poses[0, -1, 0] > 0.0


def test_with_a_narrow_plan_it_stops_before_the_wall(params: Params) -> None:
    scene = _wall_ahead(0.5)
    screened = _filter(params, *_plan(1.0, 0.0, math.log(1e-6)), scene)
    assert screened.fallback.item() and screened.clear.sum() == 0
    final_x = float(screened.poses[0, -1, 0])
    assert 0.5 - final_x >= params.world.robot_radius + params.safety.margin_m - 1e-6  # the margin is kept
    assert final_x > 0.5 - params.world.robot_radius - params.safety.margin_m - 0.11  # within one step of it


def test_a_wide_plan_swerves_to_a_clear_candidate(params: Params) -> None:
    scene = _wall_ahead(1.5)
    screened = _filter(params, *_plan(0.5, 0.0, 0.0), scene, samples=64)  # sigma 1: the draws turn
    assert not screened.fallback.item() and screened.chosen.item() != 0
    assert screened.clear[0, screened.chosen.item()] and not screened.clear[0, 0]
    assert _true_clearance(screened, scene, params) >= params.world.robot_radius


def test_a_clear_plan_with_no_spread_is_returned_unchanged(params: Params) -> None:
    mu, log_var = _plan(0.4, 0.3, math.log(1e-12))
    screened = _filter(params, mu, log_var, _wall_ahead(3.5))
    assert not screened.filtered.item() and screened.chosen.item() == 0
    assert torch.equal(screened.commands, mu)
    assert torch.equal(screened.poses, execute(mu, START, params.world))


def test_mu_wins_whenever_it_is_clear(params: Params) -> None:
    mu, log_var = _plan(0.2, 0.0, 0.0)  # 1 m straight, far from the wall; sigma 1, so many draws collide
    screened = _filter(params, mu, log_var, _wall_ahead(3.0))
    assert screened.chosen.item() == 0 and torch.equal(screened.commands, mu)


def test_the_same_seed_gives_the_same_choice(params: Params) -> None:
    scene, plan = _wall_ahead(1.5), _plan(0.5, 0.0, 0.0)
    first, again = _filter(params, *plan, scene), _filter(params, *plan, scene)
    assert first.chosen.item() == again.chosen.item() and torch.equal(first.commands, again.commands)
    other = _filter(params, *plan, scene, seed=1)
    assert not torch.equal(other.candidate_poses, first.candidate_poses)


def test_the_filter_sees_scans_and_poses_never_a_scene() -> None:
    """Its signature is the guard: no argument can carry privileged geometry."""
    for name, parameter in inspect.signature(safety.filter_plan).parameters.items():
        annotation = str(parameter.annotation)
        assert "scene" not in name.lower() and "Scene" not in annotation and "SceneBatch" not in annotation


def test_candidates_are_smooth_and_have_the_plan_as_their_mean(params: Params) -> None:
    mu, log_var = _plan(0.0, 0.0, math.log(0.01))
    draws = safety.candidates(mu, log_var, samples=4001, correlation=0.9, seed=0)[0, 1:]  # (K, T, 3)
    assert torch.all(draws[..., 1] == 0) and draws.abs().max() <= 1.0
    assert draws[..., 0].std().item() == pytest.approx(0.1, rel=0.05)  # sigma, at every step
    lag1 = (draws[:, 1:, 0] * draws[:, :-1, 0]).mean() / draws[..., 0].var()
    assert lag1.item() == pytest.approx(0.9, abs=0.03)


def test_scan_points_lie_on_what_the_rays_hit(params: Params) -> None:
    scene = _wall_ahead(1.0)
    scans, poses = _sensed(scene, params)
    points = scan_points(scans[0, -1:], poses[0, -1:], params.lidar.max_range)
    assert len(points) > 0
    distance = sdf(scene.batch, torch.as_tensor(points[None], dtype=torch.float32))
    assert distance.abs().max().item() < 1e-3


def test_screening_against_points_matches_the_full_swept_check(params: Params) -> None:
    """The filter measures only the steps that could come close; the decision equals the check of every point."""
    scene = _wall_ahead(1.2)
    mu, log_var = _plan(0.6, 0.2, math.log(0.3))
    scans, poses = _sensed(scene, params)
    cfg, substeps = params.safety, params.world.collision_substeps
    proposal = safety.propose(mu, log_var, START, params.world, cfg)
    clouds = [np.concatenate([scan_points(scans[0, -cfg.scans :], poses[0, -cfg.scans :], params.lidar.max_range)], 0)]
    obstacles = SceneBatch.from_arrays([np.zeros((0, 4))], [np.zeros((0, 5))], [np.pad(clouds[0], ((0, 0), (0, 1)))])
    full = path_clearance(proposal.poses, obstacles, substeps)[0]  # (K,) every swept point measured
    expected = full >= params.world.robot_radius + cfg.margin_m
    assert expected.any() and not expected.all()
    assert torch.equal(safety.decide(proposal, obstacles, params.world, cfg, substeps).clear[0], expected)
    filtered = safety.filter_plan(mu, log_var, START, scans, poses, params.world, params.lidar.max_range, cfg, substeps)
    assert torch.equal(filtered.clear[0], expected)  # with the point cloud's bounds and pruning


def test_a_plans_candidates_do_not_depend_on_its_batch():
    """The same plan screened alone or second in a batch gets the same candidates."""
    g = torch.Generator().manual_seed(1)
    mu, log_var = torch.randn(3, 50, 3, generator=g, dtype=torch.float64), torch.full((3, 50, 3), -2.0, dtype=torch.float64)
    batched = safety.candidates(mu, log_var, samples=8, correlation=0.9, seed=0)
    alone = safety.candidates(mu[1:2], log_var[1:2], samples=8, correlation=0.9, seed=0)
    assert torch.equal(batched[1], alone[0])


@pytest.mark.parametrize("fallback", ["stop", "slow"])
@pytest.mark.parametrize(("bad_mu", "bad_log_var"), [(math.nan, 0.0), (math.inf, 0.0), (0.0, math.nan), (math.nan, math.nan)])
def test_a_non_finite_candidate_is_never_clear(params: Params, fallback: str, bad_mu: float, bad_log_var: float) -> None:
    """NaN compares false with every clearance bound: the filter must not take that for clear. With
    no finite candidate it falls back to standing still, and executes no NaN."""
    mu, log_var = _plan(0.2, 0.0, math.log(0.01))  # clear of the wall 3 m ahead
    mu[0, 10:, 0], log_var[0, 10:, 0] = bad_mu, bad_log_var
    screened = _filter(params, mu, log_var, _wall_ahead(3.0), fallback=fallback)
    finite = torch.isfinite(screened.candidate_poses[0]).flatten(1).all(-1)  # (K,)
    assert not torch.any(screened.clear[0] & ~finite)
    assert torch.isfinite(screened.commands).all() and torch.isfinite(screened.poses).all()
    if not finite.any():
        assert screened.fallback.item() and screened.filtered.item() and screened.clear.sum() == 0
        assert torch.equal(screened.commands, torch.zeros_like(mu))  # it stands still
