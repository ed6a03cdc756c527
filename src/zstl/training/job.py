"""The training loop shared by ``train-embedding`` and ``train-trajectory``.

* **Objectives.** Embedding: the weighted sum of symmetric InfoNCE over
  ``embedding.pairs``. Trajectory: ``w_t * NLL + w_coll * collision + w_c * contrastive +
  w_pose * pose``, plus ``w_stop * stop`` with a stop head (``losses.total_loss``). Contrastive features are gathered across ranks.
* **Optimisation.** AdamW over the trainable parameters; the schedule is stepped per
  batch: linear warm-up over ``warmup_epochs`` epochs' worth of steps, then cosine
  decay towards 0 at the last step. Optional L2 gradient clipping. AMP (float16
  autocast and a GradScaler) on CUDA only; the losses are computed in float32.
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
* **Speed.** ``torch.set_num_threads``: ``num_threads`` or the cores this process may
  use divided among the local ranks; frozen text features are cached once per
  instruction before the first epoch.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import random
import sys
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Iterable, Mapping, Protocol, Sequence, TypeVar

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from zstl import tracking

from zstl.models import checkpoint

from zstl.training import distributed
from zstl.training.batches import Batch, BatchLoader, SplitData, load_split, unique_instructions
from zstl.config import OptimConfig, Params, to_dict
from zstl.core.atomic import output_lock
from zstl.core.atomic import write_bytes as atomic_write_bytes
from zstl.training.distributed import Context
from zstl.core.errors import UserError
from zstl.models.param_counts import parameter_counts
from zstl.training.losses import collision_loss, contrastive_loss, gaussian_nll, info_nce, pose_loss, stop_loss, total_loss
from zstl.schema.modalities import split_pair
from zstl.models.text import TextEncoder
from zstl.core.progress import is_terminal, progress

T = TypeVar("T")


class Objective(Protocol):
    """Loss of one batch: (outputs, batch, logit scale) -> (loss, detached terms)."""

    terms: tuple[str, ...]

    def __call__(self, outputs: Any, batch: Batch, logit_scale: Tensor) -> tuple[Tensor, dict[str, Tensor]]: ...


def _pair_term(pair: str) -> str:
    return "infonce_" + pair.replace("-", "_")


@dataclass(frozen=True)
class EmbeddingObjective:
    """Weighted sum of symmetric InfoNCE over modality pairs; same-group samples are positives."""

    pairs: Mapping[str, float]

    @property
    def terms(self) -> tuple[str, ...]:
        return (*(_pair_term(p) for p in self.pairs), "total")

    def __call__(self, outputs: Mapping[str, Tensor], batch: Batch, logit_scale: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        embeddings = {m: distributed.gather_with_grad(e.float()) for m, e in outputs.items()}  # (world*B, dim)
        groups = distributed.gather(batch["group"])
        losses = {}
        for pair in self.pairs:
            first, second = split_pair(pair)
            losses[pair] = info_nce(embeddings[first], embeddings[second], logit_scale, groups)
        total = sum(weight * losses[pair] for pair, weight in self.pairs.items())
        terms = {_pair_term(p): v.detach() for p, v in losses.items()}
        return total, {**terms, "total": total.detach()}


@dataclass(frozen=True)
class TrajectoryObjective:
    """``w_t * NLL + w_coll * collision + w_c * contrastive + w_pose * pose (+ w_stop * stop)``.

    With ``supervise_padding`` the NLL, collision and pose terms cover every step, the
    expert's padded steps (zero commands, its final pose held) included, so the plan
    learns to stand still once the task is done; otherwise they cover the mask's steps,
    as in the paper. With a stop head, ``stop`` is the BCE of its logits against the mask.
    """

    w_t: float
    w_coll: float
    w_c: float
    w_pose: float
    w_stop: float
    nll_beta: float
    supervise_padding: bool
    stop_head: bool
    pairs: Mapping[str, float]
    collision: Mapping[str, float]  # keyword arguments of ``losses.collision_loss``

    @property
    def terms(self) -> tuple[str, ...]:
        return ("nll", "collision", "contrastive", "pose", *(("stop",) if self.stop_head else ()), "total")

    def __call__(self, outputs: Mapping[str, Any], batch: Batch, logit_scale: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        mu, log_var = outputs["mu"].float(), outputs["log_var"].float()  # (B, T, 3)
        steps = torch.ones_like(batch["mask"]) if self.supervise_padding else batch["mask"]  # (B, T)
        nll = gaussian_nll(mu, log_var, batch["actions"], steps, beta=self.nll_beta)
        collision = collision_loss(mu, batch["start"], batch["scene"], steps, **self.collision)
        embeddings = {m: distributed.gather_with_grad(e.float()) for m, e in outputs["embeddings"].items()}
        contrastive = contrastive_loss(embeddings, self.pairs, logit_scale, distributed.gather(batch["group"]))
        kinematic = {k: self.collision[k] for k in ("dt", "v_max", "w_max")}
        pose = pose_loss(mu, batch["start"], batch["expert_poses"], steps, **kinematic) if self.w_pose else mu.new_zeros(())
        stop = stop_loss(outputs["running_logit"], batch["mask"]) if self.stop_head else None
        weights = {"w_t": self.w_t, "w_coll": self.w_coll, "w_c": self.w_c, "w_pose": self.w_pose, "w_stop": self.w_stop}
        return total_loss(nll, collision, contrastive, pose, stop, **weights)


def build_embedding_objective(params: Params) -> EmbeddingObjective:
    return EmbeddingObjective(pairs=dict(params.embedding.pairs))


def build_trajectory_objective(params: Params) -> TrajectoryObjective:
    world, cfg = params.world, params.trajectory
    collision = {
        "dt": world.dt,
        "v_max": world.v_max,
        "w_max": world.w_max,
        "robot_radius": world.robot_radius,
        "margin": cfg.collision_margin,
        "epsilon": cfg.collision_epsilon,
    }
    return TrajectoryObjective(
        w_t=params.w_t,
        w_coll=params.w_coll,
        w_c=params.w_c,
        w_pose=params.w_pose,
        w_stop=params.w_stop,
        nll_beta=cfg.nll_beta,
        supervise_padding=cfg.supervise_padding,
        stop_head=cfg.stop_head,
        pairs=dict(cfg.contrastive_pairs),
        collision=collision,
    )


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def configure_threads(num_threads: int | None, local_world_size: int = 1) -> int:
    """``torch.set_num_threads``: ``num_threads``, or this process's cores shared among local ranks.

    More threads than free cores is much slower than fewer (intra-op threads wait on
    each other), so under torchrun the cores are divided among the local ranks.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    threads = num_threads or max(1, cores // local_world_size)
    torch.set_num_threads(threads)
    return threads


def warm_text_cache(text: TextEncoder, instructions: Sequence[str], batch_size: int = 64) -> None:
    """Fill a frozen text encoder's pooled and per-token caches, in a fixed order (no-op when trained)."""
    if not text.freeze:
        return
    with torch.no_grad():
        for start in range(0, len(instructions), batch_size):
            text.features(instructions[start : start + batch_size])
            text.token_states(instructions[start : start + batch_size])


def warmup_cosine(step: int, *, warmup_steps: int, total_steps: int) -> float:
    """LR factor at ``step`` (from 0): linear warm-up to 1, then cosine towards 0."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    progress_ = (step - warmup_steps) / max(1, total_steps - warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(progress_, 1.0)))


def build_optimizer(model: nn.Module, cfg: OptimConfig) -> torch.optim.AdamW:
    trainable = [p for p in model.parameters() if p.requires_grad]
    return torch.optim.AdamW(trainable, lr=cfg.lr, weight_decay=cfg.weight_decay)


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: OptimConfig, steps_per_epoch: int) -> torch.optim.lr_scheduler.LambdaLR:
    factor = partial(warmup_cosine, warmup_steps=cfg.warmup_epochs * steps_per_epoch, total_steps=cfg.epochs * steps_per_epoch)
    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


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


@dataclass
class Trainer:
    """The model (DDP-wrapped under torchrun) and its optimiser, schedule and scaler."""

    model: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    scaler: torch.amp.GradScaler
    amp: bool

    @property
    def module(self) -> nn.Module:
        return distributed.unwrap(self.model)

    def autocast(self) -> torch.autocast:
        device = next(self.module.parameters()).device
        return torch.autocast(device.type, dtype=torch.float16, enabled=self.amp)


def _bar(iterable: Iterable[T], total: int, desc: str, unit: str, show: bool) -> Iterable[T]:
    """A tqdm bar with ETA on a terminal (rank 0); the bare iterable otherwise."""
    return progress(iterable, total, desc, unit) if show and is_terminal() else iterable


def _float(outputs: Any) -> Any:
    if isinstance(outputs, Tensor):
        return outputs.float()
    if isinstance(outputs, Mapping):
        return {k: _float(v) for k, v in outputs.items()}
    return outputs


def _mean_terms(sums: Tensor, count: Tensor, terms: Sequence[str], prefix: str) -> dict[str, float]:
    totals = distributed.all_reduce_sum(torch.cat([sums, count.reshape(1)]))
    means = (totals[:-1] / totals[-1].clamp_min(1.0)).tolist()
    return {f"{prefix}{t}": m for t, m in zip(terms, means)}


def train_epoch(trainer: Trainer, objective: Objective, loader: BatchLoader, cfg: OptimConfig, show: bool) -> tuple[dict[str, float], float, float]:
    """One pass over ``loader``: per-term means (``train_*``), the last step's lr, and samples/s."""
    trainer.model.train()
    device = loader.data.lidar.device
    sums, count, lr = torch.zeros(len(objective.terms), device=device), torch.zeros((), device=device), cfg.lr
    start = time.perf_counter()
    for batch in _bar(loader, len(loader), "  batches", "batch", show):
        with trainer.autocast():
            outputs = trainer.model(batch)
        loss, terms = objective(_float(outputs), batch, trainer.module.logit_scale())
        trainer.optimizer.zero_grad(set_to_none=True)
        trainer.scaler.scale(loss).backward()
        if cfg.grad_clip is not None:
            trainer.scaler.unscale_(trainer.optimizer)
            nn.utils.clip_grad_norm_([p for g in trainer.optimizer.param_groups for p in g["params"]], cfg.grad_clip)
        trainer.scaler.step(trainer.optimizer)
        trainer.scaler.update()
        lr = trainer.optimizer.param_groups[0]["lr"]
        trainer.scheduler.step()
        sums += torch.stack([terms[t] for t in objective.terms]) * len(batch["index"])
        count += len(batch["index"])
    means = _mean_terms(sums, count, objective.terms, "train_")
    samples = distributed.all_reduce_sum(count).item()
    return means, lr, samples / max(time.perf_counter() - start, 1e-9)


@torch.no_grad()
def validate(trainer: Trainer, objective: Objective, loader: BatchLoader) -> dict[str, float]:
    """Per-term means over ``loader`` in eval mode (``val_*``)."""
    model = trainer.module.eval()
    device = loader.data.lidar.device
    sums, count = torch.zeros(len(objective.terms), device=device), torch.zeros((), device=device)
    for batch in loader:
        with trainer.autocast():
            outputs = model(batch)
        _, terms = objective(_float(outputs), batch, model.logit_scale())
        sums += torch.stack([terms[t] for t in objective.terms]) * len(batch["index"])
        count += len(batch["index"])
    return _mean_terms(sums, count, objective.terms, "val_")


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
        seed_everything(job.params.seed + ctx.rank)  # per-rank dropout streams
        state = TrainState()
    distributed.barrier()
    for row in state.history:
        run.log_metrics({k: v for k, v in row.items() if k != "epoch"}, step=int(row["epoch"]))
    epochs = range(state.epoch, job.cfg.epochs) if not state.stopped else range(0)
    for epoch in _bar(epochs, len(epochs), job.stage, "epoch", ctx.is_main):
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


def build_trainer(model: nn.Module, cfg: OptimConfig, steps_per_epoch: int, ctx: Context, *, amp: bool, find_unused: bool = False) -> Trainer:
    """DDP wrapping (under torchrun), AdamW, the warm-up cosine schedule and the AMP scaler."""
    optimizer = build_optimizer(model, cfg)
    amp = amp and ctx.device.type == "cuda"
    return Trainer(
        model=distributed.wrap(model, ctx, find_unused_parameters=find_unused),
        optimizer=optimizer,
        scheduler=build_scheduler(optimizer, cfg, steps_per_epoch),
        scaler=torch.amp.GradScaler(ctx.device.type, enabled=amp),
        amp=amp,
    )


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
    tracked: Sequence[str],
    datasets: Mapping[str, tuple[Path, str]],
    find_unused: bool = False,
) -> TrainState:
    """Cache text features, build loaders and trainer, train under an MLflow run, log the CSV.

    ``tracked`` names the params sections logged to the stage's MLflow run (flattened; the
    pipeline run gets them all); ``datasets`` (split -> path, context) are its inputs. The
    checkpoint is not copied into MLflow: DVC stores it, and the run's tags name it and its
    SHA-256.
    """
    warm_text_cache(model.text, unique_instructions(train, val))
    cfg = job.cfg
    loaders = [
        BatchLoader(split, cfg.batch_size, shuffle=shuffle, seed=job.params.seed, rank=ctx.rank, world_size=ctx.world_size)
        for split, shuffle in ((train, True), (val, False))
    ]
    trainer = build_trainer(model, cfg, len(loaders[0]), ctx, amp=job.amp, find_unused=find_unused)
    every = tracking.flatten(to_dict(job.params))
    try:
        with output_lock(job.out) if ctx.is_main else contextlib.nullcontext(), tracking.start_run(
            job.stage, tracking.select(every, tracked), pipeline_params=every, datasets=datasets, enabled=ctx.is_main
        ) as run:
            total, trainable = parameter_counts(model)["all"]
            run.log_params({"model.params_total": total, "model.params_trainable": trainable})
            _say(
                ctx,
                f"{job.stage}: {total:,} parameters ({trainable:,} trainable), {len(train)} train / {len(val)} val "
                f"samples, on {ctx.device} with {torch.get_num_threads()} threads x {ctx.world_size} processes",
            )
            state = fit(job, trainer, objective, *loaders, ctx, run)
            if ctx.is_main:
                best = job.out / checkpoint.BEST
                run.set_tags({"zstl.checkpoint": str(best), "zstl.checkpoint_sha256": hashlib.sha256(best.read_bytes()).hexdigest()})
            run.log_artifact(job.log_csv)
    finally:
        distributed.teardown()
    return state
