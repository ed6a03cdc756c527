"""The report's safety-filter section: collision-free, pose success and success without the filter, with it
and with the oracle, open and closed loop, overall and per category."""

from __future__ import annotations

from typing import Any, Mapping

from zstl.reporting.report_tables import metric, table
from zstl.schema.names import MODEL, MODEL_ORACLE, MODEL_SAFETY, OVERALL, PER_CATEGORY, PERCEPTION, TEST, ZERO_SHOT_SETS


def _safety_rows(results: Mapping[str, Any], subset: str) -> list[Any]:
    """Collision-free, pose success and success without the filter, with it and with the oracle; fallback rate."""
    get = lambda row, key: metric(results[row][subset], key) if row in results else None  # noqa: E731
    cells = [get(r, k) for k in ("collision_free_pct", "pose_success_pct", "success_pct") for r in (MODEL, MODEL_SAFETY, MODEL_ORACLE)]
    return [*cells, get(MODEL_SAFETY, "fallback_pct")]


SAFETY_HEADER = [
    "CF % (none)", "CF % (LiDAR filter)", "CF % (oracle)",
    "pose % (none)", "pose % (LiDAR filter)", "pose % (oracle)",
    "success % (none)", "success % (LiDAR filter)", "success % (oracle)",
    "fallback % (LiDAR filter)",
]  # fmt: skip


def safety_section(summary: Mapping[str, Any]) -> list[str]:
    trajectory, closed, meta = summary["trajectory"], summary.get("closed_loop") or {}, summary["meta"]
    if MODEL_SAFETY not in trajectory:
        return []
    safety, rows = meta.get("safety", {}), []
    for split in (TEST, *ZERO_SHOT_SETS):
        results = {row: sets[split] for row, sets in trajectory.items() if split in sets}
        rows.append([f"{split}, open loop", *_safety_rows(results, OVERALL)])
        if split == TEST:
            rows.append([f"{split}, open loop, perception categories", *_safety_rows(results, PERCEPTION)])
    for split, results in {TEST: closed, **(summary.get("closed_loop_zero_shot") or {})}.items():
        if MODEL_SAFETY in results:
            rows.append([f"{split}, closed loop", *_safety_rows(results, OVERALL)])
    per_category = [
        [c, *_safety_rows({r: trajectory[r][TEST][PER_CATEGORY] for r in (MODEL, MODEL_SAFETY, MODEL_ORACLE)}, c)]
        for c in trajectory[MODEL][TEST][PER_CATEGORY]
    ]
    return [
        "## Safety filter",
        "",
        f"Before a plan is executed, {safety.get('samples', '?')} candidates (mu and smooth draws from the plan's "
        f"Gaussian) are rolled out and screened against the returns of the robot's latest {safety.get('scans', '?')} "
        f"LiDAR scans, keeping {safety.get('margin_m', '?')} m beyond the robot radius; the most likely clear one is "
        f"executed (mu whenever it is clear), and when none is clear the `{safety.get('fallback', '?')}` fallback "
        "runs. The oracle screens against the true scene instead: privileged, it shows what better perception could "
        "reach. Closed loop screens every replan against the scans held at that moment. CF: collision-free.",
        "",
        table(["", *SAFETY_HEADER], rows),
        "",
        "Per category (test, open loop):",
        "",
        table(["category", *SAFETY_HEADER], per_category),
        "",
    ]
