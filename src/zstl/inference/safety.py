"""A LiDAR-only safety filter over the planner's Gaussian plans.

The planner predicts a Gaussian per step, N(mu, sigma^2). Before a plan is executed
the filter screens it against what the robot itself sensed:

1. **Candidates.** mu and K - 1 draws from N(mu, sigma^2) whose noise is correlated
   along the horizon (an AR(1) process of unit variance, so the draws are smooth and
   drivable), clamped to [-1, 1].
2. **Rollout.** Every candidate is executed with the one ``kinematics.execute``, batched.
3. **Clearance.** Each candidate's swept path (``world.collision_substeps`` points
   per step) is measured against the LiDAR returns of the latest ``safety.scans`` scans,
   turned into world-frame points with the poses they were taken at. A candidate is
   clear when the robot disc never comes closer to a point than ``world.robot_radius +
   safety.margin_m`` (or than it already is at the start, when the start lies inside
   that band: the robot may move away from an obstacle, never towards it). A candidate
   whose commands or poses hold NaN or inf is never clear, and is executed by no fallback.
4. **Choice.** Among the clear candidates, the one of highest likelihood under the plan
   (the smallest Mahalanobis distance to mu); mu wins whenever it is clear.
5. **Fallback.** When no candidate is clear: ``stop`` executes the candidate that stays
   clear longest up to its last clear step and then stands still; ``slow`` first tries
   that candidate with its speed scaled by ``safety.slow_scale`` and stops it if it is
   still not clear.

``filter_plan`` takes scans and poses, never a ``Scene``: it cannot see privileged
geometry. ``screen`` does the work against any obstacles given as a ``SceneBatch``;
the evaluator's privileged *oracle* row passes the true scene to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from zstl.config import WorldConfig, SafetyConfig
from zstl.sim.kinematics import execute
from zstl.sim.kinematics import interpolate_positions
from zstl.sim.geometry import SceneBatch, sdf
from zstl.sim.sensors import scan_points

INF = float("inf")


@dataclass(frozen=True)
class Screened:
    """The filter's decision for B plans of T steps among K candidates."""

    commands: Tensor  # (B, T, 3) what the robot executes, in [-1, 1]
    poses: Tensor  # (B, T + 1, 3) the executed poses
    chosen: Tensor  # (B,) long, the chosen candidate (0: mu); the fallback's base under a fallback
    clear: Tensor  # (B, K) bool, candidates clear of the obstacles
    fallback: Tensor  # (B,) bool, no candidate was clear
    candidate_poses: Tensor  # (B, K, T + 1, 3)

    @property
    def filtered(self) -> Tensor:
        """(B,) bool: the executed commands are not mu's."""
        return (self.chosen != 0) | self.fallback


def smooth_noise(shape: tuple[int, ...], correlation: float, generator: torch.Generator) -> Tensor:
    """Standard normal noise (..., T, C) correlated along T: e_t = rho e_(t-1) + sqrt(1 - rho^2) z_t."""
    *lead, horizon, channels = shape
    z = torch.randn((*lead, horizon, channels), generator=generator, dtype=torch.float64)
    t = torch.arange(horizon, dtype=torch.float64)
    lag = t[:, None] - t[None, :]  # (T, T)
    gain = torch.full((horizon,), math.sqrt(1.0 - correlation**2), dtype=torch.float64)
    gain[0] = 1.0  # the first step is already unit variance
    weights = torch.where(lag >= 0, correlation ** lag.clamp_min(0) * gain[None, :], torch.zeros(()))  # (T, T)
    return torch.einsum("ts,...sc->...tc", weights, z)


def candidates(mu: Tensor, log_var: Tensor, samples: int, correlation: float, seed: int) -> Tensor:
    """mu and ``samples - 1`` smooth draws from N(mu, sigma^2), clamped: (B, K, T, 3).

    Every plan gets the same seeded standard noise, so a plan's candidates do not depend on
    the batch it is screened in: the evaluator's batches and ``zstl predict``'s one plan
    choose alike. The unused middle channel keeps mu's value.
    """
    generator = torch.Generator().manual_seed(seed)
    noise = smooth_noise((samples - 1, *mu.shape[1:]), correlation, generator).to(mu.dtype)  # (K - 1, T, 3)
    draws = mu[:, None] + torch.exp(0.5 * log_var)[:, None] * noise  # (B, K - 1, T, 3)
    draws[..., 1] = mu[:, None, :, 1]
    return torch.cat([mu[:, None], draws], dim=1).clamp(-1.0, 1.0)


