import os
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from zstl import tracking


@pytest.fixture
def repo(tmp_path, monkeypatch):
    """A directory with a dvc.yaml, as the working directory, with no tracking env vars."""
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path / "sub")
    for name in ("DVC_ROOT", "MLFLOW_TRACKING_URI", "DVC_EXP_NAME"):
        monkeypatch.delenv(name, raising=False)
    return tmp_path.resolve()


def test_repo_root_is_dvc_root_else_the_dvc_project_above(repo, monkeypatch, tmp_path_factory):
    assert tracking.repo_root() == repo
    assert tracking.tracking_uri() == f"sqlite:///{repo / 'mlflow.db'}"
    other = tmp_path_factory.mktemp("other")
    monkeypatch.setenv("DVC_ROOT", str(other))
    assert tracking.repo_root() == other.resolve()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://tracking.example:5000")
    assert tracking.tracking_uri() == "http://tracking.example:5000"
    monkeypatch.delenv("DVC_ROOT")
    monkeypatch.chdir(other)
    assert tracking.repo_root() == other.resolve()


def test_flatten_and_select_stage_params():
    flat = tracking.flatten({"w_coll": 2.1, "trajectory": {"lr": 1e-4, "pairs": {"text-action": 1.0}}, "data": {"dt": 0.1}})
    assert flat == {"w_coll": 2.1, "trajectory.lr": 1e-4, "trajectory.pairs.text-action": 1.0, "data.dt": 0.1}
    assert tracking.select(flat, ("w_coll", "trajectory")) == {k: v for k, v in flat.items() if k != "data.dt"}
    assert tracking.select({"w_c": 1, "w_coll": 2}, ("w_c",)) == {"w_c": 1}


def test_run_lands_in_the_repo_database_with_tags_params_and_metrics(repo, monkeypatch):
    monkeypatch.setenv("DVC_EXP_NAME", "exp-1")
    with tracking.start_run("train-trajectory", {"w_coll": 2.1, "trajectory.lr": 1e-4}) as run:
        run.log_metrics({"val_total": 1.5, "lr": 1e-4}, step=1)
        run.log_metrics({"val_total": 1.2}, step=2)
        (repo / "a.csv").write_text("epoch\n1\n")
        run.log_artifact(repo / "a.csv")
    client = MlflowClient(tracking_uri=f"sqlite:///{repo / 'mlflow.db'}")
    experiment = client.get_experiment_by_name(tracking.EXPERIMENT)
    assert experiment.artifact_location == (repo / "mlartifacts").as_uri()
    (result,) = client.search_runs([experiment.experiment_id])
    assert result.info.status == "FINISHED"
    assert result.data.tags["stage"] == "train-trajectory" and result.data.tags["dvc_exp_name"] == "exp-1"
    assert len(result.data.tags["git_commit"]) in (40, len("unknown"))
    assert result.data.params == {"w_coll": "2.1", "trajectory.lr": "0.0001"}
    assert [m.value for m in client.get_metric_history(result.info.run_id, "val_total")] == [1.5, 1.2]
    assert [a.path for a in client.list_artifacts(result.info.run_id)] == ["a.csv"]
    assert Path(repo / "mlartifacts").is_dir()


def test_failed_stage_marks_its_run_failed_and_disabled_runs_record_nothing(repo):
    with pytest.raises(RuntimeError):
        with tracking.start_run("train-embedding", {}):
            raise RuntimeError("boom")
    with tracking.start_run("train-embedding", {}, enabled=False) as run:
        assert not run.active
        run.log_metrics({"x": 1.0}, step=0)
    client = MlflowClient(tracking_uri=f"sqlite:///{repo / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name(tracking.EXPERIMENT).experiment_id])
    assert [r.info.status for r in runs] == ["FAILED"]


def test_a_run_whose_process_died_is_marked_killed_when_the_next_run_starts(repo):
    client = MlflowClient(tracking_uri=f"sqlite:///{repo / 'mlflow.db'}")
    experiment = tracking.experiment_id(client, repo)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    owner = tracking.owner_tags()
    orphan = client.create_run(experiment, tags={**owner, "zstl.pid": str(dead.pid), "zstl.pid_start": "1"}).info.run_id
    alive = client.create_run(experiment, tags=owner).info.run_id
    elsewhere = client.create_run(experiment, tags={**owner, "zstl.host": "another-host", "zstl.pid": str(dead.pid)}).info.run_id
    with tracking.start_run("train-trajectory", {}):
        assert client.get_run(orphan).info.status == "KILLED"
    assert client.get_run(orphan).info.end_time is not None
    assert client.get_run(alive).info.status == "RUNNING"  # this very process: still alive
    assert client.get_run(elsewhere).info.status == "RUNNING"  # another host's: cannot tell


def test_an_interrupted_stage_marks_its_run_killed(repo):
    with pytest.raises(KeyboardInterrupt):
        with tracking.start_run("train-embedding", {}):
            raise KeyboardInterrupt
    client = MlflowClient(tracking_uri=f"sqlite:///{repo / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name(tracking.EXPERIMENT).experiment_id])
    assert run.info.status == "KILLED" and run.data.tags["zstl.pid"] == str(os.getpid())
