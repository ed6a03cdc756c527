import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

from zstl import cli, tracking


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


def test_metrics_files_flatten_to_the_dotted_names_mlflow_logs():
    files = {"trajectory.json": {"test": {"pose_success": 50.0}}, "safety.json": {"safety": {"closed_loop": {"test": {"fallback": 2}}}}}
    flat = {k: v for content in files.values() for k, v in tracking.flatten(content).items()}
    assert flat == {"test.pose_success": 50.0, "safety.closed_loop.test.fallback": 2.0}


def test_flatten_and_select_stage_params():
    flat = tracking.flatten({"w_coll": 2.1, "trajectory": {"lr": 1e-4, "pairs": {"text-action": 1.0}}, "world": {"dt": 0.1}})
    assert flat == {"w_coll": 2.1, "trajectory.lr": 1e-4, "trajectory.pairs.text-action": 1.0, "world.dt": 0.1}
    assert tracking.select(flat, ("w_coll", "trajectory")) == {k: v for k, v in flat.items() if k != "world.dt"}
    assert tracking.select({"w_c": 1, "w_coll": 2}, ("w_c",)) == {"w_c": 1}
    assert tracking.select(flat, None) == flat  # outside a DVC project: every param


def test_stage_params_are_the_params_listed_in_the_projects_dvc_yaml(repo, monkeypatch, tmp_path_factory):
    stages = {"train": {"cmd": "zstl train", "params": ["seed", "world.dt", {"other.yaml": ["x"]}]}, "plot": {"cmd": "zstl plot"}}
    (repo / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages}))
    assert tracking.stage_params("train") == ("seed", "world.dt")  # found from a subdirectory
    assert tracking.stage_params("plot") == ()
    assert tracking.stage_params("absent") is None
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    monkeypatch.chdir(elsewhere)
    assert tracking.stage_params("train") is None  # no dvc.yaml here or above
    monkeypatch.setenv("DVC_ROOT", str(repo))  # as DVC sets it for a stage, --temp and --queue too
    assert tracking.stage_params("train") == ("seed", "world.dt")


@pytest.mark.parametrize("stage", ["train-embedding", "train-trajectory", "evaluate", "plot"])
def test_each_tracked_stage_logs_exactly_its_params_in_the_repos_dvc_yaml(stage, monkeypatch):
    root = Path(__file__).resolve().parents[1]
    monkeypatch.delenv("DVC_ROOT", raising=False)
    monkeypatch.chdir(root / "src")
    listed = yaml.safe_load((root / "dvc.yaml").read_text())["stages"][stage]["params"]
    assert tracking.stage_params(stage) == tuple(listed)


def _client(repo: Path) -> MlflowClient:
    return MlflowClient(tracking_uri=f"sqlite:///{repo / 'mlflow.db'}")


def _runs(client: MlflowClient) -> dict[str, list]:
    """The runs of the zstl experiment by their ``stage`` tag, oldest first."""
    runs: dict[str, list] = {}
    for run in sorted(client.search_runs([client.get_experiment_by_name(tracking.EXPERIMENT).experiment_id]), key=lambda r: r.info.start_time):
        runs.setdefault(run.data.tags["stage"], []).append(run)
    return runs


def test_run_lands_in_the_repo_database_with_tags_params_and_metrics(repo, monkeypatch):
    monkeypatch.setenv("DVC_EXP_NAME", "exp-1")
    with tracking.start_run("train-trajectory", {"w_coll": 2.1, "trajectory.lr": 1e-4}) as run:
        run.log_metrics({"val_total": 1.5, "lr": 1e-4}, step=1)
        run.log_metrics({"val_total": 1.2}, step=2)
        (repo / "a.csv").write_text("epoch\n1\n")
        run.log_artifact(repo / "a.csv")
    client = _client(repo)
    experiment = client.get_experiment_by_name(tracking.EXPERIMENT)
    assert experiment.artifact_location == (repo / "mlartifacts").as_uri()
    assert experiment.tags[tracking.KIND_TAG] == "custom_model_development"  # the UI opens on runs
    (result,) = _runs(client)["train-trajectory"]
    assert result.info.status == "FINISHED" and result.info.run_name == "train-trajectory exp-1"
    assert result.data.tags["dvc_exp_name"] == "exp-1"
    assert len(result.data.tags["git_commit"]) in (40, len("unknown"))
    assert result.data.params == {"w_coll": "2.1", "trajectory.lr": "0.0001"}
    assert [m.value for m in client.get_metric_history(result.info.run_id, "trajectory/val_total")] == [1.5, 1.2]
    assert "val_total" not in result.data.metrics  # namespaced by the stage
    assert [a.path for a in client.list_artifacts(result.info.run_id)] == ["a.csv"]
    assert Path(repo / "mlartifacts").is_dir()


