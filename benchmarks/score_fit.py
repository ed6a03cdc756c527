"""A trained mixture planner with its scores refit (``training.score_fit``), against itself as trained, on val and zs_val.

    python benchmarks/score_fit.py [--checkpoint models/trajectory] [--steps 2000] [--margin 0.0 0.5] [--lr 0.01]
    python benchmarks/score_fit.py --views all --margin 0.5 --save /tmp/refit   # start and mid-task views; keep the refit planner

For choosing ``trajectory.score_fit_steps`` / ``score_fit_margin`` without a retraining: the
checkpoint's scores are refit on ``data/split/train``'s samples (``refit_scores``, the stage's own
function, on the frozen ResNet-18's maps of its depth images, computed once, as the stage caches them)
once per ``--margin``, and each refit planner is evaluated open loop with no length given, as
``evaluate`` does, on ``data/split/val`` and ``data/generated/zs_val``, the sets made for choosing.
Prints, per set and planner, pose success with its paired difference from the checkpoint as
trained on the same samples (paired bootstrap, McNemar p), and pose / intent success of each
perception category; and, on train, how often the highest score is the winner before and after.

``--views start`` (the stage's rows) refits on train's start views; ``--views all`` on its
mid-task views too (``training.mid_task``, the views the planner was trained on, with the
params' seed), the states a replanning robot plans from. ``--save DIR`` writes the last
refit planner to ``DIR/best.pt``, for ``benchmarks/closed_loop_val.py DIR``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from zstl.data.reader import load
from zstl.evaluation import stats
from zstl.evaluation.trajectory import depth_feature_maps, plan_open_loop, score
from zstl.inference.policy import model_policy
from zstl.models import checkpoint
from zstl.schema import keys
from zstl.sim.execution import executed_commands
from zstl.sim.instructions import PERCEPTION_CATEGORIES
from zstl.training.batches import SplitData, load_split, with_depth_features
from zstl.training.mid_task import training_views
from zstl.training.objectives import build_trajectory_objective
from zstl.training.score_fit import mixture_head, refit_scores

SETS = {"val": Path("data/split/val"), "zs_val": Path("data/generated/zs_val")}
TRAIN = Path("data/split/train")


def train_rows(params: object, views: str) -> SplitData:
    """Train's start views, or (``views`` all) its start and mid-task views, as the stage builds them
    (``training_views``; none where the planner trained without them)."""
    train = load_split(TRAIN, params.lidar.context)
    mid = training_views(train, TRAIN, params) if views == "all" else None
    return train if mid is None else mid.data


def outcomes(model: torch.nn.Module, params: object, data: dict, features: torch.Tensor) -> dict[str, np.ndarray]:
    """Per-sample pose and intent success of ``model``'s open-loop plans on ``data``, no length given,
    from its depth ``features`` (``depth_feature_maps``, as evaluate plans)."""
    plan = plan_open_loop(model_policy(model), data, params.lidar.context, params.evaluate.batch_size, features)
    per_sample, _ = score(data, plan.mu, plan.log_var, executed_commands(plan), params.world, params.evaluate)
    return {"pose": per_sample["pose_success"].astype(float), "intent": per_sample["intent_success"].astype(float)}


def row(name: str, got: dict[str, np.ndarray], base: dict[str, np.ndarray], categories: np.ndarray) -> str:
    diff = stats.paired_bootstrap(got["pose"], base["pose"])
    cells = [f"{100 * got['pose'].mean():.1f}", f"{diff.difference_pts:+.1f} [{diff.low_pts:+.1f}, {diff.high_pts:+.1f}]"]
    cells.append(f"{stats.mcnemar_exact(got['pose'], base['pose']):.3f}")
    for category in PERCEPTION_CATEGORIES:
        rows = categories == category
        cells.append(f"{100 * got['pose'][rows].mean():.1f} / {100 * np.nanmean(got['intent'][rows]):.1f}")
    return f"| {name} | " + " | ".join(cells) + " |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=Path("models/trajectory"))
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--lr", type=float, default=0.01)
    parser.add_argument("--margin", type=float, nargs="+", default=[0.0, 0.5])
    parser.add_argument("--views", choices=("start", "all"), default="start")
    parser.add_argument("--save", type=Path, help="write the last margin's refit planner to SAVE/best.pt")
    args = parser.parse_args()
    if args.steps < 1 or args.lr <= 0 or min(args.margin) < 0:
        raise SystemExit("error: --steps must be >= 1, --lr > 0 and every --margin >= 0")
    if args.save is not None and args.save.exists():
        raise SystemExit(f"error: --save {args.save} exists; name a new directory")
    try:
        state, params = checkpoint.read_checkpoint(args.checkpoint, "trajectory")
    except (OSError, checkpoint.CheckpointError) as exc:
        raise SystemExit(f"error: {exc}") from None
    model = checkpoint.model_from(state, params)
    try:
        head = mixture_head(model)
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    trained = {k: v.clone() for k, v in head.score.state_dict().items()}
    batch = params.evaluate.batch_size  # the frozen ResNet-18's maps, once per set
    train = with_depth_features(train_rows(params, args.views), model.depth.feature_map, batch)
    objective = build_trajectory_objective(params)
    sets = {name: load(path) for name, path in SETS.items()}
    features = {name: depth_feature_maps(model.depth, data, batch) for name, data in sets.items()}
    base = {name: outcomes(model, params, data, features[name]) for name, data in sets.items()}
    results = {}
    for margin in args.margin:
        fit = refit_scores(model, objective, train, steps=args.steps, lr=args.lr, margin=margin)
        print(f"margin {margin}: on train's {fit.samples}, the highest score is the winner for {100 * fit.before:.1f}% "
              f"as trained, {100 * fit.after:.1f}% refit ({100 * fit.weighted_after:.1f}% weighted)")
        results[f"refit, margin {margin}"] = {name: outcomes(model, params, data, features[name]) for name, data in sets.items()}
        if args.save is not None and margin == args.margin[-1]:
            args.save.mkdir(parents=True)
            kept = {k: v for k, v in state.items() if k != "finished"}  # the stage's refit figures are not this refit's
            checkpoint.save(args.save / checkpoint.BEST, {**kept, "model": checkpoint.model_state(model, params)})
        head.score.load_state_dict(trained)
    perception = " | ".join(f"{c} pose / intent %" for c in PERCEPTION_CATEGORIES)
    for name, data in sets.items():
        categories = np.asarray(data[keys.CATEGORY])
        print(f"\n{name} (n = {len(categories)}), {args.steps} steps at lr {args.lr} on train's {args.views} views, paired with the scores as trained")
        print(f"| scores | pose % | vs as trained, pts [95%] | McNemar p | {perception} |\n|---|---|---|---|{'---|' * len(PERCEPTION_CATEGORIES)}")
        print(row("as trained", base[name], base[name], categories))
        for label, got in results.items():
            print(row(label, got[name], base[name], categories))


if __name__ == "__main__":
    main()
