import csv
import hashlib
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from train_fixtures import stage_args, tiny_train_params, trained, write_params  # noqa: F401
from zstl import tracking
from zstl.models import checkpoint
from zstl.training.job import Job, TrainState, _check_finite, _resume
from zstl.config import params_from_dict
from zstl.training.distributed import setup
from zstl.core.errors import UserError
from zstl.models import build_trajectory_model
from zstl.stages import train_trajectory
from zstl.stages.train_trajectory import init_from_embedding


def read_csv(path: Path) -> list[dict[str, float]]:
    with open(path) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def model_state(path: Path) -> dict[str, torch.Tensor]:
    return checkpoint.load(path)["model"]


def test_train_state_keeps_best_and_stops_after_patience():
    state = TrainState()
    flags = [state.record({"val_total": v}, patience=2) for v in (3.0, 2.0, 2.5, 2.1)]
    assert flags == [True, True, False, False]
    assert (state.epoch, state.best_epoch, state.best_score, state.since_best, state.stopped) == (4, 2, 2.0, 2, True)


def test_a_non_finite_loss_stops_training_with_a_user_error():
    params = params_from_dict(tiny_train_params())
    job = Job("train-embedding", "embedding", params.embedding, params, "f", Path("out"), Path("x.csv"))
    _check_finite(job, {"epoch": 1, "train_total": 1.0, "val_total": 2.0})
    with pytest.raises(UserError, match="not finite at epoch 2"):
        _check_finite(job, {"epoch": 2, "train_total": float("nan"), "val_total": 2.0})


def test_both_stages_train_log_and_load(trained):
    for kind in ("embedding", "trajectory"):
        rows = read_csv(trained[f"{kind}_csv"])
        assert [r["epoch"] for r in rows] == [1, 2, 3]
        assert rows[-1]["train_total"] < rows[0]["train_total"]
        assert not {"samples_per_s", "seconds"} & set(rows[0])  # timings go to MLflow only
        best = checkpoint.load(trained[kind] / checkpoint.BEST)
        assert best["epoch"] == 1 + min(range(3), key=lambda i: rows[i]["val_total"])
        model, params = checkpoint.load_model(trained[kind], kind=kind)
        assert not model.training and params.text.model == "tiny-random-bert"
        saved = checkpoint.model_state(model, params)
        assert saved.keys() == best["model"].keys() and not any(k.startswith("text.backbone.") for k in saved)
        assert all(torch.equal(v, best["model"][k]) for k, v in saved.items())
    with open(trained["trajectory_csv"]) as f:
        header = next(csv.reader(f))
    # the committed params have a stop head and a mixture head, whose scores are the "mode" term
    terms = ["nll", "collision", "contrastive", "pose", "stop", "mode", "total"]
    assert header == ["epoch", "lr", *[f"train_{t}" for t in terms], *[f"val_{t}" for t in terms]]


def test_mlflow_has_both_runs_with_params_and_curves(trained):
    client = MlflowClient(tracking_uri=trained["tracking_uri"])
    experiment = client.get_experiment_by_name("zstl")
    runs = {r.data.tags["stage"]: r for r in client.search_runs([experiment.experiment_id])}
    assert set(runs) == {"pipeline", "train-embedding", "train-trajectory"}
    pipeline = runs.pop("pipeline")
    assert {r.data.tags["mlflow.parentRunId"] for r in runs.values()} == {pipeline.info.run_id}
    assert pipeline.info.run_name == "workspace" and pipeline.data.params["evaluate.batch_size"]  # every param
    traj = runs["train-trajectory"]
    assert traj.info.status == "FINISHED" and traj.data.params["w_coll"] == "2.1"
    assert traj.data.params["trajectory.batch_size"] == "8" and "world.robot_radius" in traj.data.params
    assert "embedding.lr" not in traj.data.params and "evaluate.batch_size" not in traj.data.params
    history = client.get_metric_history(traj.info.run_id, "trajectory/val_collision")
    assert [m.step for m in history] == [1, 2, 3]
    named = {"train_nll", "train_contrastive", "lr", "samples_per_s", "seconds"}
    assert {f"trajectory/{m}" for m in named} <= set(traj.data.metrics)
    assert int(traj.data.params["model.params_total"]) >= int(traj.data.params["model.params_trainable"]) > 0
    assert not any("params_total" in m for m in traj.data.metrics)
    emb = runs["train-embedding"]
    assert {f"embedding/{m}" for m in ("train_infonce_text_depth", "val_infonce_depth_lidar", "val_total")} <= set(emb.data.metrics)
    assert not any(m.startswith("trajectory/") for m in emb.data.metrics)
    # The checkpoint stays in DVC's care: named with its hash, not copied.
    assert {a.path for a in client.list_artifacts(emb.info.run_id)} == {"embedding.csv"}
    best = trained["embedding"] / checkpoint.BEST
    assert emb.data.tags["zstl.checkpoint_sha256"] == hashlib.sha256(best.read_bytes()).hexdigest()
    inputs = {d.dataset.name: d for d in emb.inputs.dataset_inputs}
    assert set(inputs) == {"train", "val"}
    assert inputs["train"].dataset.digest == tracking.dvc_hash(trained["split"] / "train")
    assert [t.value for t in inputs["val"].tags] == ["validation"]


