"""The headline metrics files (what ``dvc metrics show`` and ``dvc exp show`` list) and the
aggregate tables, from evaluate's summary, with short namespaced names (``test.pose_success``,
percentages). The tables hold each rate's 95% interval beside it (``test.pose_success_ci95``, a
``[low, high]`` list, which ``dvc metrics show`` leaves out); the headline files hold none.

Everything else, per category, detailed metrics and timing included, stays in ``eval/``.
"""

from __future__ import annotations

import math
from typing import Any

from zstl.schema import names
from zstl.config import Params
from zstl.core.errors import UserError
from zstl.schema.names import CI95

# Summary metric -> its short name in the tables and headline files (rates are percentages).
SHORT = {
    "pose_success_pct": "pose_success",
    "intent_success_pct": "intent_success",
    "success_pct": "success",
    "fpe_cm": "fpe_cm",
    "heading_error_deg": "heading_deg",
    "collision_free_pct": "collision_free",
    "fallback_pct": "fallback",
    "stop_on_time_pct": "stop_on_time",
    "stopped_pct": "stopped",
    "overshoot_cm_median": "overshoot_cm_median",
    "overshoot_deg_median": "overshoot_deg_median",
}
OPEN_LOOP = ("pose_success_pct", "success_pct", "fpe_cm", "collision_free_pct")
STOPPING = ("stop_on_time_pct", "stopped_pct", "overshoot_cm_median", "overshoot_deg_median")
MASKED = "masked"  # the paper's protocol, in the tables' names
RATES = ("pose_success_pct", "success_pct", "collision_free_pct")
FILTERED = ("pose_success_pct", "collision_free_pct", "fallback_pct")
REFERENCE_ROWS = (names.EXPERT, names.BLIND)
ZERO_SHOT = names.ZERO_SHOT_SETS


def _short(metrics: dict[str, Any], keys: tuple[str, ...]) -> dict[str, Any]:
    """``keys`` of ``metrics`` under their short names, each rate's 95% interval beside it
    (``pose_success_ci95: [low, high]``)."""
    short = {SHORT[k]: metrics[k] for k in keys if k in metrics}
    short.update({f"{SHORT[k]}{CI95}": metrics[f"{k}{CI95}"] for k in keys if f"{k}{CI95}" in metrics})
    return short


def _overall(trajectory: dict[str, Any], row: str, split: str, part: str = names.OVERALL) -> dict[str, Any]:
    return trajectory[row][split][part]


def open_loop_table(trajectory: dict[str, Any]) -> dict[str, Any]:
    """The model open loop on every set and test's two category groups."""
    parts = {
        names.VAL: _overall(trajectory, names.MODEL, names.VAL),
        names.TEST: _overall(trajectory, names.MODEL, names.TEST),
        f"{names.TEST}_{names.WORD}": _overall(trajectory, names.MODEL, names.TEST, names.WORD),
        f"{names.TEST}_{names.PERCEPTION}": _overall(trajectory, names.MODEL, names.TEST, names.PERCEPTION),
    }
    parts.update({split: _overall(trajectory, names.MODEL, split) for split in ZERO_SHOT})
    table = {split: _short(metrics, OPEN_LOOP + ("heading_error_deg", "intent_success_pct") + STOPPING) for split, metrics in parts.items()}
    masked = names.masked(names.MODEL)
    table.update({f"{split}_{MASKED}": _short(_overall(trajectory, masked, split), OPEN_LOOP) for split in (names.VAL, names.TEST)})
    return {"open_loop": table}


def closed_loop_table(closed_loop: dict[str, Any]) -> dict[str, Any]:
    """The model replanning on test, without the safety filter; its perception categories."""
    model = closed_loop[names.MODEL]
    return {
        "closed_loop": {
            names.TEST: _short(model[names.OVERALL], RATES + ("fpe_cm",) + STOPPING),
            f"{names.TEST}_{names.PERCEPTION}": _short(model[names.PERCEPTION], ("pose_success_pct", "intent_success_pct")),
        }
    }


def safety_table(summary: dict[str, Any]) -> dict[str, Any]:
    """The model with the safety filter: open loop on test, closed loop on test and the zero-shot
    sets, with the rate of plans (open loop) or episodes (closed loop) that fell back."""
    closed = {names.TEST: summary["closed_loop"], **summary.get("closed_loop_zero_shot", {})}
    return {
        "safety": {
            "open_loop": {names.TEST: _short(_overall(summary["trajectory"], names.MODEL_SAFETY, names.TEST), FILTERED)},
            "closed_loop": {
                split: _short(results[names.MODEL_SAFETY][names.OVERALL], FILTERED)
                for split, results in closed.items()
                if results and names.MODEL_SAFETY in results
            },
        }
    }