def mahalanobis(commands: Tensor, mu: Tensor, log_var: Tensor, mask: Tensor) -> Tensor:
    """Squared Mahalanobis distance (B, K) of candidates (B, K, T, 3) to the plan, over v and omega."""
    z = (commands - mu[:, None]) * torch.exp(-0.5 * log_var)[:, None]  # (B, K, T, 3)
    return (z[..., [0, 2]].square().sum(-1) * mask[:, None]).sum(-1)


def _first_contact(distance: Tensor, required: Tensor) -> Tensor:
    """Index (B, K) of the first swept point closer than ``required`` (B,); the point count if none."""
    hit = distance < required[:, None, None]
    count = distance.shape[-1]
    return torch.where(hit.any(-1), hit.to(torch.int8).argmax(-1), torch.full(hit.shape[:2], count))


def _stop_at(commands: Tensor, first: Tensor, substeps: int) -> Tensor:
    """Commands (B, T, 3) zeroed from the step that would reach the first contact point ``first`` (B,)
    (selected, not multiplied, so a NaN after the stop is zeroed too)."""
    keep = (first - 1).clamp_min(0) // substeps  # whole steps whose swept points are all clear
    steps = torch.arange(commands.shape[1])
    return torch.where((steps[None, :] < keep[:, None])[..., None], commands, torch.zeros((), dtype=commands.dtype))


def _not_finite(commands: Tensor, poses: Tensor) -> Tensor:
    """(...) True where a candidate's commands (..., T, 3) or poses (..., T + 1, 3) hold NaN or inf:
    the distances of such a path compare false with every bound, so they would pass as clear."""
    return ~(torch.isfinite(commands).flatten(-2).all(-1) & torch.isfinite(poses).flatten(-2).all(-1))


def _required(obstacles: SceneBatch, start: Tensor, limit: float) -> Tensor:
    """(B,) the clearance a candidate must keep: ``limit``, or the start's own when it is less."""
    start_clearance = sdf(obstacles, start[:, None, :2].to(obstacles.segments.dtype))[:, 0].to(start.dtype)  # (B,)
    return torch.minimum(torch.full_like(start_clearance, limit), start_clearance)


def _swept_distances(
    scene: SceneBatch, poses: Tensor, substeps: int, required: float, bound: Tensor | None = None
) -> Tensor:
    """Swept distances (1, K, T * substeps + 1) of one sample's candidates (1, K, T + 1, 3) from ``scene``:
    exact wherever they could be below ``required``, +inf where they cannot.

    The points are those of ``swept_sdf``. The distance is 1-Lipschitz and every point
    of a step lies within half its length of one of its end poses, so a step whose end
    poses both clear ``required`` by half its length cannot come closer: only the other
    steps' points are measured, with ``sim.geometry.sdf``. ``bound`` (1, K, T + 1) is a
    lower bound of the distance at the poses (the exact distance when not given).
    """
    dtype = scene.segments.dtype
    if bound is None:
        bound = sdf(scene, poses[..., :2].to(dtype)).to(poses.dtype)  # (1, K, T + 1)
    length = (poses[..., 1:, :2] - poses[..., :-1, :2]).norm(dim=-1)  # (1, K, T)
    doubt = torch.minimum(bound[..., :-1], bound[..., 1:]) - 0.5 * length < required  # (1, K, T)
    points = interpolate_positions(poses, substeps)  # (1, K, T * substeps + 1, 2)
    measure = doubt.repeat_interleave(substeps, dim=-1)  # (1, K, T * substeps): each step's points from its start
    measure = torch.cat([measure, doubt[..., -1:]], dim=-1)  # the final pose ends the last step
    measure[..., substeps::substeps] |= doubt  # a pose also ends the step before it
    distance = torch.full(points.shape[:-1], INF, dtype=poses.dtype)
    if measure.any():
        distance[measure] = sdf(scene, points[measure][None].to(dtype))[0].to(poses.dtype)
    return distance


