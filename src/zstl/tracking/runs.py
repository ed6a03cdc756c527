"""MLflow runs: one stage run per stage execution, nested in one pipeline run per ``dvc`` process.

``start_run`` opens both (after ending the orphaned runs of dead processes and re-rooting a
copied store), tags them with the git commit, the experiment name, the stage and the owning
process, logs the stage's params and datasets, samples system metrics, and ends both
``FINISHED``, ``FAILED`` or ``KILLED``. ``Run`` logs to a stage run, its metrics prefixed by
the stage's ``namespace``.
"""

from __future__ import annotations

import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping

from mlflow.entities import Metric, Param
from mlflow.tracking import MlflowClient

from zstl.tracking.datasets import dataset_input
from zstl.tracking.processes import owner_tags, pipeline_pid, process_alive, process_start
from zstl.tracking.project import git_commit, repo_root
from zstl.tracking.store import NOTE_TAG, default_uri, experiment_id, reroot, say_where, tracking_uri

WORKSPACE = "workspace"  # the pipeline run's name outside a DVC experiment
STAGE_NOTES = {
    "pipeline": "One execution of the pipeline: every param of params.yaml, the git commit, the headline metrics "
    "of evaluate; its stages are its nested runs.",
    "train-embedding": "Embedding mode: four encoders (depth, LiDAR, text, action) aligned with symmetric InfoNCE "
    "on the train split, validated on val; per-epoch curves and CSV. The checkpoint is DVC's.",
    "train-trajectory": "Trajectory mode: the planner (per-step Gaussian velocity commands and a stop head) trained "
    "on the train split, validated on val; per-epoch curves and CSV. The checkpoint is DVC's (tag zstl.checkpoint).",
    "evaluate": "The planner and the embedding evaluated on val, test, zs_instructions and zs_layouts, open and "
    "closed loop, with no ground-truth length; the planner logged as the model `planner` and registered as "
    "zstl-planner.",
    "plot": "The figures and plots/report.md from evaluate's outputs; the report is linked from the registered "
    "version (tag zstl.report).",
}
PARENT_TAG = "mlflow.parentRunId"
PIPELINE_TAG = "zstl.pipeline"  # host:pid:start of the dvc process that ran the stages
SYSTEM_METRICS_S = 10.0  # sampling interval of the system metrics
_BATCH = 100  # MLflow's limit of params per log_batch call


def namespace(stage: str) -> str:
    """The metric prefix of a stage: ``train-trajectory`` -> ``trajectory``, ``evaluate`` -> ``eval``."""
    return {"evaluate": "eval"}.get(stage, stage.removeprefix("train-"))


def end_orphaned_runs(client: MlflowClient, experiment: str) -> list[str]:
    """Mark ``KILLED`` the ``RUNNING`` runs of this host whose process has died; return their ids."""
    host = socket.gethostname().replace("'", "")
    running = client.search_runs(
        [experiment], filter_string=f"attributes.status = 'RUNNING' and tags.`zstl.host` = '{host}'", max_results=1000
    )
    orphans = []
    for run in running:
        tags = run.data.tags
        if tags.get("zstl.pid", "").isdigit() and not process_alive(int(tags["zstl.pid"]), tags.get("zstl.pid_start", "")):
            client.set_terminated(run.info.run_id, "KILLED", end_time=int(time.time() * 1000))
            orphans.append(run.info.run_id)
    return orphans


class Run:
    """One MLflow stage run (``client`` None: a run that records nothing, on ranks other than 0).

    Metric names are prefixed with ``prefix/``; ``log_headline`` also logs them to the
    pipeline run ``parent_id``.
    """

    def __init__(self, client: MlflowClient | None = None, run_id: str | None = None, prefix: str = "", parent_id: str | None = None) -> None:
        self.client, self.run_id, self.prefix, self.parent_id = client, run_id, prefix, parent_id

    @property
    def active(self) -> bool:
        return self.client is not None

    def log_params(self, params: Mapping[str, Any], run_id: str | None = None) -> None:
        if not self.active:
            return
        items = [Param(k, str(v)) for k, v in params.items()]
        for start in range(0, len(items), _BATCH):
            self.client.log_batch(run_id or self.run_id, params=items[start : start + _BATCH])

    def log_metrics(self, metrics: Mapping[str, float], step: int, run_id: str | None = None) -> None:
        if not self.active:
            return
        stamp = int(time.time() * 1000)
        items = [Metric(f"{self.prefix}/{k}" if self.prefix else k, float(v), stamp, step) for k, v in metrics.items()]
        for start in range(0, len(items), _BATCH):
            self.client.log_batch(run_id or self.run_id, metrics=items[start : start + _BATCH])

    def log_headline(self, metrics: Mapping[str, float]) -> None:
        """Log ``metrics`` to this run and to its pipeline run, where the runs are compared."""
        self.log_metrics(metrics, step=0)
        if self.parent_id:
            self.log_metrics(metrics, step=0, run_id=self.parent_id)

    def log_artifact(self, path: Path, artifact_path: str | None = None) -> None:
        if self.active:
            self.client.log_artifact(self.run_id, str(path), artifact_path)

    def log_datasets(self, datasets: Mapping[str, tuple[Path, str]], root: Path) -> None:
        """``datasets``: split name -> (its path, its context: training, validation, evaluation)."""
        if self.active and datasets:
            inputs = [dataset_input(name, path, context, root) for name, (path, context) in datasets.items()]
            self.client.log_inputs(self.run_id, datasets=inputs)

    def set_tags(self, tags: Mapping[str, str]) -> None:
        if self.active:
            for key, value in tags.items():
                self.client.set_tag(self.run_id, key, value)


