"""MLflow tracking with an embedded default store: no server needed.

* Tracking URI: ``MLFLOW_TRACKING_URI`` when set (a tracking server works unchanged),
  else ``sqlite:///<repo root>/mlflow.db``. The repo root is ``DVC_ROOT`` when DVC
  sets it (``dvc exp run --temp`` and ``--queue`` point it at the parent repo, so
  their runs land in the same database), else the nearest directory above the
  working directory that holds ``dvc.yaml``, else the working directory.
* The experiment ``zstl`` keeps its artifacts in ``<repo root>/mlartifacts``, has a
  description (``mlflow.note.content``) and is tagged as a model-development experiment
  (``mlflow.experimentKind``). MLflow 3.18's UI does not read that tag to choose a page: it
  opens an experiment in the workflow of its sidebar's switch (GenAI, in a fresh browser),
  which the URL's ``workflowType`` overrides; ``runs_url`` is the runs page's. A copied or
  moved repo's store is re-rooted (``reroot``) before its first run writes anything,
  so it never writes into the checkout it was copied from.
* One **pipeline run** per pipeline execution: every stage run by the same ``dvc repro``
  or ``dvc exp run`` process (its nearest ``dvc`` ancestor) is a nested run of it. It
  is named by ``DVC_EXP_NAME``, else ``workspace``, holds every param, and gets the
  headline metrics that ``evaluate`` logs.
* One **stage run** per stage execution, described (``STAGE_NOTES``), tagged with the git
  commit, the experiment name and the stage; its params (flattened: ``embedding.pairs.text-depth``); its
  metrics namespaced by the stage (``trajectory/val_total``, ``eval/test.pose_success``);
  its datasets (``mlflow.log_input``) with the DVC hash of each as the digest; system
  metrics (``system/...``) when psutil is installed.
* Only rank 0 tracks: on other ranks ``start_run`` yields a run that does nothing.
* A run ends ``FINISHED``, ``FAILED`` (an exception) or ``KILLED`` (interrupted). A run
  whose process died without ending it (``kill -9``, power loss) is marked ``KILLED``
  when the next run starts: each run is tagged with its host, pid and the pid's start
  time (a pipeline run: its ``dvc`` process's), and a ``RUNNING`` run of this host
  whose process is gone is ended.
* MLflow telemetry is off (``MLFLOW_DISABLE_TELEMETRY``).

Open the UI with ``mlflow ui --backend-store-uri sqlite:///mlflow.db`` at the repo root, then
``http://127.0.0.1:5000/#/experiments/<id>/runs?workflowType=machine_learning`` (``runs_url``).
"""

from __future__ import annotations

import json
import os
import sys
import socket
import sqlite3
import subprocess
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")

from mlflow.entities import Dataset, DatasetInput, InputTag, Metric, Param  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402

EXPERIMENT = "zstl"
ARTIFACTS = "mlartifacts"
WORKSPACE = "workspace"  # the pipeline run's name outside a DVC experiment
KIND_TAG, KIND = "mlflow.experimentKind", "custom_model_development"  # model training, not GenAI traces
NOTE_TAG = "mlflow.note.content"  # the description the UI shows for an experiment or a run
WORKFLOW = "machine_learning"  # the UI's "Model training" workflow, as its URLs name it
EXPERIMENT_NOTE = (
    "The zstl pipeline (DVC): one pipeline run per `dvc repro` or `dvc exp run`, named after the DVC experiment, "
    "with every param and the headline metrics; its stages are nested runs. The planner that evaluate registers "
    "is `zstl-planner`."
)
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


# ----- where ------------------------------------------------------------------------------


def repo_root(cwd: Path | None = None) -> Path:
    """``DVC_ROOT``, or the nearest directory holding ``dvc.yaml`` from ``cwd`` up, or ``cwd``."""
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    cwd = (cwd or Path.cwd()).resolve()
    return next((d for d in (cwd, *cwd.parents) if (d / "dvc.yaml").is_file()), cwd)


