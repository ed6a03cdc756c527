"""Closed loop on val's perception tasks (or its word-determined ones): for choosing a closed-loop change on val.

    python benchmarks/closed_loop_val.py NAME [NAME ...]
    python benchmarks/closed_loop_val.py --word NAME [NAME ...]    # the word-determined categories
    python benchmarks/closed_loop_val.py --replan-every 20 NAME    # another evaluate.replan_every
    python benchmarks/closed_loop_val.py --all NAME                # every val sample
    python benchmarks/closed_loop_val.py --replan-horizon receding,shrinking NAME   # both evaluate.replan_horizon rules

evaluate runs closed loop on test and the zero-shot sets, which are reported and never
chosen on. This runs the same closed loop (``evaluation.closed_loop`` with evaluate's
``replan_every``, ``replan_horizon``, ``max_steps`` and ``stop_speed``; no safety filter) on every val sample
of the perception categories, for the planners each ``dvc exp run`` registered (NAME: the
experiment's name, ``models:/zstl-planner@<its alias>``, ``registry.alias_for``; ``candidate``:
the workspace's; or a directory holding a ``best.pt``, such as ``models/trajectory``), with the workspace's ``data/split/val``. It prints, per planner and
perception category, closed-loop pose / intent success and mean FPE beside open loop on the
same samples, and each planner's paired closed-loop difference from the first. With ``--word``
it runs on val's word-determined samples instead (drives, turns, stop), whose cells give
collision-free % in place of intent success (which only the perception tasks have).
With ``--all`` it runs on all of val. ``--replan-every K`` replans every ``K`` steps instead of
``evaluate.replan_every``, and ``--replan-horizon RULE`` ends a replanned task by ``RULE``
instead of ``evaluate.replan_horizon`` (``receding`` or ``shrinking``; both, comma-separated,
give each planner a closed-loop row per rule, each paired with the first), to choose those
settings on val.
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
    """The trajectory model of ``models:/zstl-planner@alias``, downloaded under ``where``, or of
    the checkpoint directory ``alias`` names (one holding ``best.pt``)."""
    if (Path(alias) / "best.pt").is_file():
        return load_model(Path(alias), "trajectory")[0]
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


def _outcomes(alias: str, data: dict, where: Path, replan_every: int, rule: str) -> tuple[dict, dict, np.ndarray]:
    """Open- and closed-loop aggregates on ``data`` and the closed loop's per-sample pose success."""
    params = load_params(REPO / "params.yaml")
    world, cfg, model = params.world, params.evaluate, _model(alias, where)
    plan = plan_open_loop(model_policy(model), data, "history", cfg.batch_size)
    open_loop = score(data, plan.mu, plan.log_var, executed_commands(plan), world, cfg)[0]
    run = closed_loop(
        model_policy(model), data, world, params.lidar, replan_every, cfg.batch_size,
        max_steps=cfg.max_steps, stop_speed=cfg.stop_speed, horizon_rule=rule,
    )  # fmt: skip
    closed = score(data, run.mu, run.log_var, run.commands, world, cfg)[0]
    categories = data[keys.CATEGORY]
    return aggregate(open_loop, categories), aggregate(closed, categories), closed["pose_success"]


WORD_CATEGORIES = tuple(c for c in CATEGORIES if c not in PERCEPTION_CATEGORIES)


def _cell(row: dict, middle: str) -> str:
    return f"{row['pose_success_pct']:.1f} / {row[middle]:.1f} / {row['fpe_cm']:.1f}"


RULES = ("receding", "shrinking")
USAGE = (
    "usage: python benchmarks/closed_loop_val.py [--word | --all] [--replan-every K] "
    "[--replan-horizon RULE[,RULE]] NAME [NAME ...]"
)


def _options(argv: list[str]) -> tuple[str, int | None, list[str] | None, list[str]]:
    """``--word`` / ``--all``, ``--replan-every K`` and ``--replan-horizon RULE[,RULE]`` (in any
    order, before the names), then the names."""
    which, replan_every, rules, rest = "perception", None, None, list(argv)
    while rest[:1] in (["--word"], ["--all"], ["--replan-every"], ["--replan-horizon"]):
        flag = rest.pop(0)
        if flag in ("--word", "--all"):
            which = flag[2:]
            continue
        value = rest.pop(0) if rest else ""
        if flag == "--replan-horizon":
            rules = value.split(",")
            if not all(rule in RULES for rule in rules):
                sys.exit(f"error: --replan-horizon takes {' or '.join(RULES)}, or both comma-separated, not {value!r}")
        elif not value.isdigit() or int(value) < 1:
            sys.exit(f"error: --replan-every takes a positive whole number of steps, not {value!r}")
        else:
            replan_every = int(value)
    if not rest:
        sys.exit(USAGE)
    return which, replan_every, rules, rest


SAMPLES = {  # which val samples: their group in the aggregate, its categories, and the middle cell's rate
    "perception": (names.PERCEPTION, PERCEPTION_CATEGORIES, "intent_success_pct"),
    "word": (names.WORD, WORD_CATEGORIES, "collision_free_pct"),
    "all": (names.OVERALL, CATEGORIES, "collision_free_pct"),
}


def main(argv: list[str]) -> None:
    which, replan_every, rules, aliases = _options(argv)
    evaluate = load_params(REPO / "params.yaml").evaluate
    replan_every, rules = replan_every or evaluate.replan_every, rules or [evaluate.replan_horizon]
    torch.set_num_threads(int(os.environ.get("ZSTL_THREADS", "2")))
    val = load(REPO / "data" / "split" / "val")
    group, categories, middle = SAMPLES[which]
    data = subset(val, np.flatnonzero(np.isin(val[keys.CATEGORY], categories)))
    groups = (group, *categories)
    header = ["planner", "loop", *groups, "closed loop vs first, pts [95%]", "McNemar p"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    first = None
    with tempfile.TemporaryDirectory() as tmp:
        for alias in aliases:
            for r, rule in enumerate(rules):
                open_loop, closed, outcome = _outcomes(alias, data, Path(tmp), replan_every, rule)
                first = outcome if first is None else first
                difference = stats.paired_bootstrap(outcome, first)
                paired = [f"{difference.difference_pts:+.1f} [{difference.low_pts:+.1f}, {difference.high_pts:+.1f}]"]
                p = stats.mcnemar_exact(outcome, first)
                paired.append("<0.001" if p < 0.001 else f"{p:.3f}")
                rows = [("closed", closed, paired)] if r else [("open", open_loop, ["", ""]), ("closed", closed, paired)]
                label = alias if len(rules) == 1 else f"{alias}, {rule}"
                for loop, result, extra in rows:
                    cells = [_cell(result[group], middle), *(_cell(result[names.PER_CATEGORY][c], middle) for c in categories)]
                    lines.append("| " + " | ".join([label if loop == "closed" else alias, loop, *cells, *extra]) + " |")
    what = "intent success" if which == "perception" else "collision-free"
    horizon = " and ".join(rules)
    print(f"val {group} samples: {len(data[keys.SAMPLE_ID])}, replanning every {replan_every} steps, {horizon} horizon; cells: pose success % / {what} % / mean FPE cm")
    print("\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1:])
