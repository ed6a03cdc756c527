"""One sample's executed plan (``Planned``) and the dict that ``zstl predict`` prints of it (``summary``).

The plan is executed as the evaluator executes it (``zstl.sim.execution``): its own steps,
all 50 or up to the stop head's step, never a given length.

Output (stdout)::

    {"instruction": str, "source": str, "start": [x, y, theta],
     "mu": [[v, 0, omega]] * 50, "sigma": [[.., .., ..]] * 50,   the full plan, normalised commands
     "plan_steps": int,                                         the steps the plan runs (its stop head's, else 50)
     "commands": [[v, 0, omega]] * 50,                          what is executed: mu clamped, or the filter's
                                                                choice, zero from the plan's end on
     "poses": [[x, y, theta]] * 51,                             execute(commands) from start
     "stop_step": int, "final_pose": [x, y, theta],             the robot stands still from this step on
     "stopped": bool,                                           its last evaluate.stopped_steps steps stand still
     "min_clearance_m": float, "collision_free": bool,          against the scene's true geometry
     "filtered": bool, "candidates_clear": int, "fallback": bool}   the filter's decision (false, 0, false when off)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from zstl.config import Params
from zstl.inference.safety import Screened
from zstl.sim.execution import Plan, stop_steps, stopped
from zstl.sim.geometry import collision_free, path_clearance


@dataclass(frozen=True)
class Planned:
    """One sample's plan and what was executed from its start (a batch of one)."""

    plan: Plan  # mu, log_var (1, T, 3) normalised commands; stop (1,): the steps the plan runs
    start: torch.Tensor  # (1, 3) float64
    commands: torch.Tensor  # (1, T, 3): mu clamped, or the filter's choice, zero from the plan's stop
    poses: torch.Tensor  # (1, T + 1, 3): execute(commands) from start
    screened: Screened | None  # None when the filter is off

    def stop_step(self, stop_speed: float) -> int:
        """The step from which the executed commands stand still (``execution.stop_steps``)."""
        return int(stop_steps(self.commands, stop_speed)[0])


def summary(text: str, sample: dict[str, Any], planned: Planned, params: Params) -> dict[str, Any]:
    """The plan as ``zstl predict`` prints it (see the module docstring), rounded to 5 decimals."""
    clearance = path_clearance(planned.poses, sample["scene"].batch, params.world.collision_substeps)
    screened, cfg = planned.screened, params.evaluate
    stop = planned.stop_step(cfg.stop_speed)
    return {
        "instruction": text,
        "source": sample["source"],
        "start": np.round(sample["start"], 5).tolist(),
        "mu": np.round(planned.plan.mu[0].numpy(), 5).tolist(),
        "sigma": np.round(torch.exp(0.5 * planned.plan.log_var[0]).numpy(), 5).tolist(),
        "plan_steps": int(planned.plan.stop[0]),
        "commands": np.round(planned.commands[0].numpy(), 5).tolist(),
        "poses": np.round(planned.poses[0].numpy(), 5).tolist(),
        "stop_step": stop,
        "final_pose": np.round(planned.poses[0, -1].numpy(), 5).tolist(),
        "stopped": bool(stopped(planned.commands, cfg.stop_speed, cfg.stopped_steps)[0]),
        "min_clearance_m": round(float(clearance[0]), 5),
        "collision_free": bool(collision_free(clearance, params.world.robot_radius)[0]),
        "filtered": bool(screened.filtered[0]) if screened is not None else False,
        "candidates_clear": int(screened.clear[0].sum()) if screened is not None else 0,
        "fallback": bool(screened.fallback[0]) if screened is not None else False,
    }
