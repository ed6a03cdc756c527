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
Beside each checkpoint, ``<name>.sha256`` (``sha256sum`` format) holds its SHA-256;
``load`` refuses a file whose hash it does not list, a payload that is not a zstl
checkpoint (a dict with ``kind``, ``params`` and ``model``), and any pickled object.
While a checkpoint is replaced the hash file lists the old and the new hash, so a
crash between the renames leaves a loadable pair.
"""

from __future__ import annotations

import hashlib
import io
import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from zstl.core.atomic import write_bytes
from zstl.config import Params, params_from_checkpoint, to_dict
from zstl.core.errors import CheckpointError, UserError
from zstl.core.inputs import decode, load_tensors, read_bytes
from zstl.models import build_embedding_model, build_trajectory_model

BEST = "best.pt"
LAST = "last.pt"
KINDS = ("embedding", "trajectory")


REQUIRED = ("kind", "params", "model")


def digest_path(path: Path) -> Path:
    """The SHA-256 file beside checkpoint ``path``: ``<name>.sha256``."""
    return path.with_name(f"{path.name}.sha256")


def _listed_hashes(path: Path) -> list[str]:
    digest = digest_path(path)
    if not digest.is_file():
        return []
    text = decode(read_bytes(digest, "SHA-256 file", 64 * 1024), f"SHA-256 file {digest}")
    return [line.split()[0] for line in text.splitlines() if line.strip()]


def _hash_lines(path: Path, hashes: list[str]) -> bytes:
    return "".join(f"{h}  {path.name}\n" for h in dict.fromkeys(hashes)).encode()


def save(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` ``state`` to ``path`` atomically, with its SHA-256 beside it."""
    path = Path(path)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    data = buffer.getvalue()
    new, old = hashlib.sha256(data).hexdigest(), _listed_hashes(path)[:1]
    write_bytes(digest_path(path), _hash_lines(path, [new, *old]))
    try:
        write_bytes(path, data)
    except BaseException:  # a full disk: the hash file goes back to listing what is there
        if old:
            write_bytes(digest_path(path), _hash_lines(path, old))
        else:
            digest_path(path).unlink(missing_ok=True)
        raise
    write_bytes(digest_path(path), _hash_lines(path, [new]))


def remove_stale(directory: Path) -> None:
    """Delete ``best.pt``, ``last.pt``, their hash files and leftover temporary files of a previous run."""
    for name in (BEST, LAST):
        (directory / name).unlink(missing_ok=True)
        digest_path(directory / name).unlink(missing_ok=True)
    for tmp in [*directory.glob(".*.pt.*.tmp"), *directory.glob(".*.pt.sha256.*.tmp")]:
        tmp.unlink()


def _verified_bytes(path: Path) -> bytes:
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path} (train the model first, e.g. `dvc repro`)")
    data = path.read_bytes()
    hashes = _listed_hashes(path)
    if not hashes:
        raise CheckpointError(f"checkpoint {path} has no SHA-256 file {digest_path(path).name} beside it: it was not saved by zstl, or was copied without it")
    if hashlib.sha256(data).hexdigest() not in hashes:
        raise CheckpointError(f"checkpoint {path} does not match its SHA-256 in {digest_path(path).name}: the file is corrupt or was changed")
    return data


def _unpickle(path: Path, data: bytes) -> Any:
    try:
        return load_tensors(data, f"checkpoint {path}", "a zstl checkpoint")
    except UserError as exc:
        raise CheckpointError(str(exc)) from None


def load(path: Path) -> dict[str, Any]:
    """A checkpoint's contents on the CPU, after checking its SHA-256 and its payload;
    ``CheckpointError`` naming the file if it can't be read or is not a zstl checkpoint."""
    path = Path(path)
    state = _unpickle(path, _verified_bytes(path))
    if not isinstance(state, dict):
        raise CheckpointError(f"{path} is not a zstl checkpoint: it holds a {type(state).__name__}, not a dict")
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        raise CheckpointError(f"{path} is not a zstl checkpoint: it has no {', '.join(repr(k) for k in missing)}")
    if state["kind"] not in KINDS or not isinstance(state["params"], str) or not isinstance(state["model"], dict):
        raise CheckpointError(f"{path} is not a zstl checkpoint: 'kind', 'params' or 'model' has the wrong type")
    _check_finite_weights(path, state["model"])
    return state


def _check_finite_weights(path: Path, weights: dict[str, Any]) -> None:
    """``CheckpointError`` naming the first weight that holds a NaN or an infinity."""
    for name, value in weights.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            count = int((~torch.isfinite(value)).sum())
            raise CheckpointError(
                f"checkpoint {path} holds non-finite weights: {name} has {count} NaN or infinite value(s) of {value.numel()}; "
                "the training run that wrote it diverged"
            )


def params_json(params: Params) -> str:
    return json.dumps(to_dict(params), sort_keys=True)


def params_of(state: dict[str, Any], path: Path | None = None) -> Params:
    """The params a checkpoint was trained with; ``CheckpointError`` (naming ``path``) if invalid."""
    try:
        return params_from_checkpoint(json.loads(state["params"]))
    except (UserError, ValueError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {path}: its params are not valid: {exc}") from None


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
    try:
        missing, unexpected = model.load_state_dict(state, strict=False)
    except RuntimeError as exc:  # tensor shapes differ
        raise CheckpointError(f"checkpoint does not match the model: {str(exc).splitlines()[-1].strip()}") from None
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


def read_checkpoint(model_dir: str | Path, kind: str = "trajectory", which: str = "best") -> tuple[dict[str, Any], Params]:
    """A verified checkpoint's payload and the ``Params`` it was trained with, without building the model.

    Args:
        model_dir: a training stage's ``--out`` directory, or a checkpoint file in it.
        kind: ``trajectory`` or ``embedding``; a checkpoint of the other kind is an error.
        which: ``best`` (lowest validation loss) or ``last``.
    """
    path = checkpoint_path(model_dir, which)
    state = load(path)
    if state.get("kind") != kind:
        raise CheckpointError(f"{path} holds a {state.get('kind')!r} model, expected {kind!r}")
    return state, params_of(state, path)


def model_from(state: dict[str, Any], params: Params, device: torch.device | str = "cpu") -> nn.Module:
    """The model of a ``read_checkpoint`` payload, in eval mode on ``device``."""
    model = build_model(state["kind"], params)
    restore_model(model, state["model"], params)
    return model.to(device).eval()


def load_model(
    model_dir: str | Path, kind: str = "trajectory", which: str = "best", device: torch.device | str = "cpu"
) -> tuple[nn.Module, Params]:
    """Rebuild a trained model from the params saved with it, in eval mode (``read_checkpoint``, then
    ``model_from``).

    Returns:
        The model on ``device`` and the ``Params`` it was trained with.
    """
    state, params = read_checkpoint(model_dir, kind, which)
    return model_from(state, params, device), params
