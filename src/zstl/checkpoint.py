"""Checkpoints: atomic save, ``weights_only`` load, RNG states, and ``load_model``.

A model directory (``--out`` of a training stage) holds:

* ``last.pt``: the resume state after the latest epoch: model, optimizer, scheduler
  and AMP scaler state dicts, every rank's RNG states (python, numpy, torch, CUDA),
  the epoch count, the best score, the per-epoch history, the params as JSON and
  the run's fingerprint (a hash of params and data; a different one is not resumed);
* ``best.pt``: the model with the lowest validation loss, its params and metrics.

Everything stored is tensors or plain containers of primitives, so both load with
``torch.load(weights_only=True)``. Saving writes a temporary file in the same
directory and renames it over the target: a crash never leaves a partial checkpoint.
"""

from __future__ import annotations

import json
import os
import random
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from zstl.config import Params, params_from_dict, to_dict
from zstl.errors import UserError
from zstl.models import build_embedding_model, build_trajectory_model

BEST = "best.pt"
LAST = "last.pt"
KINDS = ("embedding", "trajectory")


class CheckpointError(UserError, RuntimeError):
    """A checkpoint is missing, unreadable or of the wrong kind."""


def save(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` to a temporary file beside ``path``, then rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def remove_stale(directory: Path) -> None:
    """Delete ``best.pt``, ``last.pt`` and leftover temporary files of a previous run."""
    for name in (BEST, LAST):
        (directory / name).unlink(missing_ok=True)
    for tmp in directory.glob(".*.pt.*.tmp"):
        tmp.unlink()


def load(path: Path) -> dict[str, Any]:
    """A checkpoint's contents on the CPU; ``CheckpointError`` if it can't be read."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path} (train the model first, e.g. `dvc repro`)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors have no common base class
        raise CheckpointError(f"cannot read checkpoint {path}: {exc.__class__.__name__}: {exc}") from None


def params_json(params: Params) -> str:
    return json.dumps(to_dict(params), sort_keys=True)


def params_of(state: dict[str, Any]) -> Params:
    return params_from_dict(json.loads(state["params"]))


def rng_state() -> dict[str, Any]:
    """This process's RNG states as tensors and primitives (``weights_only``-loadable)."""
    version, internal, gauss = random.getstate()
    _, mt, pos, has_gauss, cached = np.random.get_state()
    return {
        "python": [version, torch.tensor(internal, dtype=torch.int64), gauss],
        "numpy": [torch.from_numpy(mt.astype(np.int64)), pos, has_gauss, cached],
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore states saved by ``rng_state``."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal.tolist()), gauss))
    mt, pos, has_gauss, cached = state["numpy"]
    np.random.set_state(("MT19937", mt.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


FROZEN_TEXT_PREFIX = "text.backbone."


def model_state(model: nn.Module, params: Params) -> dict[str, Any]:
    """The state dict to save: without a frozen text backbone, which ``text.model``
    rebuilds exactly (pretrained weights, or the seeded tiny model). This keeps the
    ~90 MB MiniLM (~440 MB bert-base) out of every checkpoint."""
    state = model.state_dict()
    if params.text.freeze:
        state = {k: v for k, v in state.items() if not k.startswith(FROZEN_TEXT_PREFIX)}
    return state


def restore_model(model: nn.Module, state: dict[str, Any], params: Params) -> None:
    """Load a ``model_state`` into ``model``; only a frozen text backbone may be absent."""
    missing, unexpected = model.load_state_dict(state, strict=False)
    missing = [k for k in missing if not (params.text.freeze and k.startswith(FROZEN_TEXT_PREFIX))]
    if missing or unexpected:
        raise CheckpointError(f"checkpoint does not match the model: missing {missing[:5]}, unexpected {unexpected[:5]}")


def build_model(kind: str, params: Params) -> nn.Module:
    """A freshly initialised model of ``kind`` (``embedding`` or ``trajectory``)."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {list(KINDS)}, got {kind!r}")
    return build_embedding_model(params) if kind == "embedding" else build_trajectory_model(params)


def checkpoint_path(model_dir: str | Path, which: str = "best") -> Path:
    """``<model_dir>/<which>.pt``, or ``model_dir`` itself when it is a file."""
    model_dir = Path(model_dir)
    if model_dir.is_file():
        return model_dir
    if which not in ("best", "last"):
        raise ValueError(f"which must be 'best' or 'last', got {which!r}")
    return model_dir / (BEST if which == "best" else LAST)


def load_model(
    model_dir: str | Path, kind: str = "trajectory", which: str = "best", device: torch.device | str = "cpu"
) -> tuple[nn.Module, Params]:
    """Rebuild a trained model from the params saved with it, in eval mode.

    Args:
        model_dir: a training stage's ``--out`` directory, or a checkpoint file in it.
        kind: ``trajectory`` or ``embedding``; a checkpoint of the other kind is an error.
        which: ``best`` (lowest validation loss) or ``last``.

    Returns:
        The model on ``device`` and the ``Params`` it was trained with.
    """
    path = checkpoint_path(model_dir, which)
    state = load(path)
    if state.get("kind") != kind:
        raise CheckpointError(f"{path} holds a {state.get('kind')!r} model, expected {kind!r}")
    params = params_of(state)
    model = build_model(kind, params)
    restore_model(model, state["model"], params)
    return model.to(device).eval(), params
