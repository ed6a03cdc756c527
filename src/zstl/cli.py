"""``zstl <command>``: argument parsing only; the work is done by ``zstl.stages`` and the library.

Expected failures (bad params, missing or corrupt data, bad input files) print one
``error:`` line and exit with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path
from typing import Callable

from zstl.core.errors import UserError

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")



SET_ARGS = {  # evaluate's datasets
    "train": "train split (the blind baseline's table)",
    "val": "val split",
    "test": "test split",
    "zs_instructions": "zero-shot set of held-out phrasings",
    "zs_layouts": "zero-shot set of the held-out layout family",
    "zs_values": "zero-shot set of held-out distances, angles and forward_then_turn pairs",
    "zs_val": "zero-shot set of held-out phrasings for choosing language changes",
}


def _params(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="params file (default: params.yaml)")


def _stage(module: str, func: str = "run") -> Callable[..., object]:
    def call(**kwargs: object) -> object:
        return getattr(importlib.import_module(call.module), func)(**kwargs)

    call.module = f"zstl.{module}"  # the command's entry point, read by the test of dvc.yaml's deps
    return call


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="zstl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("generate", help="generate the main and zero-shot datasets")
    _params(p)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--metrics", type=Path, required=True, help="dataset figures JSON (the same for the same params)")
    p.add_argument("--timings", type=Path, default=None, help="optional JSON of the seconds and samples/s (not for DVC)")
    p.set_defaults(func=_stage("stages.generate"), passed=("params", "out", "metrics", "timings"))

    p = sub.add_parser("split", help="split the main set into train/val/test")
    _params(p)
    p.add_argument("--data", type=Path, required=True, help="main dataset directory")
    p.add_argument("--out", type=Path, required=True, help="output directory for train/, val/, test/")
    p.add_argument("--metrics", type=Path, required=True, help="split sizes JSON")
    p.set_defaults(func=_stage("stages.split"), passed=("params", "data", "out", "metrics"))

    p = sub.add_parser("show", help="render one sample to PNG")
    _params(p)
    p.add_argument("--data", type=Path, required=True, help="dataset directory or shard")
    p.add_argument("--index", type=int, default=0, help="row index in the dataset")
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    p.set_defaults(func=_stage("stages.show"), passed=("params", "data", "index", "out"))

    p = sub.add_parser("bench", help="print throughput figures")
    p.add_argument("what", choices=["generate"], help="what to benchmark")
    _params(p)
    p.add_argument("--samples", type=int, default=200, help="samples to generate")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.set_defaults(func=_stage("stages.bench"), passed=("what", "params", "samples", "workers"))

    _add_later_stages(sub)
    return parser


def _add_later_stages(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check-params", help="validate the whole params file")
    _params(p)
    p.set_defaults(func=_stage("stages.check_params"), passed=("params",))

    p = sub.add_parser("info", help="print model parameter counts")
    _params(p)
    p.set_defaults(func=_stage("stages.param_counts"), passed=("params",))

    for name, module, prev in (
        ("train-embedding", "stages.train_embedding", None),
        ("train-trajectory", "stages.train_trajectory", "--embedding"),
    ):
        p = sub.add_parser(name, help=f"stage {name}")
        _params(p)
        p.add_argument("--train", type=Path, required=True, help="train split directory")
        p.add_argument("--val", type=Path, required=True, help="val split directory")
        if prev:
            p.add_argument(prev, type=Path, required=True, help="embedding model directory")
        p.add_argument("--out", type=Path, required=True, help="model output directory")
        p.add_argument("--log-csv", type=Path, required=True, help="per-epoch metrics CSV")
        passed = ("params", "train", "val", "out", "log_csv") + (("embedding",) if prev else ())
        p.set_defaults(func=_stage(module), passed=passed)

    p = sub.add_parser("evaluate", help="stage evaluate")
    _params(p)
    for name, what in SET_ARGS.items():
        p.add_argument(f"--{name.replace('_', '-')}", type=Path, required=True, help=what)
    p.add_argument("--trajectory", type=Path, required=True, help="trajectory model directory")
    p.add_argument("--embedding", type=Path, required=True, help="embedding model directory")
    p.add_argument("--future-trajectory", type=Path, default=None, help="optional model trained on lidar.context=future")
    p.add_argument("--trajectory-metrics", type=Path, required=True, help="headline JSON: the model's open-loop metrics")
    p.add_argument("--safety-metrics", type=Path, required=True, help="headline JSON: closed loop with the safety filter")
    p.add_argument("--reference-metrics", type=Path, required=True, help="headline JSON: the expert and blind rows")
    p.add_argument("--embedding-metrics", type=Path, required=True, help="headline JSON: the embedding's zero-shot accuracy")
    p.add_argument("--out", type=Path, required=True, help="directory for per-sample predictions")
    p.add_argument("--timings", type=Path, default=None, help="optional JSON of latency and phase seconds (not for DVC)")
    p.set_defaults(
        func=_stage("stages.evaluate"),
        passed=("params", *SET_ARGS, "trajectory", "embedding", "future_trajectory")
        + ("trajectory_metrics", "safety_metrics", "reference_metrics", "embedding_metrics", "out", "timings"),
    )

    p = sub.add_parser("plot", help="stage plot")
    _params(p)
    plot_paths = {
        "--eval": "evaluate's prediction directory",
        "--train-trajectory-log": "train-trajectory's per-epoch CSV",
        "--train-embedding-log": "train-embedding's per-epoch CSV",
        "--split-metrics": "split's sizes JSON (shown where present)",
        "--generate-metrics": "generate's figures JSON (shown where present)",
        "--report": "Markdown report to write",
        "--per-category": "per-category metrics CSV to write",
        "--template": "offline HTML page for `dvc plots show` to write",
        "--figures": "directory of the PNG figures",
    }
    for flag, text in plot_paths.items():
        p.add_argument(flag, type=Path, required=True, help=text)
    p.set_defaults(func=_stage("stages.plot"), passed=("params", *(f[2:].replace("-", "_") for f in plot_paths)))

    p = sub.add_parser("mlflow-reroot", help="point a copied or moved repo's MLflow store at its own mlartifacts/")
    p.add_argument("--root", type=Path, default=None, help="repo root (default: the DVC project around the working directory)")
    p.set_defaults(func=_stage("stages.reroot"), passed=("root",))

    p = sub.add_parser("predict", help="predict a trajectory for a scene and an instruction")
    p.add_argument("--checkpoint", type=Path, required=True, help="trajectory model directory or checkpoint file")
    p.add_argument("--scene", type=Path, default=None, help="scene JSON file (see README for the schema)")
    p.add_argument("--data", type=Path, default=None, help="dataset directory, with --sample-id")
    p.add_argument("--sample-id", default=None, help="sample id in --data")
    p.add_argument("--instruction", required=True, help="instruction text")
    p.add_argument("--png", type=Path, default=None, help="optional PNG of the plan")
    p.add_argument("--safety", choices=("on", "off"), default=None, help="screen the plan with the safety filter (default: safety.enabled)")
    p.set_defaults(
        func=_stage("inference.predict"), passed=("checkpoint", "scene", "data", "sample_id", "instruction", "png", "safety")
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    kwargs = {k: getattr(args, k) for k in args.passed}
    kwargs = {("params_path" if k == "params" else k): v for k, v in kwargs.items()}
    try:
        args.func(**kwargs)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the system refused (a full disk, no permission): outputs are written atomically
        where = f": {exc.filename}" if exc.filename else ""
        print(f"error: {exc.strerror or exc}{where}; the previous outputs are unchanged", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
