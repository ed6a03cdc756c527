"""Where the perception-dependent plans go wrong, from an evaluated split's ``eval/<split>.npz``.

    python benchmarks/perception_diagnosis.py [--split val] [--eval eval]

Prints two tables (choose on ``val``; ``test`` is for reporting):

* **go_around: one side, the other, or between.** Where the expert passes the obstacle (the
  scene's last circle) on one side, does the executed plan pass on the same side, the other,
  or through the middle (its lateral offset at the obstacle under the obstacle's radius plus
  the robot's)? A Gaussian head trained on demonstrations that go left in some scenes and
  right in similar ones averages them into the middle.
* **Error growth along the path, per perception category.** The median distance between the
  executed plan's pose and the expert's at a quarter, half, three quarters and the end of the
  expert's steps, and the median heading error after the first five steps. An error that is
  small early and grows steadily is open-loop drift (a heading slightly off, integrated);
  one that is large from the first steps is a wrong plan.
* **Where the final pose misses.** The executed plan's final position against the expert's,
  split along the expert's final heading (``along``: positive beyond the expert's end, a plan
  that drove too far) and across it (``across``: where a turn came early or late, or the path
  was beside the expert's), with the heading error, per category; and the share of experts cut
  off by the 50-step horizon (their end is where the expert was at step 50, not a place in the
  scene).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

ROBOT_RADIUS = 0.2  # m, world.robot_radius of the committed params
PERCEPTION = ("approach", "follow_corridor", "go_around", "take_opening")


def _lateral(start: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Left-of-start offsets (N,) of points (N, 2), and their distances ahead, as (ahead, left) (N, 2)."""
    c, s = math.cos(start[2]), math.sin(start[2])
    d = xy - start[:2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def _side_at_obstacle(start: np.ndarray, poses: np.ndarray, obstacle: np.ndarray) -> float:
    """The path's left offset from the obstacle's centre where it is level with it (m)."""
    path, centre = _lateral(start, poses[:, :2]), _lateral(start, obstacle[None, :2])[0]
    return float(path[np.argmin(np.abs(path[:, 0] - centre[0])), 1] - centre[1])


def go_around_sides(z: dict) -> dict[str, float]:
    rows = np.flatnonzero(z["category"] == "go_around")
    counts = {"same side": 0, "other side": 0, "between (through the obstacle)": 0}
    offsets = []
    for i in rows:
        obstacle = np.asarray(json.loads(str(z["scene"][i]))["circles"][-1], dtype=np.float64)
        start = z["expert_poses"][i][0].astype(np.float64)
        expert = _side_at_obstacle(start, z["expert_poses"][i].astype(np.float64), obstacle)
        model = _side_at_obstacle(start, z["pred_poses"][i].astype(np.float64), obstacle)
        offsets.append(model)
        if abs(model) < obstacle[2] + ROBOT_RADIUS:
            counts["between (through the obstacle)"] += 1
        elif np.sign(model) == np.sign(expert):
            counts["same side"] += 1
        else:
            counts["other side"] += 1
    out = {k: 100.0 * v / max(len(rows), 1) for k, v in counts.items()}
    out["median |offset| at the obstacle (m)"] = float(np.median(np.abs(offsets))) if offsets else float("nan")
    out["n"] = len(rows)
    return out


def error_growth(z: dict, category: str) -> list[float]:
    """Median position error (cm) at 1/4, 1/2, 3/4 and all of the expert's steps, and the median
    heading error (deg) after 5 steps."""
    rows = np.flatnonzero(z["category"] == category)
    at = {f: [] for f in (0.25, 0.5, 0.75, 1.0)}
    heading = []
    for i in rows:
        steps = int(round(float(z["mask"][i].sum())))
        for f in at:
            t = max(1, int(round(f * steps)))
            at[f].append(100 * np.linalg.norm(z["pred_poses"][i][t, :2] - z["expert_poses"][i][t, :2]))
        t = min(5, steps)
        diff = z["pred_poses"][i][t, 2] - z["expert_poses"][i][t, 2]
        heading.append(abs(math.degrees(math.atan2(math.sin(diff), math.cos(diff)))))
    return [float(np.median(v)) for v in at.values()] + [float(np.median(heading))]


def final_miss(z: dict, category: str) -> dict[str, float]:
    """Pose success %, the cut-off experts %, and the medians (cm, deg) of the final pose's signed
    and absolute along-track error, its absolute cross-track error and its heading error."""
    rows = np.flatnonzero(z["category"] == category)
    expert, plan = z["expert_poses"][rows, -1].astype(np.float64), z["pred_poses"][rows, -1].astype(np.float64)
    d = plan[:, :2] - expert[:, :2]  # (n, 2) world frame
    c, s = np.cos(expert[:, 2]), np.sin(expert[:, 2])
    along, across = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return {
        "pose success %": 100.0 * float(np.mean(z["pose_success"][rows])),
        "experts cut off at 50 steps %": 100.0 * float(np.mean(z["mask"][rows, -1] > 0)),
        "along, cm": 100.0 * float(np.median(along)),
        "|along|, cm": 100.0 * float(np.median(np.abs(along))),
        "|across|, cm": 100.0 * float(np.median(np.abs(across))),
        "heading, deg": float(np.median(z["heading_error_deg"][rows])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="val")
    parser.add_argument("--eval", type=Path, default=Path("eval"))
    args = parser.parse_args()
    z = dict(np.load(args.eval / f"{args.split}.npz", allow_pickle=True))
    sides = go_around_sides(z)
    print(f"go_around on {args.split} (n = {sides.pop('n')}), where the executed plan passes the obstacle:")
    print("| " + " | ".join(sides) + " |")
    print("|" + "---|" * len(sides))
    print("| " + " | ".join(f"{v:.1f}" if "offset" not in k else f"{v:.2f}" for k, v in sides.items()) + " |")
    print()
    header = ["category", "n", "1/4 of the steps, cm", "1/2, cm", "3/4, cm", "end, cm", "heading after 5 steps, deg"]
    print(f"Median error of the executed plan against the expert on {args.split}:")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for category in PERCEPTION:
        n = int(np.sum(z["category"] == category))
        print("| " + " | ".join([category, str(n), *(f"{v:.1f}" for v in error_growth(z, category))]) + " |")
    print()
    print(f"Median miss of the executed plan's final pose on {args.split}, in the expert's final frame:")
    misses = {category: final_miss(z, category) for category in PERCEPTION}
    header = ["category", *next(iter(misses.values()))]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for category, miss in misses.items():
        print("| " + " | ".join([category, *(f"{v:+.1f}" if k == "along, cm" else f"{v:.1f}" for k, v in miss.items())]) + " |")


if __name__ == "__main__":
    main()
