"""The report's Markdown tables, and its result rows in the order and under the names it shows them."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from zstl.schema.names import BLIND, EXPERT, FUTURE_MODEL, MASKED_SUFFIX, MODEL, MODEL_ORACLE, MODEL_SAFETY, ROWS


def cell(value: Any, digits: int = 2) -> str:
    """A table cell: floats to ``digits`` decimals, None and non-finite values as ``-``."""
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
    """One table line of ``TRAJECTORY_COLUMNS`` per named result."""
    return table(
        ["", *(c[1] for c in TRAJECTORY_COLUMNS)],
        [[name, *(m.get(k) for k, _ in TRAJECTORY_COLUMNS)] for name, m in named.items()],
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
