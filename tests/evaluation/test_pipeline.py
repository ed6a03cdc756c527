"""The evaluate stage writes its metrics and predictions, with every row."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eval_fixtures import evaluated, tiny_models  # noqa: F401  (fixtures)
from zstl import keys
from zstl.evaluation.embedding import PAIRS
from zstl.errors import UserError
from zstl.stages import evaluate as evaluate_stage


def test_evaluate_stage_writes_metrics_and_predictions(evaluated: dict) -> None:
    trajectory = json.loads((evaluated["metrics"] / "trajectory.json").read_text())
    assert set(trajectory) == {"model", "expert", "blind"}
    assert set(trajectory["model"]) == {"val", "test", "test_word", "test_perception", "zs_instructions", "zs_layouts"}
    assert set(trajectory["blind"]) == set(trajectory["expert"]) == {"test", "test_word", "test_perception"}
    assert {"fpe_cm", "collision_free_pct", "success_pct", "pose_success_pct", "heading_error_deg", "nll"} <= set(
        trajectory["model"]["test"]
    )
    expert = trajectory["expert"]["test"]
    assert expert["success_pct"] == expert["pose_success_pct"] == 100.0
    assert expert["fpe_cm"] < 1e-3 and expert["heading_error_deg"] < 1e-3
    closed = json.loads((evaluated["metrics"] / "closed_loop.json").read_text())["closed_loop"]
    assert (
        set(closed) == {"model", "model_perception", "expert", "model_open_loop"} and closed["expert"]["fpe_cm"] < 1e-3
    )
    embedding = json.loads((evaluated["metrics"] / "embedding.json").read_text())["embedding"]
    assert set(embedding) == {"test", "zs_instructions"}
    assert set(embedding["test"]["recall_at_1_pct"]) == {
        f"{a}_to_{b}" for p in PAIRS for a, b in (p, p[::-1])
    }
    safety = json.loads((evaluated["metrics"] / "safety.json").read_text())["safety"]
    assert set(safety["open_loop"]) == {"test", "test_perception", "zs_instructions", "zs_layouts"}
    assert set(safety["closed_loop"]) == {"test", "zs_instructions", "zs_layouts"}
    for rows in (safety["open_loop"]["test"], *safety["closed_loop"].values()):
        assert set(rows) == {"model", "model_safety", "model_oracle"}
        assert {"collision_free_pct", "pose_success_pct", "success_pct", "fallback_pct"} <= set(rows["model_safety"])
    assert safety["closed_loop"]["test"]["model_safety"]["fallback_replans_pct"] <= 100.0
    assert 0 < safety["latency"]["filter_p50_ms"] <= safety["latency"]["filter_p95_ms"]
    latency = json.loads((evaluated["metrics"] / "latency.json").read_text())["latency"]
    assert 0 < latency["plan_p50_ms"] <= latency["plan_p95_ms"]
    summary = json.loads((evaluated["eval"] / "summary.json").read_text())
    assert summary["meta"]["model_lidar_context"] == "history"
    assert set(summary["trajectory"]["model"]["test"]) == {"overall", "word", "perception", "per_category"}
    with np.load(evaluated["eval"] / "test.npz") as npz:
        n = len(npz["sample_id"])
        assert npz["pred_poses"].shape == (n, keys.HORIZON + 1, 3) and npz["position_cov"].shape == (
            n,
            keys.HORIZON + 1,
            2,
            2,
        )
        assert np.allclose(npz["expert_fpe_cm"], 0.0, atol=1e-3)
        assert npz["safety_poses"].shape == (n, keys.HORIZON + 1, 3)
        assert set(np.unique(npz["model_safety_fallback"])) <= {0.0, 1.0}


def test_evaluate_reports_the_future_protocol_side_by_side(
    tiny_dataset: dict[str, Path], tiny_models: dict, tmp_path: Path
) -> None:
    args = (
        tiny_dataset["params"],
        tiny_dataset["split"],
        tiny_dataset["generated"],
        tiny_models["trajectory"],
        tiny_models["embedding"],
    )
    summary = evaluate_stage.run(*args, tiny_models["future"], tmp_path / "metrics", tmp_path / "eval")
    assert set(summary["trajectory"]) == {"model", "model_safety", "model_oracle", "future_model", "expert", "blind"}
    assert set(json.loads((tmp_path / "metrics" / "trajectory.json").read_text())["future_model"]) >= {
        "test",
        "zs_layouts",
    }
    with pytest.raises(UserError, match="expected future"):
        evaluate_stage.run(*args, tiny_models["trajectory"], tmp_path / "metrics", tmp_path / "eval")