def test_stages_of_one_pipeline_nest_in_one_pipeline_run(repo):
    every = {"w_coll": 2.1, "evaluate.batch_size": 8}
    with tracking.start_run("train-trajectory", {"w_coll": 2.1}, pipeline_params=every) as run:
        run.log_metrics({"val_total": 1.0}, step=1)
    with tracking.start_run("evaluate", {"evaluate.batch_size": 8}, pipeline_params=every) as run:
        run.log_headline({"test.pose_success": 67.5})
    runs = _runs(_client(repo))
    (pipeline,) = runs["pipeline"]  # this process is the pipeline: no dvc above it
    assert pipeline.info.run_name == tracking.WORKSPACE and pipeline.info.status == "FINISHED"
    assert pipeline.data.params == {"w_coll": "2.1", "evaluate.batch_size": "8"}
    assert pipeline.data.metrics == {"eval/test.pose_success": 67.5}  # the headline, compared across pipelines
    for stage in ("train-trajectory", "evaluate"):
        (run,) = runs[stage]
        assert run.data.tags[tracking.PARENT_TAG] == pipeline.info.run_id
    assert runs["evaluate"][0].data.metrics == {"eval/test.pose_success": 67.5}


def test_the_experiment_and_its_runs_are_described(repo):
    with tracking.start_run("evaluate", {}):
        pass
    client = _client(repo)
    experiment = client.get_experiment_by_name(tracking.EXPERIMENT)
    assert experiment.tags[tracking.NOTE_TAG] == tracking.EXPERIMENT_NOTE
    runs = _runs(client)
    for stage in ("pipeline", "evaluate"):
        assert runs[stage][0].data.tags[tracking.NOTE_TAG] == tracking.STAGE_NOTES[stage]
    client.set_experiment_tag(experiment.experiment_id, tracking.NOTE_TAG, "edited in the UI")
    assert tracking.experiment_id(client) == experiment.experiment_id
    assert client.get_experiment(experiment.experiment_id).tags[tracking.NOTE_TAG] == "edited in the UI"  # kept


def test_the_runs_page_is_opened_in_the_model_training_workflow():
    """MLflow 3.18's UI takes the workflow (GenAI or model training) from the URL's ``workflowType``,
    else from the browser's choice (``mlflow.workflowType``, GenAI at first), not from the experiment's
    ``mlflow.experimentKind``: ``runs_url`` names it."""
    assert tracking.runs_url("7") == "http://127.0.0.1:5000/#/experiments/7/runs?workflowType=machine_learning"
    assert tracking.runs_url("7", "http://host:8080/") == "http://host:8080/#/experiments/7/runs?workflowType=machine_learning"
    import mlflow

    bundles = list((Path(mlflow.__file__).parent / "server" / "js" / "build" / "static" / "js").glob("main.*.js"))
    if not bundles:
        pytest.skip("this MLflow has no UI build")
    ui = bundles[0].read_text(errors="replace")
    if '"mlflow.workflowType"' not in ui:
        pytest.skip("this MLflow's UI has no workflow switch")
    assert 'get("workflowType")' in ui and f'MACHINE_LEARNING="{tracking.WORKFLOW}"' in ui


def test_the_pipeline_is_the_nearest_dvc_ancestor(tmp_path):
    """A process under a program named ``dvc`` (as ``dvc repro`` runs a stage: dvc -> shell ->
    zstl) finds that program's pid; one under no dvc finds itself."""
    fake = tmp_path / "dvc"
    child = "import subprocess, sys; subprocess.run([sys.executable, '-c', 'from zstl import tracking; print(tracking.pipeline_pid())'])"
    fake.write_text(f"#!{sys.executable}\nimport os, subprocess, sys\nprint(os.getpid()); sys.stdout.flush()\nsubprocess.run(['sh', '-c', sys.argv[1]])\n")
    fake.chmod(0o755)
    out = subprocess.run([str(fake), f"{sys.executable} -c \"{child}\""], capture_output=True, text=True, check=True)
    dvc_pid, found = out.stdout.split()
    assert found == dvc_pid
    assert tracking.pipeline_pid() == os.getpid()


