"""Which side of ``go_around``'s obstacle each candidate of a mixture planner passes, and which one runs.

    python benchmarks/mixture_sides.py [--checkpoint models/trajectory] [--split val] [--eval eval]

For every ``go_around`` sample of the split, each candidate plan of the mixture head
(``trajectory.modes`` > 1) is rolled out from the start pose over the whole horizon, and its
side is where it is level with the obstacle (the scene's last circle): left or right of the
obstacle's centre, as ``perception_diagnosis.py`` measures the executed plan. Prints, per
candidate, how many samples execute it (the highest score) and how often it passes on the
left, beside the expert's share of left passes; then pose success (the final position within
10 cm and the heading within 10 degrees of the expert's, at the executed plan's stop step from
``<eval>/<split>.npz``) of the executed candidate and, as a ceiling that no planner reads, of
the candidate on the expert's side. The score's cross-entropy in the training log says
whether the scores learned anything: ln 2 = 0.693 is chance for two candidates.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch

from zstl.data.reader import load
from zstl.inference.policy import model_batch, stored_observation
from zstl.models.checkpoint import load_model
from zstl.schema import keys
from zstl.sim.kinematics import rollout

POSE_CM, HEADING_DEG = 10.0, 10.0


def _left_of_obstacle(start: np.ndarray, poses: np.ndarray, obstacle: np.ndarray) -> bool:
    """Whether ``poses`` (T + 1, 3) pass left of ``obstacle`` (2,) where level with it, seen from ``start`` (3,)."""
    c, s = math.cos(start[2]), math.sin(start[2])
    d, o = poses[:, :2] - start[:2], obstacle - start[:2]
    ahead, left = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return bool(left[np.argmin(np.abs(ahead - (c * o[0] + s * o[1])))] > -s * o[0] + c * o[1])


def _pose_ok(final: np.ndarray, target: np.ndarray) -> bool:
    heading = math.degrees(abs(math.atan2(math.sin(final[2] - target[2]), math.cos(final[2] - target[2]))))
    return 100.0 * float(np.linalg.norm(final[:2] - target[:2])) <= POSE_CM and heading <= HEADING_DEG


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=Path("models/trajectory"))
    parser.add_argument("--split", default="val", choices=["val", "test"])
    parser.add_argument("--eval", type=Path, default=Path("eval"))
    args = parser.parse_args()
    model, params = load_model(args.checkpoint, "trajectory")
    model.eval()
    data = load(Path("data/split") / args.split)
    rows = np.flatnonzero(np.asarray(data[keys.CATEGORY]) == "go_around")
    batch = model_batch(stored_observation(data, rows, params.lidar.context))
    batch |= {"actions": torch.zeros(len(rows), keys.HORIZON, 3), "mask": torch.ones(len(rows), keys.HORIZON)}
    with torch.inference_mode():
        mixture = model(batch).get("mixture")
    if mixture is None:
        raise SystemExit("error: this planner has no mixture head (trajectory.modes: 1)")
    z = np.load(args.eval / f"{args.split}.npz")
    stop_of = dict(zip(z["sample_id"].tolist(), z["stop_step"].astype(int).tolist()))
    w, modes = params.world, mixture.mu.shape[1]
    chosen = mixture.logits.argmax(dim=1).numpy()
    left = np.zeros((len(rows), modes), dtype=bool)
    expert_left, executed_ok, expert_side_ok = [], [], []
    for j, i in enumerate(rows):
        start = np.asarray(data[keys.START][i], dtype=np.float64)
        obstacle = np.asarray(data[keys.CIRCLES][i], dtype=np.float64).reshape(-1, 3)[-1, :2]
        expert = np.asarray(data[keys.EXPERT_POSES][i], dtype=np.float64).reshape(keys.HORIZON + 1, 3)
        steps = int(round(float(np.sum(data[keys.MASK][i]))))
        plans = rollout(mixture.mu[j].double(), torch.tensor(start).expand(modes, 3), dt=w.dt, v_max=w.v_max, w_max=w.w_max).numpy()
        left[j] = [_left_of_obstacle(start, plan, obstacle) for plan in plans]  # (K,)
        expert_left.append(_left_of_obstacle(start, expert[: steps + 1], obstacle))
        stop = stop_of[data[keys.SAMPLE_ID][i]]
        executed_ok.append(_pose_ok(plans[chosen[j], stop], expert[steps]))
        same = np.flatnonzero(left[j] == expert_left[-1])
        expert_side_ok.append(bool(len(same)) and _pose_ok(plans[same[0], stop], expert[steps]))
    print(f"go_around on {args.split} (n = {len(rows)}); the expert passes left in {100 * np.mean(expert_left):.1f}%")
    print("| candidate | executed (highest score) | passes left % |\n|---|---|---|")
    for k in range(modes):
        print(f"| {k} | {int(np.sum(chosen == k))} | {100 * np.mean(left[:, k]):.1f} |")
    print(f"\npose success, executed candidate: {100 * np.mean(executed_ok):.1f}%; "
          f"the candidate on the expert's side (a ceiling): {100 * np.mean(expert_side_ok):.1f}%")


if __name__ == "__main__":
    main()
