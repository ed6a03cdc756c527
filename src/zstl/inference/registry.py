"""The planner in MLflow's registry: logged to a run, registered, documented and aliased.

``publish`` logs the planner (``serving.PlannerModel``) to a run and registers a version of
``zstl-planner`` with the alias ``candidate`` (``alias_for``: a DVC experiment's name under
``dvc exp run``), documented: its model card (``zstl.inference.model_card``) is the logged model's
``model_card.md`` and the version's description, and its tags hold the headline metrics,
the DVC hash of each dataset, the git commit and the hashes of the params and the checkpoint
(``documentation``). ``link_report`` tags it with the plot stage's report. Where the
artifact store is a local directory, the logged ``best.pt`` is a hard link to the
checkpoint, so its bytes are stored once.
"""

from __future__ import annotations

import filecmp
import hashlib
import os
import re
import tempfile
from pathlib import Path
from typing import Any
from urllib.parse import urlparse
from urllib.request import url2pathname

import mlflow
from mlflow.entities.model_registry import ModelVersion
from mlflow.exceptions import MlflowException
from mlflow.models import Model
from mlflow.models.model import ModelInfo
from mlflow.protos.databricks_pb2 import (
    INVALID_PARAMETER_VALUE, RESOURCE_ALREADY_EXISTS, RESOURCE_DOES_NOT_EXIST, ErrorCode,
)  # fmt: skip
from mlflow.tracking import MlflowClient

from zstl import tracking
from zstl.core.errors import UserError
from zstl.inference import model_card
from zstl.inference.serving import CHECKPOINT, checkpoint_digest, planner_model
from zstl.models.checkpoint import BEST, params_json, read_checkpoint

MODEL_NAME, ALIAS = "zstl-planner", "candidate"
ARTIFACT_NAME = "planner"
MAX_ALIAS = 255  # MLflow's longest alias
REPORT_TAG = "zstl.report"
MODEL_DESCRIPTION = (
    "The zstl trajectory planner: one scene (JSON) and one instruction in, a 50-step velocity plan out, "
    "screened by a LiDAR safety filter. Each version's description is its model card. `@candidate` is the "
    "planner of the workspace's latest `dvc repro`; a DVC experiment's is `@<its name>`."
)


# ----- logging and registering ----------------------------------------------------------


def log_planner(client: MlflowClient, run_id: str, checkpoint_dir: Path) -> ModelInfo:
    """Log ``PlannerModel`` with the checkpoint ``checkpoint_dir/best.pt`` (and its hash file) to
    run ``run_id``'s experiment, as a logged model of that run, and hard-link the logged copy.

    The fluent API logs to its own tracking URI: ``mlflow.set_tracking_uri`` it to the client's first.
    """
    checkpoint = Path(checkpoint_dir) / BEST
    model = planner_model(checkpoint)  # refuses a checkpoint it can't serve before logging
    run = client.get_run(run_id)
    logged = client.create_logged_model(run.info.experiment_id, name=ARTIFACT_NAME, source_run_id=run_id)
    info = Model.log(
        None,  # artifact_path: deprecated, the name is used
        name=ARTIFACT_NAME,
        flavor=mlflow.pyfunc,
        run_id=run_id,
        model_id=logged.model_id,
        **model,
    )
    link_logged_checkpoint(client, logged.model_id, dvc_cache_object(checkpoint))
    return info


def register_planner(
    client: MlflowClient,
    info: ModelInfo,
    name: str = MODEL_NAME,
    alias: str = ALIAS,
    description: str | None = None,
    tags: dict[str, str] | None = None,
) -> ModelVersion:
    """A new version of registered model ``name`` from the logged model, with ``description`` and
    ``tags``, and ``alias`` set to it. A registered model without a description gets ``MODEL_DESCRIPTION``."""
    try:
        client.create_registered_model(name, description=MODEL_DESCRIPTION)
    except MlflowException as exc:
        if exc.error_code != ErrorCode.Name(RESOURCE_ALREADY_EXISTS):
            raise
        if not client.get_registered_model(name).description:
            client.update_registered_model(name, description=MODEL_DESCRIPTION)
    version = client.create_model_version(
        name, info.model_uri, run_id=info.run_id, tags=tags, description=description, model_id=info.model_id
    )
    client.set_registered_model_alias(name, alias, version.version)
    return version


