"""Fixtures for the training tests: tiny training params and both stages trained once.

Import the fixture into a test module (``from train_fixtures import trained``); it
builds on ``tiny_dataset`` from ``conftest.py``. An imported fixture is a separate
fixture in each importing module, so the training itself is memoised here: it runs
once per test session however many modules use it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import tiny_params_dict
from zstl.stages import train_embedding, train_trajectory


def tiny_train_params(**sections: dict) -> dict:
    """Tiny params with 3 quick epochs per stage (no trajectory warm-up, which would take
    2 of the 3); ``sections`` update single sections."""
    raw = tiny_params_dict()
    raw["embedding"].update(epochs=3, batch_size=8, warmup_epochs=1)
    raw["trajectory"].update(epochs=3, batch_size=8, warmup_epochs=0)
    for name, values in sections.items():
        raw[name].update(values)
    return raw


def write_params(path: Path, raw: dict) -> Path:
    path.write_text(yaml.safe_dump(raw))
    return path


def stage_args(stage: str, params: Path, split: Path, out: Path, log_csv: Path, embedding: Path | None = None) -> list[str]:
    """The CLI arguments of a training stage."""
    args = [stage, "--params", str(params), "--train", str(split / "train"), "--val", str(split / "val")]
    args += ["--out", str(out), "--log-csv", str(log_csv)]
    return args + (["--embedding", str(embedding)] if embedding else [])


def run_cli(args: list[str], env: dict[str, str], launcher: list[str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m zstl.cli ARGS`` (or under ``launcher``) with ``env`` added."""
    command = (launcher or [sys.executable]) + ["-m", "zstl.cli", *args]
    return subprocess.run(command, capture_output=True, text=True, env={**os.environ, **env}, timeout=timeout)


_TRAINED: dict[str, Path | str] = {}


@pytest.fixture(scope="session")
def trained(tiny_dataset: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path | str]:
    """Both stages trained in-process on the tiny dataset, tracked in a temporary MLflow store.

    Returns paths ``params``, ``split``, ``embedding``, ``trajectory``, ``embedding_csv``,
    ``trajectory_csv`` and the ``tracking_uri`` of the runs.
    """
    if not _TRAINED:
        _TRAINED.update(_train_both(tiny_dataset, tmp_path_factory))
    return _TRAINED


def _train_both(tiny_dataset: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path | str]:
    root = tmp_path_factory.mktemp("trained")
    params = write_params(root / "params.yaml", tiny_train_params())
    split = tiny_dataset["split"]
    uri = f"sqlite:///{root / 'mlflow.db'}"
    paths = {"embedding": root / "models" / "embedding", "trajectory": root / "models" / "trajectory"}
    csvs = {"embedding_csv": root / "logs" / "embedding.csv", "trajectory_csv": root / "logs" / "trajectory.csv"}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        train_embedding.run(params, split / "train", split / "val", paths["embedding"], csvs["embedding_csv"])
        train_trajectory.run(
            params, split / "train", split / "val", paths["trajectory"], csvs["trajectory_csv"], paths["embedding"]
        )
    return {"params": params, "split": split, "tracking_uri": uri, "root": root, **paths, **csvs}
