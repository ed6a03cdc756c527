"""Hand-written paraphrases that no template produces, planned on the first val scenes.

    python benchmarks/paraphrases.py [--checkpoint models/trajectory] [--scenes 3]

Prints, for each instruction, the heading change (degrees, left positive) and the
forward displacement (m, in the start frame) where the executed plan ends (executed
as ``zstl predict`` executes it, with no length given), and the step it stands still
from, beside what the words ask for. The planner never saw these phrasings; they are a
check by eye, not a set to tune on.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch

from zstl.inference import policy
from zstl.models.checkpoint import load_model
from zstl.data.reader import load
from zstl.sim.execution import execute_plan, stop_steps

# instruction, heading change (deg), forward displacement (m; None: not fixed)
CASES = (
    ("spin to the left by ninety degrees", 90, 0.0),
    ("make a quarter turn to your right", -90, 0.0),
    ("rotate clockwise forty five degrees", -45, 0.0),
    ("turn one hundred thirty five degrees left", 135, 0.0),
    ("please drive straight ahead for two meters", 0, 2.0),
    ("move back by one meter", 0, -1.0),
    ("go three meters forwards", 0, 3.0),
    ("don't move at all", 0, 0.0),
    ("head forward 1 m and then make a left", 90, None),
    ("turn yourself around", 180, 0.0),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=Path("models/trajectory"))
    parser.add_argument("--data", type=Path, default=Path("data/split/val"))
    parser.add_argument("--scenes", type=int, default=3)
    args = parser.parse_args()
    model, params = load_model(args.checkpoint, "trajectory")
    data, world = load(args.data), params.world
    planner = policy.model_policy(model)
    rows = np.arange(args.scenes)
    stored = policy.stored_observation(data, rows, params.lidar.context)
    for text, heading, forward in CASES:
        obs = policy.Observation(stored.rows, stored.steps, [text] * len(rows), stored.depth, stored.lidar)
        plan = planner(obs)
        commands, poses = execute_plan(plan, torch.zeros(len(rows), 3, dtype=plan.mu.dtype), world)
        end, stops = poses[:, -1], stop_steps(commands, params.evaluate.stop_speed)
        got_heading = ", ".join(f"{math.degrees(h):+.0f}" for h in end[:, 2].tolist())
        got_forward = ", ".join(f"{x:+.2f}" for x in end[:, 0].tolist())
        got_stop = ", ".join(str(int(s)) for s in stops)
        wanted = f"{heading:+d} deg" + ("" if forward is None else f", {forward:+.2f} m")
        print(f"{text:44s} asks {wanted:18s} ends at {got_heading} deg, {got_forward} m; still from step {got_stop}")


if __name__ == "__main__":
    main()