def alias_for(experiment: str | None) -> str:
    """The alias a new version gets: ``candidate`` for the workspace's pipeline, the DVC
    experiment's name for an experiment's (``dvc exp run``), so a sweep does not move
    ``candidate`` and each experiment's planner stays servable as ``@<name>``.

    A name MLflow would refuse as an alias (``v1``, ``latest``, ``candidate`` itself, or one
    with characters other than letters, digits, ``_`` and ``-``) becomes ``exp-<name>``, its
    other characters replaced by ``-``."""
    if not experiment:
        return ALIAS
    if re.fullmatch(r"[\w-]+", experiment) and not re.fullmatch(r"[vV]\d+|latest|candidate", experiment, re.IGNORECASE):
        return experiment[:MAX_ALIAS]
    return ("exp-" + re.sub(r"[^\w-]", "-", experiment))[:MAX_ALIAS]


def publish(
    client: MlflowClient,
    run_id: str,
    checkpoint_dir: Path,
    tracking_uri: str,
    alias: str = ALIAS,
    *,
    summary: dict[str, Any] | None = None,
    headline: dict[str, Any] | None = None,
    training_data: Path | None = None,
) -> ModelVersion:
    """Log the planner to run ``run_id`` and register it as ``models:/zstl-planner@<alias>``, with
    its model card and tags (``documentation``): ``summary`` is evaluate's (``summary.json``),
    ``headline`` the headline metrics files' contents by name (``summary.metrics_files``), ``training_data`` the split the
    planner was trained on."""
    mlflow.set_tracking_uri(tracking_uri)
    mlflow.set_registry_uri(tracking_uri)
    info = log_planner(client, run_id, checkpoint_dir)
    card, tags = documentation(client, run_id, Path(checkpoint_dir) / BEST, summary, headline or {}, training_data)
    card_uri = log_card(client, info.model_id, card)
    return register_planner(client, info, alias=alias, description=model_card.description(card, card_uri), tags=tags)


def publish_from_stage(
    run: tracking.Run, checkpoint_dir: Path, summary: dict[str, Any], headline: dict[str, Any], training_data: Path
) -> tuple[ModelVersion, str]:
    """``publish`` from a stage's MLflow ``run``, aliased for this workspace or DVC experiment
    (``alias_for`` of ``DVC_EXP_NAME``): the version and its alias. An MLflow failure is one
    ``UserError`` naming the model and the alias."""
    alias = alias_for(os.environ.get("DVC_EXP_NAME"))
    client, uri = run.client, run.client.tracking_uri
    try:
        version = publish(
            client, run.run_id, checkpoint_dir, uri, alias, summary=summary, headline=headline, training_data=training_data
        )
        return version, alias
    except MlflowException as exc:
        raise UserError(f"registering the planner as {MODEL_NAME}@{alias} failed: {exc.message}") from None


def documentation(
    client: MlflowClient,
    run_id: str,
    checkpoint: Path,
    summary: dict[str, Any] | None,
    headline: dict[str, Any],
    training_data: Path | None,
) -> tuple[str, dict[str, str]]:
    """The model card and the version's tags: the headline metrics as evaluate logs them
    (``eval/test.pose_success``), the DVC hash of each dataset (``zstl.data.<name>``: the training
    split as ``train``, then the sets run ``run_id`` logged), the run's git commit and the SHA-256
    of the checkpoint's params and of the checkpoint."""
    run = client.get_run(run_id)
    datasets = {"train": tracking.dvc_hash(Path(training_data))} if training_data is not None else {}
    datasets.update({d.dataset.name: d.dataset.digest for d in run.inputs.dataset_inputs})
    _, params = read_checkpoint(checkpoint, "trajectory")
    digest = checkpoint_digest(checkpoint)
    provenance = {
        "zstl.git_commit": run.data.tags.get("git_commit") or tracking.git_commit(),
        "zstl.params_sha256": hashlib.sha256(params_json(params).encode()).hexdigest(),
        "zstl.checkpoint_sha256": digest,
    }
    prefix = tracking.namespace("evaluate")
    metrics = {k: v for content in headline.values() for k, v in tracking.flatten(content).items()}
    tags = {f"{prefix}/{k}": f"{float(v):.4g}" for k, v in metrics.items()}
    tags.update({f"zstl.data.{name}": digest for name, digest in datasets.items()})
    tags.update(provenance)
    return model_card.model_card(summary, params, datasets, provenance), tags


