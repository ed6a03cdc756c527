"""The safety filter as the evaluator applies it: a *guard* screens a batch of plans.

A guard takes the dataset rows of the batch, the plans (B, T, 3), the start poses
(B, 3), the robot's scans (B, S, R) and the poses they were taken at (B, S, 3), and
the steps that will be executed (B, T), and returns the filter's ``Screened``
decision. The LiDAR guard sees only the scans; the oracle guard ignores them and
screens against the true scene of each row: privileged, it shows what better
perception could reach.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np
from torch import Tensor

from zstl.config import WorldConfig, LidarConfig, SafetyConfig
from zstl.sim.stored import scene_batch
from zstl.inference.safety import Screened, filter_plan, screen

Guard = Callable[[np.ndarray, Tensor, Tensor, Tensor, np.ndarray, np.ndarray, Tensor], Screened]


def lidar_guard(world: WorldConfig, lidar: LidarConfig, cfg: SafetyConfig, substeps: int) -> Guard:
    """The deployable filter: screens against the latest scans only."""

    def guard(
        rows: np.ndarray, mu: Tensor, log_var: Tensor, start: Tensor, scans: np.ndarray, poses: np.ndarray, mask: Tensor
    ) -> Screened:
        return filter_plan(mu, log_var, start, scans, poses, world, lidar.max_range, cfg, substeps, mask)

    return guard


def oracle_guard(data: Mapping[str, Any], world: WorldConfig, cfg: SafetyConfig, substeps: int) -> Guard:
    """The privileged filter: screens against the true scenes of ``data``'s rows."""

    def guard(
        rows: np.ndarray, mu: Tensor, log_var: Tensor, start: Tensor, scans: np.ndarray, poses: np.ndarray, mask: Tensor
    ) -> Screened:
        return screen(mu, log_var, start, scene_batch(data, rows), world, cfg, substeps, mask)

    return guard
