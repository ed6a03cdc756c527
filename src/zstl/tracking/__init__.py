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
  commit, the experiment name and the stage; its params (flattened: ``embedding.pairs.text-depth``),
  those that the stage's ``params:`` in ``dvc.yaml`` names (``stage_params``; every param
  outside a DVC project); its metrics namespaced by the stage (``trajectory/val_total``,
  ``eval/test.pose_success``); its datasets (``mlflow.log_input``) with the DVC hash of each as
  the digest; system metrics (``system/...``) when psutil is installed.
* Only rank 0 tracks: on other ranks ``start_run`` yields a run that does nothing.
* A run ends ``FINISHED``, ``FAILED`` (an exception) or ``KILLED`` (interrupted). A run
  whose process died without ending it (``kill -9``, power loss) is marked ``KILLED``
  when the next run starts: each run is tagged with its host, pid and the pid's start
  time (a pipeline run: its ``dvc`` process's), and a ``RUNNING`` run of this host
  whose process is gone is ended.
* MLflow telemetry is off (``MLFLOW_DISABLE_TELEMETRY``).

Open the UI with ``mlflow ui --backend-store-uri sqlite:///mlflow.db`` at the repo root, then
``http://127.0.0.1:5000/#/experiments/<id>/runs?workflowType=machine_learning`` (``runs_url``).

- ``project``: the repo root (``repo_root``) and its git commit;
- ``params``: params flattened to dotted names, and each stage's share (``stage_params``);
- ``datasets``: the datasets a run logs, with their DVC hashes;
- ``processes``: the ``/proc`` reader: a run's owning process, the ``dvc`` process above;
- ``store``: the tracking URI, the experiment, ``reroot``;
- ``runs``: ``start_run`` and ``Run``, the stage and pipeline runs.

Imports nothing of zstl but ``zstl.core``.
"""

import os

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")  # before MLflow is imported

from zstl.tracking.datasets import dataset_input, dvc_hash  # noqa: E402
from zstl.tracking.params import flatten, select, stage_params  # noqa: E402
from zstl.tracking.processes import owner_tags, pipeline_pid  # noqa: E402
from zstl.tracking.project import git_commit, repo_root  # noqa: E402
from zstl.tracking.runs import PARENT_TAG, STAGE_NOTES, WORKSPACE, Run, namespace, start_run  # noqa: E402
from zstl.tracking.store import (  # noqa: E402
    ARTIFACTS,
    EXPERIMENT,
    EXPERIMENT_NOTE,
    KIND_TAG,
    NOTE_TAG,
    WORKFLOW,
    experiment_id,
    reroot,
    runs_url,
    tracking_uri,
)

__all__ = [
    "ARTIFACTS",
    "EXPERIMENT",
    "EXPERIMENT_NOTE",
    "KIND_TAG",
    "NOTE_TAG",
    "PARENT_TAG",
    "Run",
    "STAGE_NOTES",
    "WORKFLOW",
    "WORKSPACE",
    "dataset_input",
    "dvc_hash",
    "experiment_id",
    "flatten",
    "git_commit",
    "namespace",
    "owner_tags",
    "pipeline_pid",
    "repo_root",
    "reroot",
    "runs_url",
    "select",
    "stage_params",
    "start_run",
    "tracking_uri",
]
