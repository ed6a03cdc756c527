"""The evaluate stage writes its metrics and predictions, with every row."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from eval_fixtures import evaluated, headline_files, set_paths, tiny_models  # noqa: F401  (fixtures)
from zstl import tracking
from zstl.schema import keys
from zstl.evaluation.embedding import PAIRS
from zstl.core.errors import UserError
from zstl.stages import evaluate as evaluate_stage


def _metrics(evaluated: dict, name: str) -> dict:
    return json.loads((evaluated["metrics"] / name).read_text())


def test_evaluate_stage_writes_metrics_and_predictions(evaluated: dict) -> None:
    assert sorted(p.name for p in evaluated["metrics"].iterdir()) == [
        "embedding.json", "reference.json", "safety.json", "trajectory.json",
    ]  # fmt: skip
    trajectory = _metrics(evaluated, "trajectory.json")  # the headline columns of `dvc exp show`
    assert trajectory.keys() == {"test", "val", "zs_val", "test_masked"} and trajectory["val"].keys() == {"pose_success"}
    assert trajectory["test"].keys() == {"pose_success", "success", "fpe_cm", "collision_free", "stop_on_time"}
    summary = json.loads((evaluated["eval"] / "summary.json").read_text())
    assert trajectory["test"]["pose_success"] == summary["trajectory"]["model"]["test"]["overall"]["pose_success_pct"]
    masked = summary["trajectory"]["model_masked"]["test"]["overall"]["pose_success_pct"]
    assert trajectory["test_masked"] == {"pose_success": masked}  # the paper's protocol, labelled
    for row in ("expert", "expert_masked"):  # the evaluator's check, under both protocols
        overall = summary["trajectory"][row]["test"]["overall"]
        assert overall["pose_success_pct"] == 100.0 and overall["fpe_cm"] < 1e-3 and overall["heading_error_deg"] < 1e-3
    assert summary["trajectory"]["expert"]["test"]["overall"]["stop_on_time_pct"] == 100.0
    assert _metrics(evaluated, "reference.json") == {"expert": {"pose_success": 100.0}, "blind": {"pose_success": pytest.approx(summary["trajectory"]["blind"]["test"]["overall"]["pose_success_pct"])}}
    safety = _metrics(evaluated, "safety.json")["safety"]
    assert safety == {"collision_free": summary["closed_loop"]["model_safety"]["overall"]["collision_free_pct"]}
    assert 0 <= _metrics(evaluated, "embedding.json")["embedding"]["zero_shot_acc"] <= 100
    tables = json.loads((evaluated["eval"] / "tables.json").read_text())  # the rest, short names
    assert tables.keys() == {"open_loop", "closed_loop", "safety", "reference", "embedding"}
    assert set(tables["open_loop"]) == {
        "val", "test", "test_word", "test_perception", "zs_instructions", "zs_layouts", "zs_values", "zs_val",
        "val_masked", "test_masked",
    }  # fmt: skip
    assert {"stop_on_time", "stopped", "overshoot_cm_median", "overshoot_deg_median"} <= set(tables["open_loop"]["test"])
    assert tables["closed_loop"].keys() == {"test", "test_perception"}
    expert = tables["reference"]["expert"]["test"]
    assert expert["success"] == expert["pose_success"] == expert["collision_free"] == 100.0 and expert["fpe_cm"] < 1e-3
    assert expert["stop_on_time"] == 100.0 and expert["overshoot_cm_median"] == expert["overshoot_deg_median"] == 0.0
    assert tables["reference"]["expert"]["test_masked"]["pose_success"] == 100.0
    assert set(tables["embedding"]) == {"test", "zs_instructions"}
    assert set(tables["embedding"]["test"]["recall1"]) == {f"{a}_to_{b}" for p in PAIRS for a, b in (p, p[::-1]) if "text" in (a, b)}
    filtered = tables["safety"]
    assert set(filtered["open_loop"]) == {"test"} and set(filtered["closed_loop"]) == {"test", "zs_instructions", "zs_layouts"}
    for row in (filtered["open_loop"]["test"], *filtered["closed_loop"].values()):
        assert row.keys() == {name + ci for name in ("pose_success", "collision_free", "fallback") for ci in ("", "_ci95")}
    overall = summary["trajectory"]["model"]["test"]["overall"]
    for name in ("pose_success", "success", "collision_free", "stop_on_time", "stopped"):  # each rate's interval beside it
        low, high = tables["open_loop"]["test"][f"{name}_ci95"]
        assert [low, high] == overall[f"{name}_pct_ci95"] and low <= tables["open_loop"]["test"][name] <= high
    assert "fpe_cm_ci95" not in tables["open_loop"]["test"]
    for results in summary["trajectory"]["model"]["test"]["per_category"].values():
        assert results["pose_success_pct_ci95"][0] <= results["pose_success_pct"] <= results["pose_success_pct_ci95"][1]
    assert not (evaluated["eval"] / "latency.json").exists()  # timing: outside everything DVC hashes
    timings = json.loads(evaluated["timings"].read_text())
    latency = timings["latency"]
    assert 0 < latency["plan_p50_ms"] <= latency["plan_p95_ms"]
    assert 0 < latency["filter_p50_ms"] <= latency["filter_p95_ms"]
    assert {"open loop", "closed loop test", "embedding", "latency"} <= set(timings["phase_seconds"])
    assert "latency" not in json.loads((evaluated["eval"] / "summary.json").read_text())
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
    inputs = {"params_path": tiny_dataset["params"], **set_paths(tiny_dataset), "embedding": tiny_models["embedding"]}
    outputs = {**headline_files(tmp_path / "metrics"), "out": tmp_path / "eval"}
    summary = evaluate_stage.run(**inputs, trajectory=tiny_models["trajectory"], future_trajectory=tiny_models["future"], **outputs)
    rows = {"model", "future_model", "expert", "blind"}
    assert set(summary["trajectory"]) == {*rows, *(f"{r}_masked" for r in rows), "model_safety", "model_oracle"}
    future = json.loads((tmp_path / "eval" / "tables.json").read_text())["reference"]["future_model"]
    assert {"pose_success", "success", "fpe_cm", "collision_free", "stop_on_time"} <= future["test"].keys()
    assert future["test_masked"].keys() == {"pose_success", "success", "fpe_cm", "collision_free"} | {
        f"{name}_ci95" for name in ("pose_success", "success", "collision_free")
    }
    with pytest.raises(UserError, match="expected future"):
        evaluate_stage.run(**inputs, trajectory=tiny_models["trajectory"], future_trajectory=tiny_models["trajectory"], **outputs)


def test_evaluate_logs_its_headline_datasets_and_summary_to_mlflow(evaluated: dict, mlflow_store: str) -> None:
    client = MlflowClient(tracking_uri=mlflow_store)
    experiment = client.get_experiment_by_name(tracking.EXPERIMENT).experiment_id
    (run, *_) = client.search_runs([experiment], filter_string="tags.stage = 'evaluate' and attributes.status = 'FINISHED'")
    trajectory = _metrics(evaluated, "trajectory.json")
    assert run.data.metrics["eval/test.pose_success"] == trajectory["test"]["pose_success"]
    assert run.data.metrics["eval/safety.collision_free"] == _metrics(evaluated, "safety.json")["safety"]["collision_free"]
    assert "eval/open_loop.zs_layouts.pose_success" in run.data.metrics  # the tables, on the stage run
    assert not any(name.endswith("_ci95") for name in run.data.metrics)  # intervals: in summary.json only
    assert {d.dataset.name for d in run.inputs.dataset_inputs} == {"val", "test", "zs_instructions", "zs_layouts", "zs_values", "zs_val"}
    assert "summary.json" in {a.path for a in client.list_artifacts(run.info.run_id)}
    pipeline = client.get_run(run.data.tags[tracking.PARENT_TAG])
    assert pipeline.data.metrics["eval/test.pose_success"] == trajectory["test"]["pose_success"]
