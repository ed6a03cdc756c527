"""What the evaluate stage reads: the evaluated sets, the training set's columns and the models."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from zstl.core.errors import UserError
from zstl.data.reader import load
from zstl.models.checkpoint import load_model
from zstl.schema import keys, names

# val and zs_val: for choosing configurations; the others are reported only
SETS = (names.VAL, names.TEST, names.ZS_INSTRUCTIONS, names.ZS_LAYOUTS, names.ZS_VALUES, names.ZS_VAL)
CONTEXTS = {
    names.VAL: "validation",
    names.TEST: "testing",
    names.ZS_INSTRUCTIONS: "zero-shot",
    names.ZS_LAYOUTS: "zero-shot",
    names.ZS_VALUES: "zero-shot",
    names.ZS_VAL: "validation",
}
TRAIN_COLUMNS = (keys.CATEGORY, keys.TASK_PARAMS, keys.ACTIONS)  # the blind baseline's and the zero-shot prompts'


@dataclass(frozen=True)
class Inputs:
    """Everything evaluate evaluates, loaded."""

    paths: dict[str, Path]  # set name -> its directory
    sets: dict[str, dict[str, Any]]  # set name -> its columns
    training_data: Path  # the training split
    train: dict[str, Any]  # its TRAIN_COLUMNS
    models: dict[str, tuple[torch.nn.Module, str]]  # row name -> (trajectory model, its lidar.context)
    embedding_model: tuple[torch.nn.Module, str]  # (embedding model, its lidar.context)

    @property
    def datasets(self) -> dict[str, tuple[Path, str]]:
        """The sets as the stage's MLflow run logs them: set name -> (directory, context)."""
        return {s: (path, CONTEXTS[s]) for s, path in self.paths.items()}


def trajectory_models(trajectory_dir: Path, future_trajectory: Path | None) -> dict[str, tuple[Any, str]]:
    """The model's row and, given ``future_trajectory`` (which must be trained on ``lidar.context:
    future``), the future-LiDAR model's."""
    model, model_params = load_model(trajectory_dir, "trajectory")
    models = {names.MODEL: (model, model_params.lidar.context)}
    if future_trajectory is not None:
        future, future_params = load_model(future_trajectory, "trajectory")
        if future_params.lidar.context != "future":
            raise UserError(
                f"--future-trajectory {future_trajectory} was trained with lidar.context={future_params.lidar.context}, expected future"
            )
        models[names.FUTURE_MODEL] = (future, "future")
    return models


def load_inputs(
    paths: dict[str, Path], training_data: Path, trajectory: Path, embedding: Path, future_trajectory: Path | None
) -> Inputs:
    """The evaluated sets (``paths``: each of ``SETS`` to its directory), the training split's columns,
    the embedding model and the trajectory models (``trajectory_models``)."""
    if set(paths) != set(SETS):
        raise ValueError(f"evaluate reads the sets {list(SETS)}, got {sorted(paths)}")
    sets = {s: load(paths[s]) for s in SETS}
    train = load(training_data, columns=list(TRAIN_COLUMNS))
    embedding_model, embedding_params = load_model(embedding, "embedding")
    models = trajectory_models(trajectory, future_trajectory)
    return Inputs({s: paths[s] for s in SETS}, sets, training_data, train, models, (embedding_model, embedding_params.lidar.context))