def _distances(
    obstacles: SceneBatch, poses: Tensor, substeps: int, required: Tensor, bounds: Tensor | None = None
) -> Tensor:
    """Swept distances (B, K, T * substeps + 1) of candidate poses (B, K, T + 1, 3), one sample at a time
    (the samples' obstacles differ in number, and padding them to the largest would multiply the work)."""
    rows = [
        _swept_distances(
            obstacles.index([b]), poses[b : b + 1], substeps, float(required[b]), None if bounds is None else bounds[b : b + 1]
        )
        for b in range(poses.shape[0])
    ]
    return torch.cat(rows)


@dataclass(frozen=True)
class Proposal:
    """K candidates for each of B plans, executed, with their cost under the plan."""

    commands: Tensor  # (B, K, T, 3) in [-1, 1]; candidate 0 is mu
    poses: Tensor  # (B, K, T + 1, 3)
    cost: Tensor  # (B, K) squared Mahalanobis distance to mu; -inf for mu itself
    mask: Tensor  # (B, T) steps that will be executed


def propose(
    mu: Tensor, log_var: Tensor, start: Tensor, world: WorldConfig, cfg: SafetyConfig, mask: Tensor | None = None
) -> Proposal:
    """Candidates of plans (B, T, 3) from ``start`` (B, 3), executed for the steps in ``mask`` (B, T)."""
    mask = torch.ones(mu.shape[:2], dtype=mu.dtype) if mask is None else mask.to(mu.dtype)
    commands = candidates(mu, log_var, cfg.samples, cfg.correlation, cfg.seed)  # (B, K, T, 3)
    k = commands.shape[1]
    poses = execute(commands, start[:, None].expand(-1, k, -1), world, mask=mask[:, None].expand(-1, k, -1))
    cost = mahalanobis(commands, mu, log_var, mask)
    cost[:, 0] = -INF  # mu wins whenever it is clear
    return Proposal(commands, poses, cost, mask)


def decide(
    proposal: Proposal,
    obstacles: SceneBatch,
    world: WorldConfig,
    cfg: SafetyConfig,
    substeps: int,
    bounds: Tensor | None = None,
) -> Screened:
    """Choose among the candidates by their swept clearance from ``obstacles`` (B scenes).

    Args:
        bounds: optional (B, K, T + 1) lower bounds of the distance at the candidates' poses,
            which let the exact check skip the steps that cannot come close.
    """
    start, mask = proposal.poses[:, 0, 0], proposal.mask
    required = _required(obstacles, start, world.robot_radius + cfg.margin_m)
    distance = _distances(obstacles, proposal.poses, substeps, required, bounds)  # (B, K, T * substeps + 1)
    first = _first_contact(distance, required)  # (B, K)
    first = first.masked_fill(_not_finite(proposal.commands, proposal.poses), 0)  # contact at the start
    clear = first == distance.shape[-1]
    cost = proposal.cost
    chosen = torch.where(clear, cost, torch.full_like(cost, INF)).argmin(-1)  # (B,)
    fallback = ~clear.any(-1)
    rows = torch.arange(len(chosen))
    commands = proposal.commands[rows, chosen] * mask[..., None]
    if fallback.any():
        base = _longest_clear(first, cost)  # (B,)
        chosen = torch.where(fallback, base, chosen)
        stopped = _fallback(
            proposal.commands[rows, base], first[rows, base], start, obstacles, required, world, cfg, substeps, mask
        )
        commands = torch.where(fallback[:, None, None], stopped, commands)
    return Screened(commands, execute(commands, start, world, mask=mask), chosen, clear, fallback, proposal.poses)


def screen(
    mu: Tensor,
    log_var: Tensor,
    start: Tensor,
    obstacles: SceneBatch,
    world: WorldConfig,
    cfg: SafetyConfig,
    substeps: int,
    mask: Tensor | None = None,
) -> Screened:
    """Screen plans (B, T, 3) from ``start`` (B, 3) against ``obstacles`` (B scenes), e.g. the true
    scene for the privileged oracle row.

    Args:
        mask: optional (B, T) 0/1 steps that will be executed (all by default); only
            they are screened.
    """
    return decide(propose(mu, log_var, start, world, cfg, mask), obstacles, world, cfg, substeps)


