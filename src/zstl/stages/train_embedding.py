"""Stage ``train-embedding``: the four encoders trained with symmetric InfoNCE (embedding mode).

Writes ``best.pt`` and ``last.pt`` to ``--out`` (see ``zstl.models.checkpoint``), the
per-epoch CSV to ``--log-csv``, and one MLflow run (see ``zstl.tracking``).
Rerunning the command over the same ``--out`` resumes an interrupted run.
"""

from __future__ import annotations

from pathlib import Path

from zstl import tracking
from zstl.config import load_params
from zstl.schema.modalities import MODALITIES, pair_modalities
from zstl.models import build_embedding_model
from zstl.training.job import Job, TrainState, fingerprint, load_splits, prepare, run_job
from zstl.training.objectives import build_embedding_objective

STAGE = "train-embedding"


def run(params_path: Path, train: Path, val: Path, out: Path, log_csv: Path) -> TrainState:
    params = load_params(params_path)
    cfg = params.embedding
    ctx = prepare(cfg, cfg.training_seed(params.seed))
    train_data, val_data = load_splits(train, val, params.lidar.context, ctx.device)
    model = build_embedding_model(params).to(ctx.device)
    job = Job(STAGE, "embedding", cfg, params, fingerprint("embedding", params, train_data, val_data), out, log_csv)
    # DDP must be told when a modality is in no pair: its encoder then gets no gradient.
    unused = set(pair_modalities(cfg.pairs)) != set(MODALITIES)
    objective = build_embedding_objective(params)
    return run_job(job, model, objective, train_data, val_data, ctx, tracked=tracking.stage_params(STAGE), datasets={"train": (train, "training"), "val": (val, "validation")}, find_unused=unused)
