"""The sections of evaluation and serving: ``evaluate``, ``plot``, ``safety`` and ``predict``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from zstl.config.fields import Bound, Count, NonNegative, NonNegativeInt, Positive, Seed, Upto
from zstl.schema import keys


@dataclass(frozen=True)
class EvaluateConfig:
    """Evaluation.

    Args:
        success_threshold_cm: final position error below which a plan succeeds (10).
        heading_threshold_deg: pose success also needs the final heading error below this (10).
        replan_every: closed loop executes this many steps before observing again.
        replan_horizon: where a replanned task ends in closed loop: ``receding``, at the stop
            step of the plan made last; ``shrinking``, at the first plan's stop step (or a
            later plan's, where it comes first), so that a replan plans the rest of the
            task and cannot extend it.
        max_steps: closed loop's step budget: it replans until the planner stops (a plan
            whose stop step falls within the steps about to be executed) or this many
            steps are executed. At least ``world.horizon``.
        stop_speed: a step stands still when its |v| and |omega| (normalised) are both
            below this: the stop step of executed commands is the step after their last
            moving one.
        stopped_steps: a plan has *stopped* when its last this many executed steps stand still.
        stop_tolerance_steps: a stop step within this many steps of the expert's counts as on time.
        closed_loop_samples: closed loop runs on this many test samples, evenly
            spaced through the split (all of them when it has fewer); 0 skips it.
        latency_runs: batch-1 forward passes timed for the latency figures.
        batch_size: evaluation batch size.
    """

    success_threshold_cm: Positive = 10.0
    heading_threshold_deg: Annotated[float, Bound(ge=0.0, le=180.0)] = 10.0
    replan_every: Count = 10
    replan_horizon: Literal["receding", "shrinking"] = "shrinking"
    max_steps: Upto(10_000, keys.HORIZON) = 100
    stop_speed: Annotated[float, Bound(gt=0.0, le=1.0)] = 0.05
    stopped_steps: Annotated[int, Bound(ge=1, le=keys.HORIZON)] = 5
    stop_tolerance_steps: NonNegativeInt = 2
    closed_loop_samples: Upto(1_000_000, 0) = 200
    latency_runs: Upto(10_000) = 50
    batch_size: Upto(4_096) = 64


@dataclass(frozen=True)
class PlotConfig:
    """Figures and report."""

    dpi: Annotated[int, Bound(ge=30)] = 110
    gallery_per_category: Count = 3


@dataclass(frozen=True)
class SafetyConfig:
    """The LiDAR-only safety filter over the planner's Gaussian plans (``zstl.inference.safety``).

    Args:
        enabled: ``zstl predict`` screens its plan by default (``--safety`` overrides);
            evaluate always reports the model with and without the filter.
        samples: K candidates per plan: mu and K - 1 draws from N(mu, sigma^2).
        margin_m: clearance kept beyond ``world.robot_radius`` from every LiDAR point.
        fallback: when no candidate is clear: ``stop`` at the last clear step, or
            ``slow`` (speed scaled by ``slow_scale``, then stopped if still not clear).
        slow_scale: speed factor of the ``slow`` fallback.
        correlation: step-to-step correlation of the candidates' noise (smooth, drivable).
        scans: the latest scans whose points are screened against.
        seed: seed of the candidates' noise.
    """

    enabled: bool = True
    samples: Upto(4_096) = 32
    margin_m: NonNegative = 0.05
    fallback: Literal["stop", "slow"] = "stop"
    slow_scale: Annotated[float, Bound(gt=0.0, le=1.0)] = 0.5
    correlation: Annotated[float, Bound(ge=0.0, lt=1.0)] = 0.9
    scans: Annotated[int, Bound(ge=1, le=keys.NUM_SCANS)] = 3
    seed: Seed = 0


@dataclass(frozen=True)
class PredictConfig:
    """Limits on what ``zstl predict`` accepts, checked before the model loads.

    Args:
        max_primitives: segments, walls, boxes and circles of a scene, together.
        max_instruction_chars: characters of an instruction.
    """

    max_primitives: Upto(100_000) = 500
    max_instruction_chars: Upto(100_000) = 300
