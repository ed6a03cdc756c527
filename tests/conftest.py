"""Shared fixtures: tiny params and a tiny generated dataset, made once per test session."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
import yaml

from zstl.config import params_from_dict
from zstl.data.generation import generate
from zstl.stages import split as split_stage

REPO = Path(__file__).resolve().parents[1]


def tiny_params_dict() -> dict:
    """params.yaml with a dataset and models small enough for unit tests."""
    raw = yaml.safe_load((REPO / "params.yaml").read_text())
    raw = copy.deepcopy(raw)
    raw["world"].update(num_samples=33, zs_instructions_samples=11, zs_layouts_samples=11, zs_values_samples=5, zs_val_samples=11, shard_size=16, workers=1)
    raw["text"]["model"] = "tiny-random-bert"
    for section in ("embedding", "trajectory"):
        raw[section].update(epochs=2, batch_size=8)
    return raw


@pytest.fixture(scope="session", autouse=True)
def mlflow_store(tmp_path_factory: pytest.TempPathFactory) -> str:
    """Every stage a test runs tracks into a session-wide temporary MLflow store, never the
    repo's ``mlflow.db``; a test may point ``MLFLOW_TRACKING_URI`` elsewhere."""
    uri = f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        yield uri


@pytest.fixture
def params_dict() -> dict:
    return tiny_params_dict()


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A generated and split tiny dataset: paths of params.yaml, generated/ and split/."""
    root = tmp_path_factory.mktemp("tiny_dataset")
    params_path = root / "params.yaml"
    params_path.write_text(yaml.safe_dump(tiny_params_dict()))
    generate(params_from_dict(tiny_params_dict()), root / "generated")
    split_stage.run(params_path, root / "generated" / "main", root / "split", root / "split.json")
    return {"params": params_path, "generated": root / "generated", "split": root / "split", "root": root}


@pytest.fixture
def one_thread():
    """Torch on one thread for the test: a tiny model's small kernels gain nothing from more,
    and lose much to thread contention when the machine's other cores are busy."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
