"""A summary of evaluate (the parts the model card reads) and its headline, with the workspace's
figures: what the model card and the registered version's documentation are tested on."""

from __future__ import annotations

from typing import Any

from zstl.schema import names


def _block(n: int, **metrics: float) -> dict[str, float]:
    return {"n": n, **metrics}


def example_summary() -> dict[str, Any]:
    """The model's rows on each set, the reference rows, the closed loop and the embedding's accuracy."""
    test = _block(
        165, pose_success_pct=65.45454545454545, success_pct=67.27272727272727, collision_free_pct=93.33333333333333,
        stop_on_time_pct=89.0909090909091, fpe_cm=15.199809456297682,
    )  # fmt: skip
    per_category = {
        "go_around": _block(13, pose_success_pct=0.0),
        "take_opening": _block(11, pose_success_pct=18.181818181818183),
        "follow_corridor": _block(17, pose_success_pct=29.41176470588235),
        "turn_left": _block(15, pose_success_pct=100.0),
    }
    overall = names.OVERALL
    return {
        "meta": {"success_threshold_cm": 10.0, "heading_threshold_deg": 10.0, "replan_every": 10, "max_steps": 100, "stop_tolerance_steps": 2},
        "trajectory": {
            names.MODEL: {
                names.TEST: {overall: test, names.PER_CATEGORY: per_category},
                names.VAL: {overall: _block(165, pose_success_pct=66.66666666666666)},
                names.ZS_INSTRUCTIONS: {overall: _block(220, pose_success_pct=35.45454545454545)},
                names.ZS_LAYOUTS: {overall: _block(220, pose_success_pct=63.63636363636363)},
            },
            names.masked(names.MODEL): {names.TEST: {overall: _block(165, pose_success_pct=72.12121212121212)}},
            names.BLIND: {names.TEST: {overall: _block(165, pose_success_pct=62.42424242424243)}},
            names.EXPERT: {names.TEST: {overall: _block(165, pose_success_pct=100.0)}},
        },
        "closed_loop": {
            names.MODEL: {overall: _block(165, pose_success_pct=38.18181818181818)},
            names.MODEL_SAFETY: {overall: _block(165, collision_free_pct=100.0)},
        },
        "embedding": {names.TEST: {"n": 165, "zero_shot_accuracy_pct": {"text": 91.51515151515152, "action": 73.93939393939394}}},
    }


def example_headline() -> dict[str, Any]:
    """The headline files' contents by name, as ``summary.metrics_files`` makes them from the same figures."""
    return {
        "trajectory": {
            names.TEST: {"pose_success": 65.45454545454545, "success": 67.27272727272727, "fpe_cm": 15.199809456297682},
            names.VAL: {"pose_success": 66.66666666666666},
        },
        "safety": {"safety": {"collision_free": 100.0}},
        "reference": {names.BLIND: {"pose_success": 62.42424242424243}, names.EXPERT: {"pose_success": 100.0}},
        "embedding": {"embedding": {"zero_shot_acc": 91.51515151515152}},
    }