def test_trajectory_encoders_start_from_the_embedding_weights(trained):
    params = params_from_dict(tiny_train_params())
    model = build_trajectory_model(params)
    init_from_embedding(model, trained["embedding"], verbose=False)
    embedding = model_state(trained["embedding"] / checkpoint.BEST)
    own = model.state_dict()
    for name in ("depth.backbone.conv1.weight", "lidar.rays.conv1.weight", "text.norm.weight", "action.inp.weight"):
        assert torch.equal(own[name], embedding[name])
    for name in ("proj.depth.linear.weight", "proj.lidar.linear.weight"):  # other widths: not loaded
        assert own[name].shape != embedding[name].shape
    assert not any(k.startswith("text_adapter.") for k in embedding)  # the adapter starts fresh


def test_rerun_with_other_params_is_not_resumed(trained):
    state = checkpoint.load(trained["embedding"] / checkpoint.LAST)
    assert state["epoch"] == 3 and len(state["rng"]) == 1
    params = params_from_dict(tiny_train_params())
    job = Job("train-embedding", "embedding", params.embedding, params, "other", trained["embedding"], Path("x.csv"))
    ctx = setup("cpu")
    assert _resume(job, None, ctx) is None  # stale fingerprint: not even the trainer is touched


def test_freeze_vision_trains_on_cached_feature_maps(trained, tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    raw = tiny_train_params(trajectory={"epochs": 1, "freeze_vision": True})
    params = write_params(tmp_path / "params.yaml", raw)
    out = tmp_path / "trajectory"
    split = trained["split"]
    state = train_trajectory.run(params, split / "train", split / "val", out, tmp_path / "t.csv", trained["embedding"])
    assert state.epoch == 1 and math.isfinite(state.history[0]["val_total"])
    embedding = model_state(trained["embedding"] / checkpoint.BEST)
    trained_state = model_state(out / checkpoint.BEST)
    assert torch.equal(trained_state["depth.backbone.layer4.1.conv2.weight"], embedding["depth.backbone.layer4.1.conv2.weight"])
    assert not torch.equal(trained_state["depth.norm.weight"], embedding["depth.norm.weight"])


def _run_until_first_checkpoint_then_kill(args: list[str], out: Path, env: dict) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "zstl.cli", *args], env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while not (out / checkpoint.LAST).exists():
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_killed_run_resumes_to_the_uninterrupted_result(trained, tmp_path):
    """Kill the CLI after its first epoch, rerun it, and match the uninterrupted in-process run."""
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'mlflow.db'}"}
    out, log_csv = tmp_path / "embedding", tmp_path / "embedding.csv"
    args = stage_args("train-embedding", trained["params"], trained["split"], out, log_csv)

    _run_until_first_checkpoint_then_kill(args, out, env)
    killed_at = checkpoint.load(out / checkpoint.LAST)["epoch"]
    assert killed_at < 3
    resumed = subprocess.run([sys.executable, "-m", "zstl.cli", *args], env=env, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resuming from {out / checkpoint.LAST} after epoch {killed_at}" in resumed.stderr

    for which in (checkpoint.BEST, checkpoint.LAST):
        a, b = model_state(out / which), model_state(trained["embedding"] / which)
        assert all(torch.equal(a[k], b[k]) for k in a), which
    assert log_csv.read_bytes() == trained["embedding_csv"].read_bytes()
    # No timing is stored: the same bytes (last.pt's tensors match above; its pickled RNG and
    # optimizer state are not promised byte for byte across a resume).
    assert (out / checkpoint.BEST).read_bytes() == (trained["embedding"] / checkpoint.BEST).read_bytes()
