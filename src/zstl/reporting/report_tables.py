"""The report's Markdown tables, and its result rows in the order and under the names it shows them.

A rate that evaluate gave a 95% interval (``<name>_ci95`` beside ``<name>``) shows it in its
cell, ``65.5 [61.6, 69.2]``: the rate and the interval's ends in percent, one decimal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from zstl.schema.names import BLIND, CI95, EXPERT, FUTURE_MODEL, MASKED_SUFFIX, MODEL, MODEL_ORACLE, MODEL_SAFETY, ROWS




@dataclass(frozen=True)
class WithInterval:
    """A rate in percent and its 95% interval ``(low, high)``, as one cell."""

    value: float
    interval: Sequence[float]

    def __str__(self) -> str:
        low, high = self.interval
        return f"{self.value:.1f} [{low:.1f}, {high:.1f}]"


def metric(metrics: Mapping[str, Any], key: str) -> Any:
    """``metrics[key]`` (None where absent) with its 95% interval where ``metrics`` holds one."""
    value, interval = metrics.get(key), metrics.get(f"{key}{CI95}")
    return value if value is None or interval is None else WithInterval(value, interval)


def cell(value: Any, digits: int = 2) -> str:
    """A table cell: floats to ``digits`` decimals, a rate with its interval as ``65.5 [61.6, 69.2]``,
    None and non-finite values as ``-``."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


TRAJECTORY_COLUMNS = (
    ("n", "n"),
    ("fpe_cm", "FPE cm"),
    ("fpe_cm_median", "FPE median cm"),
    ("mpe_cm", "MPE cm"),
    ("heading_error_deg", "heading error deg"),
    ("collision_free_pct", "collision-free %"),
    ("pose_success_pct", "pose success %"),
    ("success_pct", "success %"),
    ("vel_mse", "vel MSE"),
    ("vel_mae", "vel MAE"),
    ("nll", "NLL"),
    ("within_1sigma_pct", "in 1 sigma %"),
    ("within_2sigma_pct", "in 2 sigma %"),
    ("stop_on_time_pct", "stop on time %"),
    ("stopped_pct", "stopped %"),
    ("overshoot_cm_median", "overshoot median cm"),
    ("overshoot_deg_median", "overshoot median deg"),
)


def metric_rows(named: Mapping[str, Mapping[str, float]]) -> str:
    """One table line of ``TRAJECTORY_COLUMNS`` per named result, rates with their intervals."""
    return table(
        ["", *(c[1] for c in TRAJECTORY_COLUMNS)],
        [[name, *(metric(m, k) for k, _ in TRAJECTORY_COLUMNS)] for name, m in named.items()],
    )


def _rank(row: str) -> tuple[int, int]:
    """Rows in the order of ``ROWS``, each protocol-masked row after all the rows with no label."""
    masked = row.endswith(MASKED_SUFFIX)
    base = row[: -len(MASKED_SUFFIX)] if masked else row
    return int(masked), ROWS.index(base) if base in ROWS else len(ROWS)


def ordered_rows(trajectory: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """Rows in the order model, future model, blind, expert, then the paper's masked protocol's
    (the summary's keys are sorted)."""
    return sorted(trajectory.items(), key=lambda item: _rank(item[0]))


def row_label(row: str, meta: Mapping[str, Any]) -> str:
    """The name the report gives a result row."""
    if row.endswith(MASKED_SUFFIX):
        return f"{row_label(row[: -len(MASKED_SUFFIX)], meta)}, the paper's masked protocol (told the expert's length)"
    return {
        MODEL: f"ours: model (lidar {meta.get('model_lidar_context', '?')})",
        FUTURE_MODEL: "ours: model (lidar future, the paper's protocol)",
        EXPERT: "expert (evaluator check)",
        BLIND: "blind baseline (category + params mean)",
        MODEL_SAFETY: "ours: model + LiDAR safety filter",
        MODEL_ORACLE: "model + filter on the true scene (privileged)",
    }.get(row, row)
