"""A training stage's run: process set-up, the epochs, their checkpoints and CSV, resuming, the MLflow run.

* **Epochs.** Validation after every epoch; ``best.pt`` keeps the lowest validation
  total and ``last.pt`` the resume state; optional early stopping after
  ``early_stopping_patience`` epochs without improvement. One CSV row and one set
  of MLflow metrics per epoch: ``lr``, ``train_<term>``, ``val_<term>``; MLflow alone also
  gets ``samples_per_s`` (training samples per second, all ranks) and ``seconds``, so that
  the CSV and the checkpoints hold no timing and the same params and data give the same bytes.
* **Resume.** Rerunning the command over the same ``--out`` continues from
  ``last.pt`` when its fingerprint (params and data) matches, else starts fresh.
  Every state is restored (RNG included) and batch orders depend only on
  ``seed + epoch``, so on the CPU the result is bitwise that of an uninterrupted run.
  ``dvc repro`` deletes a stage's outs before running it, so resuming applies to
  rerunning the stage's command directly.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import torch
from torch import Tensor, nn
from tqdm import tqdm

from zstl import tracking
from zstl.config import OptimConfig, Params, to_dict
from zstl.core.atomic import output_lock
from zstl.core.atomic import write_bytes as atomic_write_bytes
from zstl.core.errors import UserError
from zstl.models import checkpoint
from zstl.models.param_counts import parameter_counts
from zstl.training import distributed
from zstl.training.batches import BatchLoader, SplitData, load_split, unique_instructions
from zstl.training.distributed import Context
from zstl.training.loop import Trainer, build_trainer, configure_threads, progress_bar, seed_everything, train_epoch, validate
from zstl.training.loop import warm_text_cache
from zstl.training.objectives import Objective


@dataclass
class TrainState:
    """Where training stands after ``epoch`` completed epochs."""

    epoch: int = 0
    best_score: float = math.inf
    best_epoch: int = -1
    since_best: int = 0
    stopped: bool = False
    history: list[dict[str, float]] = field(default_factory=list)

    def record(self, row: dict[str, float], patience: int | None) -> bool:
        """Append an epoch's row; True when its validation total is the best so far."""
        self.history.append(row)
        self.epoch += 1
        improved = row["val_total"] < self.best_score
        if improved:
            self.best_score, self.best_epoch, self.since_best = row["val_total"], self.epoch, 0
        else:
            self.since_best += 1
        self.stopped = patience is not None and self.since_best >= patience
        return improved


@dataclass(frozen=True)
class Job:
    """What one stage trains, and where its outputs go."""

    stage: str  # "train-embedding" or "train-trajectory"
    kind: str  # "embedding" or "trajectory"
    cfg: OptimConfig
    params: Params
    fingerprint: str
    out: Path
    log_csv: Path
    amp: bool = False


def fingerprint(kind: str, params: Params, train: SplitData, val: SplitData, extra: str = "") -> str:
    """Hash of what determines a run: kind, params, the splits' sample ids and ``extra``."""
    content = json.dumps([kind, checkpoint.params_json(params), train.sample_id, val.sample_id, extra])
    return hashlib.sha256(content.encode()).hexdigest()


def _resume(job: Job, trainer: Trainer, ctx: Context) -> TrainState | None:
    """The state saved in ``out/last.pt`` when it belongs to this job, after restoring it."""
    path = job.out / checkpoint.LAST
    if not path.is_file():
        return None
    saved = checkpoint.load(path)
    if saved.get("fingerprint") != job.fingerprint:
        _say(ctx, f"{job.stage}: {path} is from other params or data; starting afresh")
        return None
    checkpoint.restore_model(trainer.module, saved["model"], job.params)
    trainer.optimizer.load_state_dict(saved["optimizer"])
    trainer.scheduler.load_state_dict(saved["scheduler"])
    trainer.scaler.load_state_dict(saved["scaler"])
    checkpoint.set_rng_state(saved["rng"][ctx.rank % len(saved["rng"])])
    state = TrainState(**{f.name: saved[f.name] for f in dataclasses.fields(TrainState)})
    _say(ctx, f"{job.stage}: resuming from {path} after epoch {state.epoch}")
    return state