def test_datasets_are_logged_with_the_hash_dvc_records(repo, tmp_path):
    data = repo / "data" / "train"
    data.mkdir(parents=True)
    (data / "shard-000.parquet").write_bytes(b"rows")
    (data / "meta.json").write_text("{}")
    subprocess.run([sys.executable, "-m", "dvc", "init", "--no-scm", "-q"], cwd=repo, check=True)
    subprocess.run([sys.executable, "-m", "dvc", "add", "-q", "data/train"], cwd=repo, check=True, env={**os.environ, "DVC_NO_ANALYTICS": "1"})
    recorded = yaml.safe_load((repo / "data" / "train.dvc").read_text())["outs"][0]["md5"]
    assert tracking.dvc_hash(data) == recorded and recorded.endswith(".dir")
    with tracking.start_run("train-embedding", {}, datasets={"train": (data, "training")}):
        pass
    (run,) = _runs(_client(repo))["train-embedding"]
    (logged,) = run.inputs.dataset_inputs
    assert (logged.dataset.name, logged.dataset.digest) == ("train", recorded)
    assert json.loads(logged.dataset.source) == {"uri": "data/train"}  # relative to the repo: survives a copy
    assert [(t.key, t.value) for t in logged.tags] == [("mlflow.data.context", "training")]


def test_system_metrics_are_sampled_while_a_stage_runs(repo):
    with tracking.start_run("train-embedding", {}, system_metrics_s=0.2):
        time.sleep(1.0)
    (run,) = _runs(_client(repo))["train-embedding"]
    assert {"system/cpu_utilization_percentage", "system/system_memory_usage_megabytes"} <= set(run.data.metrics)


def test_a_copied_repo_writes_into_its_own_store(repo, tmp_path_factory, capsys):
    with tracking.start_run("train-embedding", {}) as run:
        (repo / "a.csv").write_text("old\n")
        run.log_artifact(repo / "a.csv")
    copy = tmp_path_factory.mktemp("copy") / "repo"
    shutil.copytree(repo, copy)
    original = sorted(p.relative_to(repo) for p in (repo / "mlartifacts").rglob("*"))
    assert cli.main(["mlflow-reroot", "--root", str(copy)]) == 0
    assert "artifact locations moved" in capsys.readouterr().out
    client = _client(copy)
    assert client.get_experiment_by_name(tracking.EXPERIMENT).artifact_location == (copy / "mlartifacts").as_uri()
    for runs in _runs(client).values():
        for old in runs:
            assert old.info.artifact_uri.startswith((copy / "mlartifacts").as_uri())
    (old,) = _runs(client)["train-embedding"]
    assert Path(client.download_artifacts(old.info.run_id, "a.csv", str(tmp_path_factory.mktemp("dl")))).read_text() == "old\n"
    os.chdir(copy)
    with tracking.start_run("train-embedding", {}) as run:
        (copy / "b.csv").write_text("new\n")
        run.log_artifact(copy / "b.csv")
    assert sorted(p.relative_to(repo) for p in (repo / "mlartifacts").rglob("*")) == original  # the original is untouched
    assert len(list((copy / "mlartifacts").rglob("b.csv"))) == 1
    assert cli.main(["mlflow-reroot", "--root", str(copy)]) == 0
    assert "already points" in capsys.readouterr().out


def test_a_store_moved_before_its_first_new_run_is_rerooted_by_the_run(repo, tmp_path_factory):
    with tracking.start_run("train-embedding", {}):
        pass
    moved = tmp_path_factory.mktemp("moved") / "repo"
    shutil.move(repo, moved)
    os.chdir(moved)
    with tracking.start_run("train-embedding", {}) as run:
        (moved / "c.csv").write_text("c\n")
        run.log_artifact(moved / "c.csv")
    assert not repo.exists()
    assert len(list((moved / "mlartifacts").rglob("c.csv"))) == 1


def test_failed_stage_marks_its_run_failed_and_disabled_runs_record_nothing(repo):
    with pytest.raises(RuntimeError):
        with tracking.start_run("train-embedding", {}):
            raise RuntimeError("boom")
    with tracking.start_run("train-embedding", {}, enabled=False) as run:
        assert not run.active
        run.log_metrics({"x": 1.0}, step=0)
    runs = _runs(_client(repo))
    assert [r.info.status for r in runs["train-embedding"]] == ["FAILED"]
    assert [r.info.status for r in runs["pipeline"]] == ["FAILED"]  # no run for the disabled one


def test_a_run_whose_process_died_is_marked_killed_when_the_next_run_starts(repo):
    client = MlflowClient(tracking_uri=f"sqlite:///{repo / 'mlflow.db'}")
    experiment = tracking.experiment_id(client)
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
    runs = _runs(_client(repo))
    (run,), (pipeline,) = runs["train-embedding"], runs["pipeline"]
    assert run.info.status == pipeline.info.status == "KILLED" and run.data.tags["zstl.pid"] == str(os.getpid())
