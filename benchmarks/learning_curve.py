"""The learning curve: one real ``dvc exp run`` per dataset size, then the table of their val metrics.

    dvc repro                                            # the committed size: the `workspace` row
    python benchmarks/learning_curve.py run [ROW ...]    # queue the other rows and run them one at a time
    python benchmarks/learning_curve.py table            # print the Markdown table of what ran

Each row is the committed ``params.yaml`` with ``world.num_samples`` set to the row's size,
the epochs of both training stages set to what the 20-minute ``dvc repro`` budget allows at
that size, and a precision (``ROWS``), queued as ``dvc exp run --queue -n <row> -S ...`` and
run by ``dvc queue start`` in a temporary copy of the repository, on all cores. The
zero-shot sets keep their committed sizes, so every row generates, trains and evaluates in full.

``table`` reads each experiment's evaluate ``summary.json`` and train times from MLflow
(``benchmarks/ablation.py``'s readers): val pose success with its 95% interval, overall and per
category, and the minutes of train-embedding and train-trajectory. The size is chosen on val;
test is not shown.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ablation import REPO, _latest_run, _succeeded, _summary, queue_and_run

from zstl.config import load_params
from zstl.tracking.runs import WORKSPACE


@dataclass(frozen=True)
class Row:
    """One point of the curve: the main set's size, both stages' epochs (and embedding warm-up), precision."""

    size: int
    embedding_epochs: int
    embedding_warmup: int
    trajectory_epochs: int
    precision: str = "auto"

    def overrides(self) -> dict[str, str]:
        return {
            "world.num_samples": str(self.size),
            "embedding.epochs": str(self.embedding_epochs),
            "embedding.warmup_epochs": str(self.embedding_warmup),
            "trajectory.epochs": str(self.trajectory_epochs),
            "embedding.precision": self.precision,
            "trajectory.precision": self.precision,
        }


def committed(path: Path = REPO / "params.yaml") -> Row:
    """The committed params.yaml's point of the curve (what `dvc repro` runs)."""
    params = load_params(path)
    e, t = params.embedding, params.trajectory
    precision = e.precision if e.precision == t.precision else f"{e.precision} / {t.precision}"
    return Row(params.world.num_samples, e.epochs, e.warmup_epochs, t.epochs, precision)


# At each size, the epochs that keep the training stages near the committed config's minutes.
# "workspace" is the committed params.yaml (`dvc repro`); the fp32 row is the 1,100 row in float32.
ROWS: dict[str, Row] = {
    "lc-1100": Row(1100, 6, 5, 40),
    "lc-2500": Row(2500, 3, 2, 18),
    "workspace": committed(),
    "lc-5000": Row(5000, 2, 1, 9),
    "lc-1100-fp32": Row(1100, 6, 5, 40, precision="fp32"),
}


def _minutes(name: str, stage: str, key: str) -> float | None:
    """Minutes of the latest ``stage`` run tagged ``name``: the sum of its per-epoch ``key``."""
    found = _latest_run(name, stage)
    if found is None:
        return None
    client, run = found
    return sum(m.value for m in client.get_metric_history(run.info.run_id, key)) / 60.0


def _rate(metrics: dict[str, Any], key: str = "pose_success_pct") -> str:
    value, interval = metrics.get(key), metrics.get(f"{key}_ci95")
    if value is None:
        return "-"
    return f"{value:.1f}" if not interval else f"{value:.1f} [{interval[0]:.1f}, {interval[1]:.1f}]"


def table() -> str:
    done = _succeeded()
    lines, categories = [], None
    for name, row in ROWS.items():
        summary = _summary(name) if name == "workspace" or name in done else None
        if not summary:
            continue
        val = summary["trajectory"]["model"]["val"]
        categories = categories or sorted(val["per_category"])
        tag = WORKSPACE if name == "workspace" else name  # the workspace's runs are tagged with its name
        minutes = (_minutes(tag, "train-embedding", "embedding/seconds"), _minutes(tag, "train-trajectory", "trajectory/seconds"))
        cells = [
            name,
            f"{row.size:,}",
            f"{row.embedding_epochs} + {row.trajectory_epochs}",
            row.precision,
            str(val["overall"].get("n", "-")),
            _rate(val["overall"]),
            *(_rate(val["per_category"].get(c, {})) for c in categories),
            *("-" if m is None else f"{m:.1f}" for m in minutes),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    header = [
        "row", "num_samples", "epochs (embedding + trajectory)", "precision", "val n", "val pose %",
        *(categories or []), "train-embedding min", "train-trajectory min",
    ]
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *lines])


def main(argv: list[str]) -> None:
    if not argv or argv[0] not in ("run", "table"):
        sys.exit("usage: python benchmarks/learning_curve.py run [ROW ...] | table")
    if argv[0] == "run":
        names = argv[1:] or [n for n in ROWS if n != "workspace"]
        unknown = [n for n in names if n not in ROWS or n == "workspace"]
        if unknown:
            sys.exit(f"error: unknown rows {unknown}; rows are {[n for n in ROWS if n != 'workspace']} (workspace: dvc repro)")
        queue_and_run({n: ROWS[n].overrides() for n in names}, jobs=1)
    print(table())


if __name__ == "__main__":
    main(sys.argv[1:])