def _save(job: Job, trainer: Trainer, state: TrainState, improved: bool, ctx: Context) -> None:
    """Write ``best.pt`` (when improved) before ``last.pt``, so a crash between them is harmless."""
    rng = distributed.gather_objects(checkpoint.rng_state())  # collective: every rank
    if not ctx.is_main:
        return
    common = {"kind": job.kind, "params": checkpoint.params_json(job.params), "fingerprint": job.fingerprint}
    model_state = checkpoint.model_state(trainer.module, job.params)
    if improved:
        best = {**common, "epoch": state.epoch, "metrics": state.history[-1], "model": model_state}
        checkpoint.save(job.out / checkpoint.BEST, best)
    resume = {
        **common,
        "model": model_state,
        "optimizer": trainer.optimizer.state_dict(),
        "scheduler": trainer.scheduler.state_dict(),
        "scaler": trainer.scaler.state_dict(),
        "rng": rng,
        **dataclasses.asdict(state),
    }
    checkpoint.save(job.out / checkpoint.LAST, resume)


def write_csv(path: Path, history: Sequence[Mapping[str, float]]) -> None:
    """The per-epoch CSV (``epoch`` from 1), rewritten atomically."""
    if not history:
        return
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(history[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    atomic_write_bytes(Path(path), buffer.getvalue().encode())


class TrainingDiverged(UserError, RuntimeError):
    """The loss became NaN or infinite."""


def _check_finite(job: Job, row: Mapping[str, float]) -> None:
    if not (math.isfinite(row["train_total"]) and math.isfinite(row["val_total"])):
        raise TrainingDiverged(
            f"{job.stage}: the loss is not finite at epoch {row['epoch']} (train {row['train_total']}, "
            f"val {row['val_total']}); lower the learning rate or set grad_clip"
        )


def _say(ctx: Context, message: str) -> None:
    if ctx.is_main:
        tqdm.write(message, file=sys.stderr)


def _epoch_line(job: Job, state: TrainState, row: Mapping[str, float], timing: Mapping[str, float]) -> str:
    eta = timing["seconds"] * (job.cfg.epochs - state.epoch) if not state.stopped else 0.0
    return (
        f"{job.stage} epoch {state.epoch}/{job.cfg.epochs}: train {row['train_total']:.4f} val {row['val_total']:.4f} "
        f"(best {state.best_score:.4f} @ {state.best_epoch}) lr {row['lr']:.2e} "
        f"{timing['samples_per_s']:.1f} samples/s {timing['seconds']:.1f} s ETA {eta:.0f} s"
        + (" early stop" if state.stopped else "")
    )


def fit(job: Job, trainer: Trainer, objective: Objective, train: BatchLoader, val: BatchLoader, ctx: Context, run: tracking.Run) -> TrainState:
    """Train until ``cfg.epochs`` or early stopping, resuming from ``out/last.pt`` when it matches."""
    state = _resume(job, trainer, ctx)
    if state is None:
        if ctx.is_main:
            checkpoint.remove_stale(job.out)
        seed_everything(job.cfg.training_seed(job.params.seed) + ctx.rank)  # per-rank dropout streams
        state = TrainState()
    distributed.barrier()
    for row in state.history:
        run.log_metrics({k: v for k, v in row.items() if k != "epoch"}, step=int(row["epoch"]))
    epochs = range(state.epoch, job.cfg.epochs) if not state.stopped else range(0)
    for epoch in progress_bar(epochs, len(epochs), job.stage, "epoch", ctx.is_main):
        start = time.perf_counter()
        train.set_epoch(epoch)
        means, lr, samples_per_s = train_epoch(trainer, objective, train, job.cfg, ctx.is_main)
        row = {"epoch": epoch + 1, "lr": lr, **means, **validate(trainer, objective, val)}
        timing = {"samples_per_s": samples_per_s, "seconds": time.perf_counter() - start}  # MLflow only: never hashed
        _check_finite(job, row)
        improved = state.record(row, job.cfg.early_stopping_patience)
        _save(job, trainer, state, improved, ctx)
        if ctx.is_main:
            write_csv(job.log_csv, state.history)
        run.log_metrics({**{k: v for k, v in row.items() if k != "epoch"}, **timing}, step=epoch + 1)
        _say(ctx, _epoch_line(job, state, row, timing))
        if state.stopped:
            break
    if ctx.is_main:
        write_csv(job.log_csv, state.history)
    return state


Finish = Callable[[nn.Module], Mapping[str, float]]  # changes a trained model in place; returns its figures


def finish_best(job: Job, module: nn.Module, finish: Finish, run: tracking.Run, step: int) -> None:
    """Load ``best.pt`` into ``module``, apply ``finish`` and save it back as ``best.pt``, its
    figures in the checkpoint (``finished``) and in the MLflow run (at ``step``, the last epoch)."""
    path = job.out / checkpoint.BEST
    saved = checkpoint.load(path)
    checkpoint.restore_model(module, saved["model"], job.params)
    figures = dict(finish(module))
    checkpoint.save(path, {**saved, "model": checkpoint.model_state(module, job.params), "finished": figures})
    run.log_metrics(figures, step=step)


def prepare(cfg: OptimConfig, seed: int) -> Context:
    """Process group and device (torchrun), thread count, and the seed for model building."""
    ctx = distributed.setup(cfg.device)
    configure_threads(cfg.num_threads, ctx.local_world_size)
    seed_everything(seed)
    return ctx


def load_splits(train: Path, val: Path, lidar_context: str, device: torch.device) -> tuple[SplitData, SplitData]:
    """The train and val splits, decoded once and placed on ``device``."""
    return load_split(train, lidar_context).to(device), load_split(val, lidar_context).to(device)


def run_job(
    job: Job,
    model: nn.Module,
    objective: Objective,
    train: SplitData,
    val: SplitData,
    ctx: Context,
    *,
    tracked: Sequence[str] | None,
    datasets: Mapping[str, tuple[Path, str]],
    find_unused: bool = False,
    train_views: tuple[Tensor, float] | None = None,
    finish: Finish | None = None,
) -> TrainState:
    """Cache text features, build loaders and trainer, train under an MLflow run, log the CSV.

    ``tracked`` names the params keys or sections logged to the stage's MLflow run (its
    ``params:`` in dvc.yaml, ``tracking.stage_params``; None: every param; flattened, and the
    pipeline run gets them all); ``datasets`` (split -> path, context) are its inputs. The
    checkpoint is not copied into MLflow: DVC stores it, and the run's tags name it and its
    SHA-256. ``train_views`` (views, probability) swaps train rows for their alternative views
    (``BatchLoader``; ``training.mid_task``). ``finish``, where given, changes the trained
    ``best.pt`` after the last epoch (``finish_best``), on the main rank.
    """
    warm_text_cache(model.text, unique_instructions(train, val))
    cfg = job.cfg
    views, view_prob = train_views or (None, 0.0)
    shard = {"seed": cfg.training_seed(job.params.seed), "rank": ctx.rank, "world_size": ctx.world_size}
    loaders = [
        BatchLoader(train, cfg.batch_size, shuffle=True, views=views, view_prob=view_prob, **shard),
        BatchLoader(val, cfg.batch_size, shuffle=False, **shard),
    ]
    trainer = build_trainer(model, cfg, len(loaders[0]), ctx, amp=job.amp, find_unused=find_unused)
    every = tracking.flatten(to_dict(job.params))
    try:
        with output_lock(job.out) if ctx.is_main else contextlib.nullcontext(), tracking.start_run(
            job.stage, tracking.select(every, tracked), pipeline_params=every, datasets=datasets, enabled=ctx.is_main
        ) as run:
            total, trainable = parameter_counts(model)["all"]
            run.log_params({"model.params_total": total, "model.params_trainable": trainable, "trainer.precision": trainer.precision})
            _say(
                ctx,
                f"{job.stage}: {total:,} parameters ({trainable:,} trainable), {len(train) if views is None else len(views)} train / {len(val)} val "
                f"samples, on {ctx.device} in {trainer.precision} with {torch.get_num_threads()} threads x {ctx.world_size} processes",
            )
            state = fit(job, trainer, objective, *loaders, ctx, run)
            if ctx.is_main and finish is not None:
                finish_best(job, trainer.module, finish, run, state.epoch)
            if ctx.is_main:
                best = job.out / checkpoint.BEST
                run.set_tags({"zstl.checkpoint": str(best), "zstl.checkpoint_sha256": hashlib.sha256(best.read_bytes()).hexdigest()})
            run.log_artifact(job.log_csv)
    finally:
        distributed.teardown()
    return state
