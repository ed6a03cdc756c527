"""The trajectory planner as an MLflow pyfunc model: logged, registered, loaded and served.

``PlannerModel`` loads a trajectory checkpoint (``best.pt`` and ``best.pt.sha256``, the
model's artifacts) once and plans for each row of a DataFrame with the string columns
``scene`` (a scene JSON text, the ``zstl predict --scene`` format) and ``instruction``,
through the steps of ``zstl predict`` (``zstl.predict``). It returns one plan per row: a
dict with the fields ``zstl predict`` prints. The optional param ``safety`` (bool,
default ``safety.enabled`` of the checkpoint's params) turns the safety filter on or off.

``mlflow models serve`` answers ``{"predictions": [plan, ...]}``; invalid input is an
``MlflowException`` (HTTP 400, ``INVALID_PARAMETER_VALUE``) whose message names the row
and the problem, as ``zstl predict`` names it.

``publish`` logs the model to a run and registers a version of ``zstl-planner`` with the
alias ``candidate``. Where the artifact store is a local directory, the logged ``best.pt``
is then a hard link to the checkpoint, so its bytes are stored once.
"""

from __future__ import annotations

import filecmp
import hashlib
import importlib.metadata
import os
import re
import warnings
from pathlib import Path
from typing import Any
from urllib.parse import urlparse
from urllib.request import url2pathname

import mlflow
import pandas as pd
from mlflow.entities.model_registry import ModelVersion
from mlflow.exceptions import MlflowException
from mlflow.models import Model, ModelSignature, infer_signature
from mlflow.models.model import ModelInfo
from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE, RESOURCE_ALREADY_EXISTS, ErrorCode
from mlflow.pyfunc import PythonModel, PythonModelContext
from mlflow.tracking import MlflowClient

from zstl.checkpoint import BEST, digest_path, model_from, read_checkpoint
from zstl.errors import UserError
from zstl.models.text import load_tokenizer
from zstl.predict import check_scene_context, checked_instruction, parse_scene_json, plan, scene_sample, summary

SCENE, INSTRUCTION = "scene", "instruction"
CHECKPOINT, CHECKPOINT_SHA256 = "checkpoint", "checkpoint_sha256"
SAFETY = "safety"
MODEL_NAME, ALIAS = "zstl-planner", "candidate"
ARTIFACT_NAME = "planner"
MAX_ALIAS = 255  # MLflow's longest alias

# The scene of the README's ``zstl predict`` section: the logged input example.
EXAMPLE_SCENE = """{
  "arena_size": 8.0,
  "segments": [[-4, -4, 4, -4]],
  "walls": [[0.0, 2.4, 4.0, 0.8, 0.0]],
  "boxes": [[1.5, 0.2, 0.2, 0.3, 0.5]],
  "circles": [[-1.0, -1.0, 0.25]],
  "start": [-2.0, 0.0, 0.0],
  "approach": [[-2.5, 0.0, 0.0], [-2.25, 0.0, 0.0]]
}"""
EXAMPLE_INSTRUCTION = "take the next left"


# ----- the model ----------------------------------------------------------------------


class PlannerModel(PythonModel):
    """``zstl predict`` for a DataFrame of scenes and instructions, the model built once."""

    def load_context(self, context: PythonModelContext) -> None:
        path = Path(context.artifacts[CHECKPOINT])
        state, self.params = read_checkpoint(path, "trajectory")
        check_scene_context(self.params, path)
        self.model = model_from(state, self.params)
        self.tokenizer = load_tokenizer(self.params.text.model)

    def predict(
        self, context: PythonModelContext, model_input: pd.DataFrame, params: dict[str, Any] | None = None
    ) -> list[dict[str, Any]]:
        """One plan per row; an ``MlflowException`` naming the row for the first invalid one."""
        use_safety = bool((params or {}).get(SAFETY, self.params.safety.enabled))
        rows = zip(model_input[SCENE], model_input[INSTRUCTION])
        return [self._plan_row(f"row {i}", scene, text, use_safety) for i, (scene, text) in enumerate(rows)]

    def _plan_row(self, row: str, scene: str, instruction: str, use_safety: bool) -> dict[str, Any]:
        try:
            text = checked_instruction(instruction, self.params, self.tokenizer)
            sample = scene_sample(parse_scene_json(scene, "scene"), self.params, "scene")
        except UserError as exc:
            raise MlflowException(f"{row}: {exc}", INVALID_PARAMETER_VALUE) from None
        return summary(text, sample, plan(self.model, self.params, sample, text, use_safety), self.params)


