"""The perception-dependent tasks' changes: one real ``dvc exp run`` per row, then their table.

    python benchmarks/perception.py run [ROW ...]    # queue the rows and run them one at a time
    python benchmarks/perception.py table            # print the Markdown table of what ran

Each row is the committed ``params.yaml`` with the ``-S`` overrides of ``ROWS``, queued as
``dvc exp run --queue -n <row>``. ``REFERENCE`` is the experiment of the committed params
before these changes. Rows are chosen on ``val``: the table shows each row's val pose
success over all categories with its paired difference from the reference on the same
samples, and per perception category val pose and intent success (pose / intent, %). Test
and closed loop (200 test samples) are reported beside them and never used to choose.
"""

from __future__ import annotations

import sys
from typing import Any

from ablation import _outcomes, _succeeded, _summary, paired_cells, rows_main
from learning_curve import _minutes, _rate

REFERENCE = "lang-numerals"  # the committed params before text noise: what the rows change
PERCEPTION = ("approach", "follow_corridor", "go_around", "take_opening")
ROWS: dict[str, dict[str, str]] = {
    REFERENCE: {"trajectory.text_noise": "0.0", "trajectory.epochs": "12"},
    # the committed config retrained on the same data with other draws: the spread of a retraining
    "seed-1": {"trajectory.text_noise": "0.0", "trajectory.seed": "1", "trajectory.epochs": "12"},
    # has it converged? 20 trajectory epochs instead of 12
    "perc-epochs20": {"trajectory.text_noise": "0.0", "trajectory.epochs": "20"},
    # finer LiDAR sectors: 32 of 11.25 degrees instead of 8 of 45 (each scan's token keeps where things are)
    "perc-sectors32": {"trajectory.text_noise": "0.0", "trajectory.epochs": "12", "lidar.sectors": "32"},
    # text noise (chosen in benchmarks/language.py), 12 epochs
    "lang-numerals-noise": {"trajectory.text_noise": "0.3", "trajectory.epochs": "12"},
    # text noise and the most trajectory epochs the 20-minute `dvc repro` budget allows
    "noise-epochs16": {"trajectory.text_noise": "0.3", "trajectory.epochs": "16"},
    # the committed config with mid-task views of the perception tasks (training/mid_task.py):
    # half the time a perception sample is seen from part-way along its expert's path
    "mid-task": {"trajectory.text_noise": "0.3", "trajectory.epochs": "16", "trajectory.mid_task": "0.5"},
    "mid-task-0.3": {"trajectory.text_noise": "0.3", "trajectory.epochs": "16", "trajectory.mid_task": "0.3"},
    # mid-task views and finer LiDAR sectors: past the obstacle, only the LiDAR still sees it
    "mid-task-sectors32": {"trajectory.text_noise": "0.3", "trajectory.epochs": "16", "trajectory.mid_task": "0.5", "lidar.sectors": "32"},
}


def _cell(metrics: dict[str, Any]) -> str:
    pose, intent = metrics.get("pose_success_pct"), metrics.get("intent_success_pct")
    return "-" if pose is None else f"{pose:.1f} / {'-' if intent is None else f'{intent:.1f}'}"


HEADER = (
    "row", "changes", "val pose %", f"val vs {REFERENCE}, pts [95%]", "McNemar p", "val perception pose / intent %",
    *(f"val {c}" for c in PERCEPTION), "test perception pose / intent %", "closed loop test perception pose / intent %",
    "test collision-free %", "train-trajectory min",
)  # fmt: skip


def table() -> str:
    done = _succeeded()
    reference = _outcomes(REFERENCE, "val") if REFERENCE in done else None
    lines = []
    for name, overrides in ROWS.items():
        summary = _summary(name) if name in done else None
        if not summary:
            continue
        model = summary["trajectory"]["model"]
        minutes = _minutes(name, "train-trajectory", "trajectory/seconds")
        cells = [
            name,
            ", ".join(f"{k}={v}" for k, v in overrides.items()),
            _rate(model["val"]["overall"]),
            *paired_cells(_outcomes(name, "val"), reference),
            _cell(model["val"]["perception"]),
            *(_cell(model["val"]["per_category"][c]) for c in PERCEPTION),
            _cell(model["test"]["perception"]),
            _cell(summary["closed_loop"]["model"]["perception"]),
            f"{model['test']['overall']['collision_free_pct']:.1f}",
            "-" if minutes is None else f"{minutes:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER), *lines])


def main(argv: list[str]) -> None:
    rows_main(argv, "perception.py", ROWS, table)


if __name__ == "__main__":
    main(sys.argv[1:])
