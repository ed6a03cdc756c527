"""Training throughput of both stages on this machine, in samples/s (printed, not asserted).

    python benchmarks/bench_train.py --params params.yaml --samples 96 --epochs 2 [--threads N] [--precisions fp32,bf16]

Generates ``--samples`` samples with the given params into a temporary directory and
times, with the configured models (by default MiniLM frozen and ResNet-18 at 224x224)
and batch sizes: train-embedding, and train-trajectory with ``trajectory.freeze_vision``
false and true, each in every precision of ``--precisions`` (the stage's ``precision``
param), in this one process. Each figure is the mean of ``--epochs`` training epochs
after one warm-up epoch (the library's ``train_epoch``), plus a validation pass and the
one-off caches; the ratio is each precision's training samples/s over the first's. The
projection applies the rates to the split sizes and epoch counts of params.

Two threads on two cores are only faster than one while nothing else runs: intra-op
threads then wait for each other at every operator. The load average is printed at
the start and the end, so a figure taken on a busy machine shows as such.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import torch

from zstl.schema import keys
from zstl.training.batches import BatchLoader, SplitData, load_split, unique_instructions, with_depth_features
from zstl.config import Params, load_params
from zstl.training.distributed import Context
from zstl.data.generation import write_dataset
from zstl.models import build_embedding_model, build_trajectory_model
from zstl.training.job import prepare
from zstl.training.loop import build_trainer, train_epoch, validate, warm_text_cache
from zstl.training.objectives import build_embedding_objective, build_trajectory_objective


def _load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "n/a"


def _timed(fn, *args):
    start = time.perf_counter()
    result = fn(*args)
    return result, time.perf_counter() - start


def bench_stage(name: str, params: Params, data: SplitData, epochs: int) -> dict[str, float]:
    """Train and val samples/s of one stage configuration on ``data``."""
    kind = "embedding" if name == "train-embedding" else "trajectory"
    cfg = params.embedding if kind == "embedding" else params.trajectory
    ctx: Context = prepare(cfg, params.seed)
    build = build_embedding_model if kind == "embedding" else build_trajectory_model
    model = build(params).to(ctx.device)
    instructions = unique_instructions(data)
    _, text_s = _timed(warm_text_cache, model.text, instructions)
    figures = {"text_cache_per_s": len(instructions) / text_s}
    if kind == "trajectory" and cfg.freeze_vision:
        data, depth_s = _timed(with_depth_features, data, model.depth.feature_map, cfg.batch_size)
        figures["depth_cache_per_s"] = len(data) / depth_s
    loader = BatchLoader(data, cfg.batch_size, shuffle=True, seed=params.seed)
    objective = build_embedding_objective(params) if kind == "embedding" else build_trajectory_objective(params)
    trainer = build_trainer(model, cfg, len(loader), ctx, amp=kind == "trajectory" and cfg.amp)
    figures["precision"] = trainer.precision
    rates = []
    for epoch in range(epochs + 1):  # the first epoch warms up the kernels
        loader.set_epoch(epoch)
        rates.append(train_epoch(trainer, objective, loader, cfg, show=False)[2])
    val_loader = BatchLoader(data, cfg.batch_size, shuffle=False)
    _, val_s = _timed(validate, trainer, objective, val_loader)
    return {"train_per_s": sum(rates[1:]) / epochs, "val_per_s": len(data) / val_s, **figures}


def _with_precision(params: Params, precision: str) -> Params:
    return dataclasses.replace(
        params,
        embedding=dataclasses.replace(params.embedding, precision=precision),
        trajectory=dataclasses.replace(params.trajectory, precision=precision),
    )


def _projection(params: Params, figures: dict[str, float], num_samples: int, epochs: int) -> float:
    """Seconds of the stage's epochs for a main set of ``num_samples`` (no start-up or checkpoints)."""
    train_n, val_n = num_samples * params.split.train, num_samples * params.split.val
    per_epoch = train_n / figures["train_per_s"] + val_n / figures["val_per_s"]
    caches = (train_n + val_n) / figures["depth_cache_per_s"] if "depth_cache_per_s" in figures else 0.0
    return epochs * per_epoch + caches


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--samples", type=int, default=96, help="samples to generate and train on")
    parser.add_argument("--epochs", type=int, default=2, help="timed epochs per configuration")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: the params' or all cores)")
    parser.add_argument("--precisions", default="fp32,bf16", help="comma-separated precisions to time (auto, fp32, bf16)")
    args = parser.parse_args()
    params = load_params(args.params)
    emb = dataclasses.replace(params.embedding, num_threads=args.threads or params.embedding.num_threads)
    traj = dataclasses.replace(params.trajectory, num_threads=args.threads or params.trajectory.num_threads)
    params = dataclasses.replace(params, embedding=emb)
    precisions = [p.strip() for p in args.precisions.split(",") if p.strip()]
    configs = {
        "train-embedding": params,
        "train-trajectory freeze_vision=false": dataclasses.replace(params, trajectory=dataclasses.replace(traj, freeze_vision=False)),
        "train-trajectory freeze_vision=true": dataclasses.replace(params, trajectory=dataclasses.replace(traj, freeze_vision=True)),
    }
    with tempfile.TemporaryDirectory() as tmp:
        write_dataset(params, keys.MAIN, args.samples, Path(tmp), params.world.workers)
        data = load_split(Path(tmp) / keys.MAIN, params.lidar.context)
        print(f"torch {torch.__version__}, text.model {params.text.model}, load average {_load()}")
        for name, stage_params in configs.items():
            first = None
            for precision in precisions:
                cfg_params = _with_precision(stage_params, precision)
                figures = bench_stage(name.split()[0], cfg_params, data, args.epochs)
                first = first or figures["train_per_s"]
                kind_cfg = cfg_params.embedding if name == "train-embedding" else cfg_params.trajectory
                resolved = figures.pop("precision")
                line = ", ".join(f"{k} {v:.1f}" for k, v in figures.items())
                committed = _projection(cfg_params, figures, params.world.num_samples, kind_cfg.epochs)
                paper = _projection(cfg_params, figures, 5000, 50)
                print(
                    f"{name} precision {precision} ({resolved}; batch {kind_cfg.batch_size}, {torch.get_num_threads()} threads): "
                    f"{line} samples/s; train x{figures['train_per_s'] / first:.2f} of {precisions[0]}"
                )
                print(
                    f"  projected epochs: {committed / 60:.1f} min at num_samples {params.world.num_samples} x "
                    f"{kind_cfg.epochs} epochs; {paper / 60:.1f} min at 5000 x 50"
                )
        print(f"load average {_load()}")


if __name__ == "__main__":
    main()