def log_card(client: MlflowClient, model_id: str, card: str) -> str:
    """Log ``card`` as ``model_card.md`` of the logged model ``model_id``; its URI."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / model_card.CARD_FILE
        path.write_text(card, encoding="utf-8")
        client.log_model_artifact(model_id, str(path))
    return f"{client.get_logged_model(model_id).artifact_location.rstrip('/')}/{model_card.CARD_FILE}"


def link_report(client: MlflowClient, run_id: str, artifact_file: str, alias: str = ALIAS) -> ModelVersion | None:
    """Tag the version that ``alias`` points at with the URI of run ``run_id``'s artifact
    ``artifact_file`` (``zstl.report``); None, and nothing tagged, where no version has the alias."""
    try:
        version = client.get_model_version_by_alias(MODEL_NAME, alias)
    except MlflowException as exc:
        if exc.error_code not in (ErrorCode.Name(RESOURCE_DOES_NOT_EXIST), ErrorCode.Name(INVALID_PARAMETER_VALUE)):
            raise
        return None
    uri = f"{client.get_run(run_id).info.artifact_uri.rstrip('/')}/{artifact_file}"
    client.set_model_version_tag(MODEL_NAME, version.version, REPORT_TAG, uri)
    return client.get_model_version(MODEL_NAME, version.version)


# ----- storing the checkpoint once ------------------------------------------------------


def local_directory(uri: str) -> Path | None:
    """The directory of a ``file:`` URI or a plain path; None for a remote store."""
    parsed = urlparse(uri)
    if parsed.scheme not in ("", "file") or parsed.netloc not in ("", "localhost"):
        return None
    return Path(url2pathname(parsed.path))


def dvc_cache_object(path: Path) -> Path:
    """The file in the DVC cache that holds ``path``'s bytes (a DVC output's stored copy), where
    ``path`` is in a DVC project whose cache has it; else ``path`` itself."""
    from dvc.exceptions import NotDvcRepoError
    from dvc.repo import Repo

    try:
        with Repo(Repo.find_root(str(Path(path).resolve().parent))) as repo:
            stored = Path(repo.cache.local.oid_to_path(hashlib.md5(Path(path).read_bytes()).hexdigest()))
    except (NotDvcRepoError, OSError):
        return Path(path)
    return stored if stored.is_file() and stored.stat().st_size == Path(path).stat().st_size else Path(path)


def link_logged_checkpoint(client: MlflowClient, model_id: str, checkpoint: Path) -> bool:
    """Make the logged model's copy of ``checkpoint`` a hard link to it, where its artifacts are local."""
    directory = local_directory(client.get_logged_model(model_id).artifact_location)
    if directory is None:
        return False
    flavor = Model.load(directory).flavors["python_function"]
    return link_copy(directory / flavor["artifacts"][CHECKPOINT]["path"], checkpoint)


def link_copy(copy: Path, source: Path) -> bool:
    """Replace ``copy``, a file with the bytes of ``source``, by a hard link to ``source``, atomically
    (a link at a temporary name renamed over it). False, and ``copy`` left as it is, where the link
    can't be made (another filesystem, no permission) or the bytes differ."""
    if copy.is_file() and os.path.samefile(copy, source):
        return True
    if not copy.is_file() or not filecmp.cmp(copy, source, shallow=False):
        return False
    tmp = copy.with_name(f".{copy.name}.{os.getpid()}.link")
    try:
        os.link(source, tmp)
        os.replace(tmp, copy)
    except OSError:
        tmp.unlink(missing_ok=True)
        return False
    return True
