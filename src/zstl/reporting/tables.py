"""The plot stage's per-category CSV: evaluate's per-category test metrics in long format, each rate's
95% interval beside it as ``<rate>_ci95_low`` and ``<rate>_ci95_high`` (where evaluate gave one)."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import pandas as pd

from zstl.schema.names import CI95
from zstl.schema.names import BLIND, MODEL, PER_CATEGORY, TEST

PER_CATEGORY_COLUMNS = ("n", "pose_success_pct", "success_pct", "collision_free_pct", "fpe_cm", "heading_error_deg", "mpe_cm", "nll")


def _columns(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """``PER_CATEGORY_COLUMNS`` of one result, with the ends of the intervals it holds."""
    out = {k: metrics[k] for k in PER_CATEGORY_COLUMNS}
    for k in PER_CATEGORY_COLUMNS:
        if f"{k}{CI95}" in metrics:
            out[f"{k}{CI95}_low"], out[f"{k}{CI95}_high"] = metrics[f"{k}{CI95}"]
    return out


def per_category_table(
    trajectory: Mapping[str, Any], rows: Sequence[str] = (MODEL, BLIND), split: str = TEST
) -> pd.DataFrame:
    """Per-category metrics of each row present, long format: one line per (category, policy).

    The CSV that ``dvc plots`` draws as bars grouped by ``policy``; rows missing from
    ``trajectory`` are left out.
    """
    present = [row for row in rows if split in trajectory.get(row, {})]
    return pd.DataFrame(
        [
            {"category": category, "policy": row, **_columns(metrics)}
            for row in present
            for category, metrics in trajectory[row][split][PER_CATEGORY].items()
        ]
    )


def per_category_csv(trajectory: Mapping[str, Any]) -> bytes:
    """``per_category_table`` of the model and the blind baseline on test, as CSV bytes."""
    return per_category_table(trajectory).to_csv(index=False).encode()