# ----- logging and registering ----------------------------------------------------------


def example_input() -> pd.DataFrame:
    """The input example: the README's scene and an instruction, one row."""
    return pd.DataFrame({SCENE: [EXAMPLE_SCENE], INSTRUCTION: [EXAMPLE_INSTRUCTION]})


def requirements() -> list[str]:
    """The installed zstl package's own requirements (not its extras): the model's pip requirements.
    zstl itself must be installed where the model is served (``--env-manager local``)."""
    return [r for r in importlib.metadata.requires("zstl") or [] if "extra ==" not in r]


def planner_signature(artifacts: dict[str, str], example: pd.DataFrame) -> ModelSignature:
    """The signature inferred from the example and the plan the checkpoint makes for it; the
    ``safety`` param defaults to the checkpoint's ``safety.enabled``."""
    model = PlannerModel()
    model.load_context(PythonModelContext(artifacts=artifacts, model_config={}))
    output = model.predict(None, example)
    with warnings.catch_warnings():  # candidates_clear is a count: an integer column is meant
        warnings.filterwarnings("ignore", message="Hint: Inferred schema contains integer column", category=UserWarning)
        return infer_signature(example, output, params={SAFETY: model.params.safety.enabled})


def log_planner(client: MlflowClient, run_id: str, checkpoint_dir: Path) -> ModelInfo:
    """Log ``PlannerModel`` with the checkpoint ``checkpoint_dir/best.pt`` (and its hash file) to
    run ``run_id``'s experiment, as a logged model of that run, and hard-link the logged copy.

    The fluent API logs to its own tracking URI: ``mlflow.set_tracking_uri`` it to the client's first.
    """
    checkpoint = Path(checkpoint_dir) / BEST
    artifacts = {CHECKPOINT: str(checkpoint), CHECKPOINT_SHA256: str(digest_path(checkpoint))}
    example = example_input()
    signature = planner_signature(artifacts, example)  # refuses a checkpoint it can't serve before logging
    run = client.get_run(run_id)
    logged = client.create_logged_model(run.info.experiment_id, name=ARTIFACT_NAME, source_run_id=run_id)
    info = Model.log(
        None,  # artifact_path: deprecated, the name is used
        name=ARTIFACT_NAME,
        flavor=mlflow.pyfunc,
        run_id=run_id,
        model_id=logged.model_id,
        python_model=PlannerModel(),
        artifacts=artifacts,
        signature=signature,
        input_example=example,
        pip_requirements=requirements(),
    )
    link_logged_checkpoint(client, logged.model_id, dvc_cache_object(checkpoint))
    return info


def register_planner(client: MlflowClient, info: ModelInfo, name: str = MODEL_NAME, alias: str = ALIAS) -> ModelVersion:
    """A new version of registered model ``name`` from the logged model, with ``alias`` set to it."""
    try:
        client.create_registered_model(name)
    except MlflowException as exc:
        if exc.error_code != ErrorCode.Name(RESOURCE_ALREADY_EXISTS):
            raise
    version = client.create_model_version(name, info.model_uri, run_id=info.run_id, model_id=info.model_id)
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


def publish(client: MlflowClient, run_id: str, checkpoint_dir: Path, tracking_uri: str, alias: str = ALIAS) -> ModelVersion:
    """Log the planner to run ``run_id`` and register it as ``models:/zstl-planner@<alias>``."""
    mlflow.set_tracking_uri(tracking_uri)
    mlflow.set_registry_uri(tracking_uri)
    return register_planner(client, log_planner(client, run_id, checkpoint_dir), alias=alias)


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
