"""End to end: a tiny ``dvc repro`` of all six stages in a temporary git + DVC repository."""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml
from mlflow.tracking import MlflowClient

from conftest import tiny_params_dict

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
STAGES = ("generate", "split", "train-embedding", "train-trajectory", "evaluate", "plot")


def _tiny_pipeline_params() -> dict:
    raw = copy.deepcopy(tiny_params_dict())
    raw["world"].update(num_samples=22, zs_instructions_samples=11, zs_layouts_samples=11, zs_values_samples=5, zs_val_samples=11)
    for section in ("embedding", "trajectory"):
        raw[section].update(epochs=1, batch_size=8, warmup_epochs=0)
    raw["evaluate"].update(latency_runs=3, closed_loop_samples=3)
    raw["plot"].update(dpi=40, gallery_per_category=2)
    return raw


def _run(repo: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "DVC_NO_ANALYTICS": "1"}
    env.pop("MLFLOW_TRACKING_URI", None)  # the default store lands under the temporary repo
    return subprocess.run(args, cwd=repo, env=env, capture_output=True, text=True, timeout=600)


def _check_tracking(repo: Path) -> None:
    """One pipeline run named ``workspace``, with the four tracked stages nested in it and the
    headline metrics of evaluate on it."""
    client = MlflowClient(tracking_uri=f"sqlite:///{repo / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("zstl")
    assert experiment.artifact_location == (repo / "mlartifacts").as_uri()
    runs = {r.data.tags["stage"]: r for r in client.search_runs([experiment.experiment_id])}
    assert set(runs) == {"pipeline", "train-embedding", "train-trajectory", "evaluate", "plot"}
    pipeline = runs.pop("pipeline")
    assert pipeline.info.run_name == "workspace" and pipeline.info.status == "FINISHED"
    assert {r.data.tags["mlflow.parentRunId"] for r in runs.values()} == {pipeline.info.run_id}
    assert {"eval/test.pose_success", "eval/val.pose_success"} <= set(pipeline.data.metrics)
    assert "report.md" in {a.path for a in client.list_artifacts(runs["plot"].info.run_id)}


def _tiny_repo(repo: Path) -> Path:
    """A git + DVC repository at ``repo`` with the code, dvc.yaml and the tiny params."""
    shutil.copytree(REPO / "src", repo / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    shutil.copy(REPO / "dvc.yaml", repo / "dvc.yaml")
    (repo / "params.yaml").write_text(yaml.safe_dump(_tiny_pipeline_params()))
    for command in (
        ("git", "init", "-q"),
        (str(BIN / "dvc"), "init", "-q"),
        (str(BIN / "dvc"), "config", "core.analytics", "false"),
    ):
        assert _run(repo, *command).returncode == 0
    shutil.copy(REPO / ".dvc" / "config", repo / ".dvc" / "config")  # the offline plots page
    shutil.copytree(REPO / ".dvc" / "plots", repo / ".dvc" / "plots")  # the plot templates dvc.yaml names
    return repo


def _outputs(repo: Path) -> dict[str, bytes]:
    """Every output of the pipeline (DVC-cached or not) by its path in ``repo``."""
    roots = [repo / d for d in ("data", "models", "eval", "metrics", "plots", "logs")]
    return {
        str(p.relative_to(repo)): p.read_bytes()
        for root in roots
        for p in sorted(root.rglob("*"))
        if p.is_file() and "timings" not in p.relative_to(repo).parts
    }


def test_dvc_repro_runs_all_six_stages(tmp_path: Path) -> None:
    repo = _tiny_repo(tmp_path / "repo")
    repro = _run(repo, str(BIN / "dvc"), "repro")
    assert repro.returncode == 0, repro.stdout[-3000:] + repro.stderr[-3000:]
    lock = yaml.safe_load((repo / "dvc.lock").read_text())
    assert set(STAGES) <= set(lock["stages"])

    for name in ("trajectory", "safety", "reference", "embedding"):
        assert (repo / "metrics" / f"{name}.json").is_file()
    assert all((repo / "eval" / f"{name}.json").is_file() for name in ("summary", "tables"))
    assert {"latency", "phase_seconds"} <= set(json.loads((repo / "logs" / "timings" / "evaluate.json").read_text()))
    assert (repo / "logs" / "split.json").is_file()
    assert (repo / "plots" / "report.md").read_text().count("![") >= 14
    assert len(list((repo / "plots" / "figures").glob("*.png"))) >= 14

    shown = _run(repo, str(BIN / "dvc"), "metrics", "show")
    assert (
        shown.returncode == 0 and "metrics/trajectory.json" in shown.stdout and "test.pose_success" in shown.stdout
    )
    _check_tracking(repo)
    rendered = _run(repo, str(BIN / "dvc"), "plots", "show", "-o", str(tmp_path / "dvc_plots"))
    assert rendered.returncode == 0, rendered.stderr[-2000:]
    assert len(list((tmp_path / "dvc_plots" / "static").glob("*fig6_fpe_histogram.png"))) == 1
    page = (tmp_path / "dvc_plots" / "index.html").read_text()
    assert "vegaEmbed('#per_category_pose_success'" in page and "cdn.jsdelivr" not in page
    status = _run(repo, str(BIN / "dvc"), "status")
    assert status.returncode == 0 and "up to date" in status.stdout


def test_two_reproductions_give_the_same_bytes(tmp_path: Path) -> None:
    """The same code, params and seed in two repositories: the same dvc.lock and the same bytes in
    every output, checkpoints included; timings only in ``logs/timings/``, outside DVC."""
    repos = [_tiny_repo(tmp_path / name) for name in ("a", "b")]
    for repo in repos:
        repro = _run(repo, str(BIN / "dvc"), "repro")
        assert repro.returncode == 0, repro.stdout[-3000:] + repro.stderr[-3000:]
    a, b = repos
    assert (a / "dvc.lock").read_text() == (b / "dvc.lock").read_text()
    outputs = _outputs(a)
    assert outputs.keys() == _outputs(b).keys() and any(k.startswith("models/") for k in outputs)
    assert [k for k, v in outputs.items() if _outputs(b)[k] != v] == []
    assert {p.name for p in (a / "logs" / "timings").iterdir()} == {"generate.json", "evaluate.json"}
