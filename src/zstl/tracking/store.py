"""Where the runs are stored: the tracking URI, the ``zstl`` experiment and its artifacts.

The default store is ``sqlite:///<repo root>/mlflow.db`` with the artifacts in
``<repo root>/mlartifacts``; ``reroot`` points a copied or moved store at its new checkout.
"""

from __future__ import annotations

import os
import sqlite3
import sys
from pathlib import Path

from mlflow.tracking import MlflowClient

from zstl.tracking.project import repo_root

EXPERIMENT = "zstl"
ARTIFACTS = "mlartifacts"
KIND_TAG, KIND = "mlflow.experimentKind", "custom_model_development"  # model training, not GenAI traces
NOTE_TAG = "mlflow.note.content"  # the description the UI shows for an experiment or a run
WORKFLOW = "machine_learning"  # the UI's "Model training" workflow, as its URLs name it
EXPERIMENT_NOTE = (
    "The zstl pipeline (DVC): one pipeline run per `dvc repro` or `dvc exp run`, named after the DVC experiment, "
    "with every param and the headline metrics; its stages are nested runs. The planner that evaluate registers "
    "is `zstl-planner`."
)

# Where the sqlite store records artifact locations: (table, column).
_LOCATIONS = (
    ("experiments", "artifact_location"),
    ("runs", "artifact_uri"),
    ("logged_models", "artifact_location"),
    ("model_versions", "source"),
    ("model_versions", "storage_location"),
)


def default_uri(root: Path) -> str:
    return f"sqlite:///{root / 'mlflow.db'}"


def tracking_uri(root: Path | None = None) -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or default_uri(root or repo_root())


def say_where(root: Path) -> None:
    """Outside a DVC project, the default store is the working directory's: say so."""
    if not (root / "dvc.yaml").is_file():
        print(
            f"tracking: no dvc.yaml in {root} or above; the MLflow runs go to {root / 'mlflow.db'} and {root / 'mlartifacts'} "
            "(set MLFLOW_TRACKING_URI to choose)",
            file=sys.stderr,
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