def default_uri(root: Path) -> str:
    return f"sqlite:///{root / 'mlflow.db'}"


def tracking_uri(root: Path | None = None) -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or default_uri(root or repo_root())


def _say_where(root: Path) -> None:
    """Outside a DVC project, the default store is the working directory's: say so."""
    if not (root / "dvc.yaml").is_file():
        print(
            f"tracking: no dvc.yaml in {root} or above; the MLflow runs go to {root / 'mlflow.db'} and {root / 'mlartifacts'} "
            "(set MLFLOW_TRACKING_URI to choose)",
            file=sys.stderr,
        )


def namespace(stage: str) -> str:
    """The metric prefix of a stage: ``train-trajectory`` -> ``trajectory``, ``evaluate`` -> ``eval``."""
    return {"evaluate": "eval"}.get(stage, stage.removeprefix("train-"))


# ----- params and provenance --------------------------------------------------------------


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings as one level with dotted keys."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def select(flat: Mapping[str, Any], sections: Sequence[str]) -> dict[str, Any]:
    """The entries of ``flat`` named by ``sections``: a key or a prefix ending at a dot."""
    return {k: v for k, v in flat.items() if any(k == s or k.startswith(f"{s}.") for s in sections)}


def git_commit() -> str:
    """HEAD of the git repository around the working directory, or ``unknown``."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip()


def dvc_hash(path: Path) -> str:
    """DVC's md5 of a file or directory (``<md5>.dir``), as ``dvc.lock`` records it."""
    from dvc_data.hashfile.build import build
    from dvc_data.hashfile.db import HashFileDB
    from dvc_objects.fs.local import LocalFileSystem

    fs = LocalFileSystem()
    with tempfile.TemporaryDirectory() as scratch:
        _, _, obj = build(HashFileDB(fs, scratch), str(path), fs, "md5", dry_run=True)
    return obj.hash_info.value


def dataset_input(name: str, path: Path, context: str, root: Path) -> DatasetInput:
    """A dataset as MLflow records it: named by its split, digest = its DVC hash, source its
    path as ``dvc.yaml`` names it (relative to the workspace, or else to the repo root)."""
    path, full = Path(path), Path(path).resolve()
    source = full.relative_to(root).as_posix() if path.is_absolute() and full.is_relative_to(root) else path.as_posix()
    files = [p for p in full.rglob("*") if p.is_file()] if full.is_dir() else [full]
    profile = {"files": len(files), "bytes": sum(p.stat().st_size for p in files)}
    dataset = Dataset(name, dvc_hash(full), "local", json.dumps({"uri": source}), profile=json.dumps(profile))
    return DatasetInput(dataset, tags=[InputTag("mlflow.data.context", context)])


# ----- processes --------------------------------------------------------------------------


def _stat(pid: int, field: int) -> str:
    """Field ``field`` of ``/proc/<pid>/stat`` after the command name (0: the state), or ``""``."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[field]
    except (OSError, IndexError):
        return ""


def process_start(pid: int) -> str:
    """The start time of process ``pid`` in clock ticks since boot (Linux), so a reused pid is
    told apart; ``""`` where unknown."""
    return _stat(pid, 19)


def _parent_pid(pid: int) -> int:
    parent = _stat(pid, 1)
    return int(parent) if parent.isdigit() else 0


def _is_dvc(pid: int) -> bool:
    """Whether process ``pid`` is the DVC command line (``dvc ...`` or ``python -m dvc ...``)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    names = [Path(a.decode(errors="replace")).name for a in argv[:3]]
    return "dvc" in names[:2] or names[1:3] == ["-m", "dvc"]


def pipeline_pid(pid: int | None = None) -> int:
    """The nearest ``dvc`` ancestor of ``pid`` (default: this process), else ``pid`` itself."""
    pid = pid or os.getpid()
    ancestor = _parent_pid(pid)
    while ancestor > 1:
        if _is_dvc(ancestor):
            return ancestor
        ancestor = _parent_pid(ancestor)
    return pid