def reference_table(trajectory: dict[str, Any]) -> dict[str, Any]:
    """The expert and blind rows on test (and the future-LiDAR model's, where evaluated): they
    change with the data, not with the planner's params."""
    rows = (*REFERENCE_ROWS, *((names.FUTURE_MODEL,) if names.FUTURE_MODEL in trajectory else ()))
    return {
        row: {
            names.TEST: _short(_overall(trajectory, row, names.TEST), OPEN_LOOP + STOPPING),
            f"{names.TEST}_{names.PERCEPTION}": _short(_overall(trajectory, row, names.TEST, names.PERCEPTION), ("pose_success_pct",)),
            f"{names.TEST}_{MASKED}": _short(_overall(trajectory, names.masked(row), names.TEST), OPEN_LOOP),
        }
        for row in rows
    }


def embedding_table(embedding: dict[str, Any]) -> dict[str, Any]:
    """Recall@1 of the text and each modality, and zero-shot category accuracy, per set."""
    return {
        "embedding": {
            split: {
                "recall1": {d: r["recall_at_1_pct"] for d, r in results["sample"].items() if "text" in d},
                "zero_shot_acc": results["zero_shot_accuracy_pct"],
            }
            for split, results in embedding.items()
        }
    }


def tables(summary: dict[str, Any]) -> dict[str, Any]:
    """Every aggregate table, short names (``eval/tables.json``; ``dvc metrics show
    eval/tables.json`` prints it): open loop per set, closed loop, the safety filter, the
    reference rows, embedding."""
    trajectory = summary["trajectory"]
    return {
        **open_loop_table(trajectory),
        **closed_loop_table(summary["closed_loop"]),
        **safety_table(summary),
        "reference": reference_table(trajectory),
        **embedding_table(summary["embedding"]),
    }


def metrics_files(table: dict[str, Any]) -> dict[str, Any]:
    """The headline files' contents by name (``trajectory``, ``safety``, ``reference``,
    ``embedding``; the evaluate stage writes each to the path dvc.yaml gives it, for ``dvc
    metrics show`` and ``dvc exp show``), picked from ``tables``: few enough columns that
    ``dvc exp show`` fits them beside the changed params on 160 columns. The model's open-loop test metrics and its val and zs_val pose success (what runs are
    selected on), all with no ground-truth length, with the stop on time and the test pose
    success under the paper's masked protocol; closed-loop collision-free with the safety
    filter, the blind and expert pose success, and the embedding's zero-shot category accuracy
    from text."""
    open_loop, closed_test = table["open_loop"], table["safety"]["closed_loop"].get(names.TEST, {})
    return {
        "trajectory": {
            names.TEST: {SHORT[k]: open_loop[names.TEST][SHORT[k]] for k in (*OPEN_LOOP, "stop_on_time_pct")},
            names.VAL: {"pose_success": open_loop[names.VAL]["pose_success"]},
            names.ZS_VAL: {"pose_success": open_loop[names.ZS_VAL]["pose_success"]},
            f"{names.TEST}_{MASKED}": {"pose_success": open_loop[f"{names.TEST}_{MASKED}"]["pose_success"]},
        },
        "safety": {"safety": {k: closed_test[k] for k in ("collision_free",) if k in closed_test}},
        "reference": {row: {"pose_success": table["reference"][row][names.TEST]["pose_success"]} for row in REFERENCE_ROWS},
        "embedding": {"embedding": {"zero_shot_acc": table["embedding"][names.TEST]["zero_shot_acc"]["text"]}},
    }


def latency_table(latency: dict[str, Any]) -> dict[str, Any]:
    """Planning and safety-filter latency (batch 1, CPU; ``pipeline.measure_latency``): timing, so
    kept out of everything DVC hashes."""
    plan, screen = latency["plan"], latency["safety"]["filter"]
    return {
        "plan_p50_ms": plan["p50_ms"],
        "plan_p95_ms": plan["p95_ms"],
        "filter_p50_ms": screen["p50_ms"],
        "filter_p95_ms": screen["p95_ms"],
        "threads": latency["threads"],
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
    masked = summary["trajectory"][names.masked(names.MODEL)][names.TEST][names.OVERALL]
    line = (
        f"evaluate: test pose success {test['pose_success_pct']:.1f}% (the paper's masked protocol "
        f"{masked['pose_success_pct']:.1f}%), success {test['success_pct']:.1f}%, "
        f"FPE {test['fpe_cm']:.2f} cm, heading error {test['heading_error_deg']:.1f} deg, "
        f"collision-free {test['collision_free_pct']:.1f}%, stop on time {test['stop_on_time_pct']:.1f}%"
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
        "collision_substeps": params.world.collision_substeps,
        "replan_every": params.evaluate.replan_every,
        "replan_horizon": params.evaluate.replan_horizon,
        "max_steps": params.evaluate.max_steps,
        "stop_speed": params.evaluate.stop_speed,
        "stopped_steps": params.evaluate.stopped_steps,
        "stop_tolerance_steps": params.evaluate.stop_tolerance_steps,
        "robot_radius": params.world.robot_radius,
        "arena_size": params.world.arena_size,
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
