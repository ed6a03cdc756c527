"""The compact tables of ``metrics/*.json`` (what ``dvc metrics show`` lists), from evaluate's summary.

Everything else, per category included, stays in ``summary.json``.
"""

from __future__ import annotations

import math
from typing import Any

from zstl import names
from zstl.config import Params
from zstl.errors import UserError

HEADLINE = ("pose_success_pct", "success_pct", "fpe_cm", "heading_error_deg", "collision_free_pct")
DETAIL = ("mpe_cm", "vel_mse", "vel_mae", "nll", "within_1sigma_pct", "within_2sigma_pct")
SAFETY = ("filtered_pct", "fallback_pct", "fallback_replans_pct")
REFERENCE_ROWS = (names.EXPERT, names.BLIND)
SAFETY_SETS = (names.TEST, names.ZS_INSTRUCTIONS, names.ZS_LAYOUTS)


def _pick(metrics: dict[str, Any], keys: tuple[str, ...]) -> dict[str, Any]:
    return {k: metrics[k] for k in keys if k in metrics}


def trajectory_table(trajectory: dict[str, Any]) -> dict[str, Any]:
    """Headline metrics of every row on test and its perception categories; the models' on the
    zero-shot sets too, and their detailed metrics on test. The safety rows have their own table."""
    out = {}
    for row, sets in trajectory.items():
        if row in names.SAFETY_ROWS:
            continue
        model = row not in REFERENCE_ROWS
        test = sets[names.TEST]
        chosen = {
            names.TEST: test[names.OVERALL],
            f"{names.TEST}_{names.WORD}": test[names.WORD],
            f"{names.TEST}_{names.PERCEPTION}": test[names.PERCEPTION],
        }
        chosen.update({s: r[names.OVERALL] for s, r in sets.items() if model and s != names.TEST})
        out[row] = {s: _pick(m, HEADLINE + (DETAIL if model and s == names.TEST else ())) for s, m in chosen.items()}
    return out


def safety_table(summary: dict[str, Any]) -> dict[str, Any]:
    """The model with and without the safety filter, open loop on test and the zero-shot sets and
    closed loop, with the fallback rates and the filter's added latency."""
    rows = (names.MODEL, *names.SAFETY_ROWS)
    trajectory = summary["trajectory"]
    open_loop = {
        split: {row: _pick(trajectory[row][split][names.OVERALL], HEADLINE + SAFETY) for row in rows if row in trajectory}
        for split in SAFETY_SETS
    }
    open_loop[f"{names.TEST}_{names.PERCEPTION}"] = {
        row: _pick(trajectory[row][names.TEST][names.PERCEPTION], HEADLINE + SAFETY) for row in rows if row in trajectory
    }
    closed = {names.TEST: summary["closed_loop"], **summary.get("closed_loop_zero_shot", {})}
    table = {
        "open_loop": open_loop,
        "closed_loop": {
            split: {r: _pick(results[r][names.OVERALL], HEADLINE + SAFETY) for r in rows if r in results}
            for split, results in closed.items()
            if results
        },
    }
    latency = summary["latency"]["safety"]
    table["latency"] = {"filter_p50_ms": latency["filter"]["p50_ms"], "filter_p95_ms": latency["filter"]["p95_ms"], "samples": latency["samples"]}
    return {"safety": table}


def metrics_files(summary: dict[str, Any]) -> dict[str, Any]:
    """The compact tables of ``dvc metrics show``, one file per concern; all else is in summary.json."""
    closed = {
        f"{row}{suffix}": _pick(r[part], HEADLINE)
        for row, r in summary["closed_loop"].items()
        if row not in names.SAFETY_ROWS
        for suffix, part in (("", names.OVERALL), (f"_{names.PERCEPTION}", names.PERCEPTION))
        if row == names.MODEL or not suffix
    }
    embedding = {
        split: {
            "recall_at_1_pct": {direction: r["recall_at_1_pct"] for direction, r in results["sample"].items()},
            "zero_shot_accuracy_pct": results["zero_shot_accuracy_pct"],
        }
        for split, results in summary["embedding"].items()
    }
    plan = summary["latency"]["plan"]
    latency = {"plan_p50_ms": plan["p50_ms"], "plan_p95_ms": plan["p95_ms"], "threads": summary["latency"]["threads"]}
    # Each file's content sits under its own key, so the flattened columns say where they come from.
    return {
        "trajectory.json": trajectory_table(summary["trajectory"]),
        "closed_loop.json": {"closed_loop": closed},
        "safety.json": safety_table(summary),
        "embedding.json": {"embedding": embedding},
        "latency.json": {"latency": latency},
    }


def check_finite(tree: Any, where: str = "summary") -> None:
    """Refuse to publish a metric that is NaN or infinite: a ``UserError`` naming the first one."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            check_finite(value, f"{where}.{key}")
    elif isinstance(tree, (list, tuple)):
        for i, value in enumerate(tree):
            check_finite(value, f"{where}[{i}]")
    elif isinstance(tree, float) and not math.isfinite(tree):
        raise UserError(f"evaluate produced a non-finite metric {where} = {tree}; the previous outputs are kept")


def headline(summary: dict[str, Any]) -> str:
    """The one line the stage prints: the model's test results, with the filter's closed loop beside."""
    test = summary["trajectory"][names.MODEL][names.TEST][names.OVERALL]
    line = (
        f"evaluate: test pose success {test['pose_success_pct']:.1f}%, success {test['success_pct']:.1f}%, "
        f"FPE {test['fpe_cm']:.2f} cm, heading error {test['heading_error_deg']:.1f} deg, "
        f"collision-free {test['collision_free_pct']:.1f}%"
    )
    closed = (summary["closed_loop"] or {}).get(names.MODEL_SAFETY)
    if closed:
        line += f"; closed loop with the safety filter: collision-free {closed[names.OVERALL]['collision_free_pct']:.1f}%"
    return line


def meta(params: Params, contexts: dict[str, str], closed_loop_note: str | None) -> dict[str, Any]:
    """The settings a reader of the summary needs to interpret it."""
    out = {
        "success_threshold_cm": params.evaluate.success_threshold_cm,
        "heading_threshold_deg": params.evaluate.heading_threshold_deg,
        "collision_substeps": params.data.collision_substeps,
        "replan_every": params.evaluate.replan_every,
        "robot_radius": params.data.robot_radius,
        "arena_size": params.data.arena_size,
        "model_lidar_context": contexts[names.MODEL],
        "future_model": names.FUTURE_MODEL in contexts,
        "safety": {
            "samples": params.safety.samples,
            "margin_m": params.safety.margin_m,
            "fallback": params.safety.fallback,
            "scans": params.safety.scans,
        },
    }
    if closed_loop_note:
        out["closed_loop_note"] = closed_loop_note
    return out
