"""Closed loop on val's perception tasks (or its word-determined ones): for choosing a closed-loop change on val.

    python benchmarks/closed_loop_val.py NAME [NAME ...]
    python benchmarks/closed_loop_val.py --word NAME [NAME ...]    # the word-determined categories
    python benchmarks/closed_loop_val.py --replan-every 20 NAME    # another evaluate.replan_every

evaluate runs closed loop on test and the zero-shot sets, which are reported and never
chosen on. This runs the same closed loop (``evaluation.closed_loop`` with evaluate's
``replan_every``, ``max_steps`` and ``stop_speed``; no safety filter) on every val sample
of the perception categories, for the planners each ``dvc exp run`` registered (NAME: the
experiment's name, ``models:/zstl-planner@<its alias>``, ``registry.alias_for``; ``candidate``:
the workspace's), with the workspace's ``data/split/val``. It prints, per planner and
perception category, closed-loop pose / intent success and mean FPE beside open loop on the
same samples, and each planner's paired closed-loop difference from the first. With ``--word``
it runs on val's word-determined samples instead (drives, turns, stop), whose cells give
collision-free % in place of intent success (which only the perception tasks have).
``--replan-every K`` replans every ``K`` steps instead of ``evaluate.replan_every``, to choose
that setting on val.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from ablation import REPO
from zstl.config import load_params
from zstl.data.reader import load
from zstl.evaluation import stats
from zstl.evaluation.closed_loop import closed_loop
from zstl.evaluation.trajectory import aggregate, plan_open_loop, score
from zstl.inference.policy import model_policy, subset
from zstl.inference.registry import ALIAS, alias_for
from zstl.models.checkpoint import load_model
from zstl.schema import keys, names
from zstl.sim.execution import executed_commands
from zstl.sim.instructions import CATEGORIES, PERCEPTION_CATEGORIES

MODEL = "zstl-planner"
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")


def _model(alias: str, where: Path) -> torch.nn.Module:
    """The trajectory model of ``models:/zstl-planner@alias``, downloaded under ``where``."""
    import mlflow

    from mlflow.exceptions import MlflowException

    from zstl.tracking import tracking_uri

    mlflow.set_tracking_uri(tracking_uri(REPO))
    uri = f"models:/{MODEL}@{alias if alias == ALIAS else alias_for(alias)}"
    try:
        local = Path(mlflow.artifacts.download_artifacts(artifact_uri=uri, dst_path=str(where / alias)))
    except MlflowException as exc:
        sys.exit(f"error: no planner {uri} ({exc.message}): run the experiment `{alias}` or `dvc repro` first")
    best = next(local.rglob("best.pt"))
    return load_model(best.parent, "trajectory")[0]


def _outcomes(alias: str, data: dict, where: Path, replan_every: int) -> tuple[dict, dict, np.ndarray]:
    """Open- and closed-loop aggregates on ``data`` and the closed loop's per-sample pose success."""
    params = load_params(REPO / "params.yaml")
    world, cfg, model = params.world, params.evaluate, _model(alias, where)
    plan = plan_open_loop(model_policy(model), data, "history", cfg.batch_size)
    open_loop = score(data, plan.mu, plan.log_var, executed_commands(plan), world, cfg)[0]
    run = closed_loop(
        model_policy(model), data, world, params.lidar, replan_every, cfg.batch_size,
        max_steps=cfg.max_steps, stop_speed=cfg.stop_speed,
    )  # fmt: skip
    closed = score(data, run.mu, run.log_var, run.commands, world, cfg)[0]
    categories = data[keys.CATEGORY]
    return aggregate(open_loop, categories), aggregate(closed, categories), closed["pose_success"]


WORD_CATEGORIES = tuple(c for c in CATEGORIES if c not in PERCEPTION_CATEGORIES)


def _cell(row: dict, middle: str) -> str:
    return f"{row['pose_success_pct']:.1f} / {row[middle]:.1f} / {row['fpe_cm']:.1f}"


def _options(argv: list[str]) -> tuple[bool, int | None, list[str]]:
    """``--word`` and ``--replan-every K`` (in any order, before the names), then the names."""
    word, replan_every, rest = False, None, list(argv)
    while rest[:1] in (["--word"], ["--replan-every"]):
        flag = rest.pop(0)
        if flag == "--word":
            word = True
            continue
        value = rest.pop(0) if rest else ""
        if not value.isdigit() or int(value) < 1:
            sys.exit(f"error: --replan-every takes a positive whole number of steps, not {value!r}")
        replan_every = int(value)
    if not rest:
        sys.exit("usage: python benchmarks/closed_loop_val.py [--word] [--replan-every K] NAME [NAME ...]")
    return word, replan_every, rest


def main(argv: list[str]) -> None:
    word, replan_every, aliases = _options(argv)
    replan_every = replan_every or load_params(REPO / "params.yaml").evaluate.replan_every
    torch.set_num_threads(int(os.environ.get("ZSTL_THREADS", "2")))
    val = load(REPO / "data" / "split" / "val")
    group, categories = (names.WORD, WORD_CATEGORIES) if word else (names.PERCEPTION, PERCEPTION_CATEGORIES)
    middle = "collision_free_pct" if word else "intent_success_pct"
    data = subset(val, np.flatnonzero(np.isin(val[keys.CATEGORY], categories)))
    groups = (group, *categories)
    header = ["planner", "loop", *groups, "closed loop vs first, pts [95%]", "McNemar p"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    first = None
    with tempfile.TemporaryDirectory() as tmp:
        for alias in aliases:
            open_loop, closed, outcome = _outcomes(alias, data, Path(tmp), replan_every)
            first = outcome if first is None else first
            difference = stats.paired_bootstrap(outcome, first)
            paired = [f"{difference.difference_pts:+.1f} [{difference.low_pts:+.1f}, {difference.high_pts:+.1f}]"]
            p = stats.mcnemar_exact(outcome, first)
            paired.append("<0.001" if p < 0.001 else f"{p:.3f}")
            for loop, result, extra in (("open", open_loop, ["", ""]), ("closed", closed, paired)):
                cells = [_cell(result[group], middle), *(_cell(result[names.PER_CATEGORY][c], middle) for c in categories)]
                lines.append("| " + " | ".join([alias, loop, *cells, *extra]) + " |")
    what = "collision-free" if word else "intent success"
    print(f"val {group} samples: {len(data[keys.SAMPLE_ID])}, replanning every {replan_every} steps; cells: pose success % / {what} % / mean FPE cm")
    print("\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1:])