def _longest_clear(first: Tensor, cost: Tensor) -> Tensor:
    """(B,) the candidate whose first contact comes latest; of those, the most likely."""
    latest = first == first.max(dim=-1, keepdim=True).values
    return torch.where(latest, cost, torch.full_like(cost, INF)).argmin(-1)


def _fallback(
    base: Tensor,
    first: Tensor,
    start: Tensor,
    obstacles: SceneBatch,
    required: Tensor,
    world: WorldConfig,
    cfg: SafetyConfig,
    substeps: int,
    mask: Tensor,
) -> Tensor:
    """Commands (B, T, 3) of the fallback from the base candidates (B, T, 3) and their first contacts (B,)."""
    if cfg.fallback == "slow":
        base = base.clone()
        base[..., 0] *= cfg.slow_scale
        poses = execute(base, start, world, mask=mask)[:, None]  # (B, 1, T + 1, 3)
        first = _first_contact(_distances(obstacles, poses, substeps, required), required)[:, 0]
        first = first.masked_fill(_not_finite(base, poses[:, 0]), 0)
    return _stop_at(base * mask[..., None], first, substeps)


def scan_obstacles(
    scans: np.ndarray, scan_poses: np.ndarray, max_range: float, poses: Tensor, reach: float
) -> tuple[SceneBatch, Tensor]:
    """B point clouds from scans (B, S, R) taken at poses (B, S, 3), as zero-radius circles, and lower
    bounds (B, K, T + 1) of their distance at the candidate poses (B, K, T + 1, 3).

    Only the points within ``reach`` of some candidate pose are kept: a swept point lies
    within half a step of a pose, so with ``reach`` = required clearance + half the longest
    step no point that could decide a contact is dropped.
    """
    circles, bounds = [], []
    for s, p, candidate_poses in zip(scans, scan_poses, poses):
        points = np.unique(scan_points(s, p, max_range), axis=0)  # (P, 2); a still robot scans the same points
        near, bound = _near(points, candidate_poses, reach)
        circles.append(np.concatenate([near, np.zeros((len(near), 1))], axis=1))
        bounds.append(bound)
    empty = [np.zeros((0, 4))] * len(circles)
    return SceneBatch.from_arrays(empty, [np.zeros((0, 5))] * len(circles), circles), torch.stack(bounds)


def _near(points: np.ndarray, poses: Tensor, reach: float) -> tuple[np.ndarray, Tensor]:
    """The points (P, 2) within ``reach`` of some pose (K, T + 1, 3), and a lower bound (K, T + 1)
    of each pose's distance to them (float64 ``cdist``, less a micrometre for its rounding)."""
    xy = poses[..., :2].reshape(-1, 2)
    low, high = xy.min(dim=0).values.numpy() - reach, xy.max(dim=0).values.numpy() + reach
    points = points[np.all((points >= low) & (points <= high), axis=1)]  # the bounding box first: cheap
    if len(points) == 0:
        return points, torch.full(poses.shape[:-1], INF, dtype=poses.dtype)
    distance = torch.cdist(torch.as_tensor(points, dtype=torch.float64), xy.double())  # (P, K * (T + 1))
    bound = distance.min(dim=0).values.reshape(poses.shape[:-1]) - 1e-6
    return points[(distance.min(dim=1).values <= reach).numpy()], bound.to(poses.dtype)


def filter_plan(
    mu: Tensor,
    log_var: Tensor,
    start: Tensor,
    scans: np.ndarray,
    scan_poses: np.ndarray,
    world: WorldConfig,
    max_range: float,
    cfg: SafetyConfig,
    substeps: int,
    mask: Tensor | None = None,
) -> Screened:
    """Screen plans (B, T, 3) against the robot's own LiDAR: the latest ``cfg.scans`` of ``scans``
    (B, S, R), normalised, taken at ``scan_poses`` (B, S, 3), the last of them at ``start`` (B, 3)."""
    proposal = propose(mu, log_var, start, world, cfg, mask)
    latest = slice(-cfg.scans, None)
    reach = world.robot_radius + cfg.margin_m + 0.5 * world.v_max * world.dt + 1e-3
    obstacles, bounds = scan_obstacles(
        np.asarray(scans)[:, latest], np.asarray(scan_poses)[:, latest], max_range, proposal.poses, reach
    )
    return decide(proposal, obstacles, world, cfg, substeps, bounds)
