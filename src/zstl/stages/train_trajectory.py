"""Stage ``train-trajectory``: the trajectory model, ``w_t*NLL + w_coll*collision + w_c*contrastive``.

Chaining (``trajectory.init_from_embedding``, on by default): the encoders start
from ``best.pt`` of the embedding stage's ``--embedding`` directory, wherever the
modules match by name and shape (``models.load_encoders_from_embedding``): the text
backbone and its LayerNorm, ResNet-18 and its LayerNorm, the LiDAR ray encoder and
its LayerNorm, and the action MLP and its LayerNorm. The projections (512 wide
there, 256 here), the context embeddings and the decoder start from scratch.

``trajectory.freeze_vision`` freezes ResNet-18 after that initialisation and caches
its (512, 7, 7) maps of every train and val image once, before the first epoch.

``trajectory.score_fit_steps`` > 0 refits the mixture head's scores of ``best.pt`` after the
last epoch, on the trained planner's frozen step states (``training.score_fit``) of the
training rows ``trajectory.score_fit_views`` names: the start views, or the mid-task views too.

``trajectory.mid_task`` adds one mid-task view of each training sample of the
``trajectory.mid_task_categories`` (``training.mid_task``: seen from part-way along its
expert's path) and shows it instead of the sample with that probability each epoch.

Outputs as for ``train-embedding``: ``best.pt``/``last.pt`` in ``--out``, the CSV
at ``--log-csv``, one MLflow run; rerunning over the same ``--out`` resumes.
"""

from __future__ import annotations

import time
from pathlib import Path

from torch import nn

from zstl import tracking
from zstl.models import checkpoint
from zstl.training.batches import with_depth_features
from zstl.config import Params, load_params
from zstl.models import TrajectoryModel, build_trajectory_model, load_encoders_from_embedding
from zstl.training.mid_task import training_views
from zstl.training.job import Finish, Job, TrainState, fingerprint, load_splits, prepare, run_job
from zstl.training.objectives import TrajectoryObjective, build_trajectory_objective
from zstl.training.batches import SplitData
from zstl.training.score_fit import refit_scores

STAGE = "train-trajectory"


def init_from_embedding(model: TrajectoryModel, embedding_dir: Path, *, verbose: bool) -> str:
    """Load the embedding encoders into ``model``; returns an id of that checkpoint."""
    path = checkpoint.checkpoint_path(embedding_dir, "best")
    state = checkpoint.load(path)
    if state.get("kind") != "embedding":
        raise checkpoint.CheckpointError(f"{path} holds a {state.get('kind')!r} model, expected an embedding model")
    loaded = load_encoders_from_embedding(model, state["model"])
    if verbose:
        modules = sorted({name.split(".")[0] for name in loaded})
        print(f"{STAGE}: initialised {len(loaded)} tensors of {', '.join(modules)} from {path}")
    return f"{state['fingerprint']}@{state['epoch']}"


def score_fit(params: Params, objective: TrajectoryObjective, train: SplitData, rows: int) -> Finish | None:
    """The refit of the scores on ``train``'s first ``rows`` rows, or None
    (``trajectory.score_fit_steps``: 0, or one plan: ``trajectory.modes``: 1)."""
    cfg = params.trajectory
    if cfg.score_fit_steps == 0 or cfg.modes == 1:
        return None

    def finish(model: nn.Module) -> dict[str, float]:
        start = time.perf_counter()
        fit = refit_scores(
            model, objective, train, rows=rows, steps=cfg.score_fit_steps, lr=cfg.score_fit_lr, margin=cfg.score_fit_margin
        )
        print(
            f"{STAGE}: scores refit on {fit.samples} train samples in {time.perf_counter() - start:.1f} s: the highest "
            f"score is the winner for {100 * fit.before:.1f}% -> {100 * fit.after:.1f}% ({100 * fit.weighted_after:.1f}% weighted)"
        )
        return fit.metrics()

    return finish


def run(params_path: Path, train: Path, val: Path, out: Path, log_csv: Path, embedding: Path) -> TrainState:
    params = load_params(params_path)
    cfg = params.trajectory
    ctx = prepare(cfg, cfg.training_seed(params.seed))
    train_data, val_data = load_splits(train, val, params.lidar.context, ctx.device)
    views = None
    mid = training_views(train_data.to("cpu"), train, params)
    if mid is not None:
        train_data, views = mid.data.to(ctx.device), (mid.views.to(ctx.device), cfg.mid_task)
        if ctx.is_main:
            print(f"{STAGE}: {int((mid.views >= 0).sum())} mid-task views, each shown with probability {cfg.mid_task}")
    model = build_trajectory_model(params).to(ctx.device)
    source = init_from_embedding(model, embedding, verbose=ctx.is_main) if cfg.init_from_embedding else ""
    if cfg.freeze_vision:
        train_data, val_data = (with_depth_features(s, model.depth.feature_map, cfg.batch_size) for s in (train_data, val_data))
    run_id = fingerprint("trajectory", params, train_data, val_data, source)
    job = Job(STAGE, "trajectory", cfg, params, run_id, out, log_csv, amp=cfg.amp)
    datasets = {"train": (train, "training"), "val": (val, "validation")}
    starts = len(train_data) if views is None else len(views[0])  # the start views come first
    rows = starts if cfg.score_fit_views == "start" else len(train_data)
    objective = build_trajectory_objective(params)
    return run_job(
        job, model, objective, train_data, val_data, ctx,
        tracked=tracking.stage_params(STAGE), datasets=datasets, train_views=views, finish=score_fit(params, objective, train_data, rows),
    )  # fmt: skip
