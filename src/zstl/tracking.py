"""MLflow tracking with an embedded default store: no server needed.

* Tracking URI: ``MLFLOW_TRACKING_URI`` when set (a tracking server works unchanged),
  else ``sqlite:///<repo root>/mlflow.db``. The repo root is ``DVC_ROOT`` when DVC
  sets it (``dvc exp run --temp`` and ``--queue`` point it at the parent repo, so
  their runs land in the same database), else the nearest directory above the
  working directory that holds ``dvc.yaml``, else the working directory.
* The experiment ``zstl`` is created with an absolute artifact location,
  ``<repo root>/mlartifacts``, so artifacts never land relative to a temp workspace.
* One run per stage execution, tagged with the git commit, ``DVC_EXP_NAME`` and the
  stage; params flattened (``embedding.pairs.text-depth``); per-epoch metrics.
* Only rank 0 tracks: on other ranks ``start_run`` yields a run that does nothing.
* A run ends ``FINISHED``, ``FAILED`` (an exception) or ``KILLED`` (interrupted). A run
  whose process died without ending it (``kill -9``, power loss) is marked ``KILLED``
  when the next run starts: each run is tagged with its host, pid and the pid's start
  time, and a ``RUNNING`` run of this host whose process is gone is ended.
* MLflow telemetry is off (``MLFLOW_DISABLE_TELEMETRY``).

Open the UI with ``mlflow ui --backend-store-uri sqlite:///mlflow.db`` at the repo root.
"""

from __future__ import annotations

import os
import socket
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")

from mlflow.entities import Metric, Param  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402

EXPERIMENT = "zstl"
_BATCH = 100  # MLflow's limit of params per log_batch call


def repo_root(cwd: Path | None = None) -> Path:
    """``DVC_ROOT``, or the nearest directory holding ``dvc.yaml`` from ``cwd`` up, or ``cwd``."""
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    cwd = (cwd or Path.cwd()).resolve()
    return next((d for d in (cwd, *cwd.parents) if (d / "dvc.yaml").is_file()), cwd)


def tracking_uri(root: Path | None = None) -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{(root or repo_root()) / 'mlflow.db'}"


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


def experiment_id(client: MlflowClient, root: Path) -> str:
    """The ``zstl`` experiment's id, created with an absolute artifact location if new."""
    experiment = client.get_experiment_by_name(EXPERIMENT)
    if experiment is not None:
        return experiment.experiment_id
    return client.create_experiment(EXPERIMENT, artifact_location=(root / "mlartifacts").resolve().as_uri())


def process_start(pid: int) -> str:
    """The start time of process ``pid`` in clock ticks since boot (Linux), so a reused pid is
    told apart; ``""`` where unknown."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return ""


def process_alive(pid: int, started: str) -> bool:
    """Whether process ``pid``, started at ``started`` (``process_start``), is still running."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: it exists
    return not started or process_start(pid) in ("", started)


def owner_tags() -> dict[str, str]:
    """The tags that say which process owns a run."""
    return {"zstl.host": socket.gethostname(), "zstl.pid": str(os.getpid()), "zstl.pid_start": process_start(os.getpid())}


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
    """One MLflow run (``client`` None: a run that records nothing, on ranks other than 0)."""

    def __init__(self, client: MlflowClient | None = None, run_id: str | None = None) -> None:
        self.client, self.run_id = client, run_id

    @property
    def active(self) -> bool:
        return self.client is not None

    def log_params(self, params: Mapping[str, Any]) -> None:
        if not self.active:
            return
        items = [Param(k, str(v)) for k, v in params.items()]
        for start in range(0, len(items), _BATCH):
            self.client.log_batch(self.run_id, params=items[start : start + _BATCH])

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        if not self.active:
            return
        items = [Metric(k, float(v), 0, step) for k, v in metrics.items()]
        for start in range(0, len(items), _BATCH):
            self.client.log_batch(self.run_id, metrics=items[start : start + _BATCH])

    def log_artifact(self, path: Path) -> None:
        if self.active:
            self.client.log_artifact(self.run_id, str(path))


@contextmanager
def start_run(stage: str, params: Mapping[str, Any], *, enabled: bool = True) -> Iterator[Run]:
    """A run of ``stage`` with ``params`` (already flattened) logged; ended FINISHED, FAILED or
    KILLED. Orphaned runs of dead processes are ended first (``end_orphaned_runs``)."""
    if not enabled:
        yield Run()
        return
    root = repo_root()
    client = MlflowClient(tracking_uri=tracking_uri(root))
    commit = git_commit()
    tags = {
        "stage": stage,
        "git_commit": commit,
        "mlflow.source.git.commit": commit,
        "dvc_exp_name": os.environ.get("DVC_EXP_NAME", ""),
        "mlflow.runName": f"{stage} {os.environ.get('DVC_EXP_NAME', '')}".strip(),
    }
    experiment = experiment_id(client, root)
    end_orphaned_runs(client, experiment)
    info = client.create_run(experiment, tags={**tags, **owner_tags()}).info
    run = Run(client, info.run_id)
    run.log_params(params)
    try:
        yield run
    except Exception:
        client.set_terminated(info.run_id, "FAILED")
        raise
    except BaseException:  # KeyboardInterrupt, SystemExit
        client.set_terminated(info.run_id, "KILLED")
        raise
    client.set_terminated(info.run_id, "FINISHED")