def process_alive(pid: int, started: str) -> bool:
    """Whether process ``pid``, started at ``started`` (``process_start``), is still running."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: it exists
    return not started or process_start(pid) in ("", started)


def owner_tags(pid: int | None = None) -> dict[str, str]:
    """The tags that say which process owns a run."""
    pid = pid or os.getpid()
    return {"zstl.host": socket.gethostname(), "zstl.pid": str(pid), "zstl.pid_start": process_start(pid)}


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


# ----- the store --------------------------------------------------------------------------

# Where the sqlite store records artifact locations: (table, column).
_LOCATIONS = (
    ("experiments", "artifact_location"),
    ("runs", "artifact_uri"),
    ("logged_models", "artifact_location"),
    ("model_versions", "source"),
    ("model_versions", "storage_location"),
)


def reroot(root: Path) -> tuple[Path | None, int]:
    """Point the artifact locations of ``<root>/mlflow.db`` that lie in another checkout's
    ``mlartifacts`` at ``<root>/mlartifacts``. Returns (the old root or None, rows changed).

    Run after copying or moving the repo; ``start_run`` does it before it writes anything.
    """
    root = root.resolve()
    db = root / "mlflow.db"
    if not db.is_file():
        return None, 0
    with sqlite3.connect(db) as conn:
        row = conn.execute("SELECT artifact_location FROM experiments WHERE name = ?", (EXPERIMENT,)).fetchone()
        new = (root / ARTIFACTS).as_uri()
        if row is None or not row[0].startswith("file://") or not row[0].endswith(f"/{ARTIFACTS}") or row[0] == new:
            return None, 0
        old = row[0]
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        changed = 0
        for table, column in _LOCATIONS:
            if table not in tables:
                continue
            for before, after in ((old, new), (old.removeprefix("file://"), str(root / ARTIFACTS))):
                changed += conn.execute(
                    f"UPDATE {table} SET {column} = ? || substr({column}, ?) WHERE substr({column}, 1, ?) = ?",
                    (after, len(before) + 1, len(before), before),
                ).rowcount
    return Path(old.removeprefix("file://")).parent, changed


def artifact_root(uri: str) -> str | None:
    """Where a new experiment keeps its artifacts: ``mlartifacts`` beside a SQLite store's file,
    else (a tracking server) the server's default."""
    if not uri.startswith("sqlite:///"):
        return None
    return (Path(uri.removeprefix("sqlite:///")).resolve().parent / ARTIFACTS).as_uri()


def experiment_id(client: MlflowClient) -> str:
    """The ``zstl`` experiment's id, created if new (``artifact_root``), tagged as a
    model-development experiment and described (a description edited in the UI is kept)."""
    experiment = client.get_experiment_by_name(EXPERIMENT)
    if experiment is None:
        experiment_id = client.create_experiment(EXPERIMENT, artifact_location=artifact_root(client.tracking_uri))
    else:
        experiment_id = experiment.experiment_id
    tags = experiment.tags if experiment is not None else {}
    if tags.get(KIND_TAG) != KIND:
        client.set_experiment_tag(experiment_id, KIND_TAG, KIND)
    if not tags.get(NOTE_TAG):
        client.set_experiment_tag(experiment_id, NOTE_TAG, EXPERIMENT_NOTE)
    return experiment_id


def runs_url(experiment: str, server: str = "http://127.0.0.1:5000") -> str:
    """The UI's page of the runs of experiment id ``experiment``, in its model-training workflow
    whatever the browser last chose (MLflow 3.18 opens an experiment in a fresh browser on GenAI
    pages, whatever its ``mlflow.experimentKind``)."""
    return f"{server.rstrip('/')}/#/experiments/{experiment}/runs?workflowType={WORKFLOW}"


# ----- runs -------------------------------------------------------------------------------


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
        _say_where(root)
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