def _run_tags(stage: str, commit: str) -> dict[str, str]:
    name = os.environ.get("DVC_EXP_NAME") or WORKSPACE
    note = STAGE_NOTES.get(stage, f"The stage {stage} of the zstl pipeline.")
    return {
        "git_commit": commit, "mlflow.source.git.commit": commit, "dvc_exp_name": name,
        "mlflow.runName": f"{stage} {name}", NOTE_TAG: note,
    }  # fmt: skip


def pipeline_run(client: MlflowClient, experiment: str, params: Mapping[str, Any], commit: str) -> str:
    """The id of the pipeline run of this process's ``dvc`` ancestor: found by its tag, reopened,
    or created with every param."""
    pid = pipeline_pid()
    key = f"{socket.gethostname()}:{pid}:{process_start(pid)}"
    found = client.search_runs([experiment], filter_string=f"tags.`{PIPELINE_TAG}` = '{key}'", max_results=1)
    if found:
        client.update_run(found[0].info.run_id, status="RUNNING")
        return found[0].info.run_id
    tags = {**_run_tags("pipeline", commit), **owner_tags(pid), PIPELINE_TAG: key, "stage": "pipeline"}
    tags["mlflow.runName"] = tags["dvc_exp_name"]
    run_id = client.create_run(experiment, tags=tags).info.run_id
    Run(client, run_id).log_params(params)
    return run_id


def _system_monitor(run_id: str, uri: str, interval: float) -> Any:
    """MLflow's system-metrics sampler on ``run_id``, started; None without psutil or when
    ``MLFLOW_ENABLE_SYSTEM_METRICS_LOGGING`` is false."""
    if os.environ.get("MLFLOW_ENABLE_SYSTEM_METRICS_LOGGING", "true").lower() in ("0", "false", "no"):
        return None
    try:
        import psutil  # noqa: F401
        from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor
    except ImportError:
        return None
    monitor = SystemMetricsMonitor(run_id, sampling_interval=interval, tracking_uri=uri)
    monitor.start()
    return monitor


@contextmanager
def start_run(
    stage: str,
    params: Mapping[str, Any],
    *,
    pipeline_params: Mapping[str, Any] | None = None,
    datasets: Mapping[str, tuple[Path, str]] | None = None,
    enabled: bool = True,
    system_metrics_s: float = SYSTEM_METRICS_S,
) -> Iterator[Run]:
    """A stage run of ``stage`` with ``params`` (already flattened) and ``datasets`` logged,
    nested in this pipeline execution's run (created with ``pipeline_params``, default
    ``params``); both ended FINISHED, FAILED or KILLED. Orphaned runs of dead processes are
    ended first (``end_orphaned_runs``), and a copied repo's store re-rooted (``reroot``)."""
    if not enabled:
        yield Run()
        return
    root = repo_root()
    uri = tracking_uri(root)
    if uri == default_uri(root):
        say_where(root)
        reroot(root)
    client = MlflowClient(tracking_uri=uri)
    commit = git_commit()
    experiment = experiment_id(client)
    end_orphaned_runs(client, experiment)
    parent = pipeline_run(client, experiment, pipeline_params if pipeline_params is not None else params, commit)
    tags = {**_run_tags(stage, commit), **owner_tags(), "stage": stage, PARENT_TAG: parent}
    run = Run(client, client.create_run(experiment, tags=tags).info.run_id, namespace(stage), parent)
    run.log_params(params)
    run.log_datasets(datasets or {}, root)
    monitor = _system_monitor(run.run_id, uri, system_metrics_s)
    status = "FINISHED"
    try:
        yield run
    except Exception:
        status = "FAILED"
        raise
    except BaseException:  # KeyboardInterrupt, SystemExit
        status = "KILLED"
        raise
    finally:
        if monitor is not None:
            monitor.finish()
        client.set_terminated(run.run_id, status)
        client.set_terminated(parent, status)
