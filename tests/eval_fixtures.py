"""Fixtures shared by the evaluation, plot and predict tests (import them into a test module).

``tiny_models``: untrained tiny checkpoints of both kinds (and a future-protocol one), saved with ``checkpoint.save``
as the training stages save them, so that these tests do not depend on training.
``evaluated``: one run of the evaluate stage on the tiny dataset with those models.
``headline_files``: the evaluate stage's headline file arguments, in one directory, named as dvc.yaml names them.
``params`` and ``zs``: the tiny dataset's params and its zs_instructions set (one sample per category).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import torch

from zstl.models import checkpoint

from zstl.schema import keys
from zstl.config import Params, load_params
from zstl.data.reader import load
from zstl.sim.instructions import CATEGORIES
from zstl.stages import evaluate as evaluate_stage


def _save_untrained(kind: str, params: Params, directory: Path) -> Path:
    """An untrained checkpoint; a stop head, where there is one, says "running" at every step, so
    that the untrained plan runs all 50 steps (and drives into what is ahead)."""
    model = checkpoint.build_model(kind, params)
    running = getattr(getattr(model, "decoder", None), "running", None)
    if running is not None:
        with torch.no_grad():
            running.weight.zero_()
            running.bias.fill_(10.0)
    state = {"kind": kind, "params": checkpoint.params_json(params), "model": model.state_dict()}
    checkpoint.save(directory / checkpoint.BEST, state)
    return directory


@pytest.fixture(scope="session")
def tiny_models(tiny_dataset: dict[str, Path]) -> dict[str, Path]:
    """Untrained checkpoints: ``trajectory`` and ``embedding``, and ``future`` (a trajectory
    model whose params say ``lidar.context: future``)."""
    params = load_params(tiny_dataset["params"])
    root = tiny_dataset["root"] / "models"
    torch.manual_seed(0)
    models = {kind: _save_untrained(kind, params, root / kind) for kind in checkpoint.KINDS}
    future = dataclasses.replace(params, lidar=dataclasses.replace(params.lidar, context="future"))
    models["future"] = _save_untrained("trajectory", future, root / "future")
    return models


HEADLINE = ("trajectory", "safety", "reference", "embedding")


def set_paths(tiny_dataset: dict[str, Path]) -> dict[str, Path]:
    """``evaluate_stage.run``'s keyword arguments for the datasets, in the tiny dataset."""
    split, generated = tiny_dataset["split"], tiny_dataset["generated"]
    return {
        "train": split / "train",
        "val": split / "val",
        "test": split / "test",
        "zs_instructions": generated / "zs_instructions",
        "zs_layouts": generated / "zs_layouts",
        "zs_values": generated / "zs_values",
        "zs_val": generated / "zs_val",
    }


def headline_files(directory: Path) -> dict[str, Path]:
    """``evaluate_stage.run``'s keyword arguments for the headline files, as ``<name>.json`` in ``directory``."""
    return {f"{name}_metrics": directory / f"{name}.json" for name in HEADLINE}


@pytest.fixture(scope="session")
def evaluated(tiny_dataset: dict[str, Path], tiny_models: dict[str, Path]) -> dict[str, Any]:
    """Paths of the evaluate stage's outputs: ``metrics`` (dir), ``eval`` (dir) and the summary it returned."""
    root = tiny_dataset["root"] / "evaluated"
    summary = evaluate_stage.run(
        tiny_dataset["params"],
        **set_paths(tiny_dataset),
        trajectory=tiny_models["trajectory"],
        embedding=tiny_models["embedding"],
        future_trajectory=None,
        **headline_files(root / "metrics"),
        out=root / "eval",
        timings=root / "timings.json",
    )
    return {"metrics": root / "metrics", "eval": root / "eval", "timings": root / "timings.json", "summary": summary}


@pytest.fixture(scope="session")
def params(tiny_dataset: dict[str, Path]) -> Params:
    """The tiny dataset's params."""
    return load_params(tiny_dataset["params"])


@pytest.fixture(scope="session")
def zs(tiny_dataset: dict[str, Path]) -> dict:
    """The zs_instructions set: one sample of each category, in ``CATEGORIES`` order."""
    data = load(tiny_dataset["generated"] / keys.ZS_INSTRUCTIONS)
    assert list(data[keys.CATEGORY]) == list(CATEGORIES)
    return data
