"""Which side of ``go_around``'s obstacle each candidate of a mixture planner passes, and which one runs.

    python benchmarks/mixture_sides.py [--checkpoint models/trajectory] [--split val] [--eval eval]
    python benchmarks/mixture_sides.py gaps [--checkpoint models/trajectory] [--split val] [--margin 0.05 0.5]

For every ``go_around`` sample of the split, each candidate plan of the mixture head
(``trajectory.modes`` > 1) is rolled out from the start pose over the whole horizon, and its
side is where it is level with the obstacle (the scene's last circle): left or right of the
obstacle's centre, as ``perception_diagnosis.py`` measures the executed plan. Prints, per
candidate, how many samples execute it (the highest score) and how often it passes on the
left, beside the expert's share of left passes; then pose success (the evaluator's thresholds,
``evaluate.success_threshold_cm`` and ``heading_threshold_deg``, at the executed plan's stop step
from ``<eval>/<split>.npz``) of the executed candidate and, as a ceiling that no planner reads, of
the candidate on the expert's side. The score's cross-entropy in the training log says
whether the scores learned anything: ln 2 = 0.693 is chance for two candidates. Last, whether
the scores' input, the mean step state, carries the side: a ridge probe
(``probe_context.probe``) fit on ``data/split/train``'s ``go_around`` samples to the side the
expert passes on, scored on the split, beside the spread of the trained scores' margin; and on
train, whether the scores' target (the winner, ``TrajectoryObjective.candidate_errors``) is the
candidate on the expert's side, and how often the highest score is the winner.

``gaps`` prints, per category of the split, how far apart the candidates' pose errors lie as the
training objective measures them (``TrajectoryObjective.candidate_errors``: each candidate
executed for the expert's steps): the runner-up's error minus the winner's, and the share of the
scores' cross-entropy weight that each category's samples would hold at each
``trajectory.mode_margin`` of ``--margin``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np
import torch

from zstl.config.evaluation import EvaluateConfig
from zstl.data.reader import load
from zstl.inference.policy import model_batch, stored_observation
from zstl.models.checkpoint import load_model
from zstl.schema import keys
from zstl.sim.kinematics import rollout
from zstl.training.objectives import build_trajectory_objective
from zstl.training.score_fit import mixture_head
from perception_diagnosis import _side_at_obstacle
from probe_context import probe


def _left_of_obstacle(start: np.ndarray, poses: np.ndarray, obstacle: np.ndarray) -> bool:
    """Whether ``poses`` (T + 1, 3) pass left of ``obstacle`` (2,) where level with it, seen from ``start`` (3,)."""
    return _side_at_obstacle(start, poses, obstacle) > 0


def _expert_left(data: dict, i: int) -> bool:
    """Whether sample ``i``'s expert passes its obstacle on the left."""
    expert = np.asarray(data[keys.EXPERT_POSES][i], dtype=np.float64).reshape(keys.HORIZON + 1, 3)
    steps = int(round(float(np.sum(data[keys.MASK][i]))))
    obstacle = np.asarray(data[keys.CIRCLES][i], dtype=np.float64).reshape(-1, 3)[-1, :2]
    return _left_of_obstacle(expert[0], expert[: steps + 1], obstacle)


def _pose_ok(final: np.ndarray, target: np.ndarray, cfg: EvaluateConfig) -> bool:
    """The evaluator's pose success of a plan that stops at ``final`` (3,), against ``target`` (3,)."""
    heading = math.degrees(abs(math.atan2(math.sin(final[2] - target[2]), math.cos(final[2] - target[2]))))
    return 100.0 * float(np.linalg.norm(final[:2] - target[:2])) < cfg.success_threshold_cm and heading < cfg.heading_threshold_deg


def _go_around(data: dict) -> dict:
    rows = np.flatnonzero(np.asarray(data[keys.CATEGORY]) == "go_around")
    return {k: (v[rows] if isinstance(v, np.ndarray) else [v[i] for i in rows]) for k, v in data.items()}


def plan_mixture(model: torch.nn.Module, data: dict, context: str) -> tuple[object, np.ndarray]:
    """The mixture of ``data``'s samples and the mean step states (N, d) the scores read, from one
    forward pass each batch of 64."""
    head = mixture_head(model)
    states: list[np.ndarray] = []
    hook = head.register_forward_hook(lambda _m, inputs, _out: states.append(inputs[0].mean(dim=1).float().numpy()))
    mixtures = []
    try:
        n = len(data[keys.SAMPLE_ID])
        for a in range(0, n, 64):
            rows = np.arange(a, min(a + 64, n))
            batch = model_batch(stored_observation(data, rows, context))
            batch |= {"actions": torch.zeros(len(rows), keys.HORIZON, 3), "mask": torch.ones(len(rows), keys.HORIZON)}
            with torch.inference_mode():
                mixtures.append(model(batch)["mixture"])
    finally:
        hook.remove()
    mixture = type(mixtures[0])(*(torch.cat(parts) for parts in zip(*mixtures)))
    return mixture, np.concatenate(states)


def candidate_sides(mixture: object, params: object, data: dict) -> tuple[np.ndarray, np.ndarray]:
    """Each candidate of ``data``'s (all ``go_around``) samples rolled out from the start pose over the
    whole horizon: the poses (N, K, T + 1, 3), and whether each passes left of the obstacle (N, K)."""
    w = params.world
    n, k = mixture.mu.shape[:2]
    starts = torch.from_numpy(np.array(data[keys.START], dtype=np.float64))  # (N, 3)
    plans = rollout(mixture.mu.double().flatten(0, 1), starts.repeat_interleave(k, dim=0), dt=w.dt, v_max=w.v_max, w_max=w.w_max)
    plans = plans.view(n, k, keys.HORIZON + 1, 3).numpy()
    obstacles = [np.asarray(data[keys.CIRCLES][i], dtype=np.float64).reshape(-1, 3)[-1, :2] for i in range(n)]
    left = np.array([[_left_of_obstacle(plans[i, 0, 0], plan, obstacles[i]) for plan in plans[i]] for i in range(n)])
    return plans, left


def candidate_errors(mixture: object, params: object, data: dict) -> np.ndarray:
    """(N, K): each candidate's pose error over the expert's steps, as the training objective measures it."""
    n = len(data[keys.SAMPLE_ID])
    batch = {
        keys.START: torch.from_numpy(np.array(data[keys.START], dtype=np.float32)),
        keys.EXPERT_POSES: torch.from_numpy(np.array(data[keys.EXPERT_POSES], dtype=np.float32)).view(n, keys.HORIZON + 1, 3),
        keys.MASK: torch.from_numpy(np.array(data[keys.MASK], dtype=np.float32)),
    }
    return build_trajectory_objective(params).candidate_errors(mixture, batch, batch[keys.MASK]).numpy()


def print_gaps(model: torch.nn.Module, params: object, split: str, margins: list[float]) -> None:
    data = load(Path("data/split") / split)
    errors = candidate_errors(plan_mixture(model, data, params.lidar.context)[0], params, data)  # (N, K)
    best = np.sort(errors, axis=1)
    gap = best[:, 1] - best[:, 0]
    objective = build_trajectory_objective(params)
    weights = [dataclasses.replace(objective, mode_margin=m).score_weights(torch.from_numpy(errors)).numpy() for m in margins]
    categories = np.asarray(data[keys.CATEGORY])
    print(f"{split} (n = {len(gap)}): the runner-up candidate's pose error minus the winner's, and each category's "
          "share of the scores' cross-entropy weight at each mode_margin m")
    shares = " | ".join(f"share at m = {m} %" for m in margins)
    print(f"| category | n | median gap | 90th percentile | min | {shares} |\n|---|---|---|---|---|{'---|' * len(margins)}")
    for name in sorted(set(categories.tolist())):
        g = gap[categories == name]
        cells = " | ".join(f"{100 * w[categories == name].sum() / w.sum():.1f}" for w in weights)
        print(f"| {name} | {len(g)} | {np.median(g):.4f} | {np.percentile(g, 90):.4f} | {g.min():.4f} | {cells} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", nargs="?", default="sides", choices=["sides", "gaps"])
    parser.add_argument("--checkpoint", type=Path, default=Path("models/trajectory"))
    parser.add_argument("--split", default="val", choices=["train", "val", "test"])
    parser.add_argument("--eval", type=Path, default=Path("eval"))
    parser.add_argument("--margin", type=float, nargs="+", default=[0.05, 0.5], help="gaps: the mode_margins whose weights are printed")
    args = parser.parse_args()
    model, params = load_model(args.checkpoint, "trajectory")
    model.eval()
    if params.trajectory.modes < 2:
        raise SystemExit("error: this planner has no mixture head (trajectory.modes: 1)")
    if args.command == "gaps":
        if min(args.margin) <= 0:
            raise SystemExit(f"error: --margin must be > 0, got {min(args.margin)}")
        return print_gaps(model, params, args.split, args.margin)
    if args.split == "train":
        raise SystemExit("error: sides scores the probe on val or test; --split train is for gaps")
    data = _go_around(load(Path("data/split") / args.split))
    rows = np.arange(len(data[keys.SAMPLE_ID]))
    mixture, states = plan_mixture(model, data, params.lidar.context)
    z = np.load(args.eval / f"{args.split}.npz")
    stop_of = dict(zip(z["sample_id"].tolist(), z["stop_step"].astype(int).tolist()))
    modes = mixture.mu.shape[1]
    chosen = mixture.logits.argmax(dim=1).numpy()
    plans, left = candidate_sides(mixture, params, data)  # (N, K, T + 1, 3), (N, K)
    expert_left, executed_ok, expert_side_ok = [], [], []
    for i in rows:
        expert = np.asarray(data[keys.EXPERT_POSES][i], dtype=np.float64).reshape(keys.HORIZON + 1, 3)
        steps = int(round(float(np.sum(data[keys.MASK][i]))))
        expert_left.append(_expert_left(data, i))
        stop = stop_of[data[keys.SAMPLE_ID][i]]
        executed_ok.append(_pose_ok(plans[i, chosen[i], stop], expert[steps], params.evaluate))
        same = np.flatnonzero(left[i] == expert_left[-1])
        expert_side_ok.append(bool(len(same)) and _pose_ok(plans[i, same[0], stop], expert[steps], params.evaluate))
    print(f"go_around on {args.split} (n = {len(rows)}); the expert passes left in {100 * np.mean(expert_left):.1f}%")
    print("| candidate | executed (highest score) | passes left % |\n|---|---|---|")
    for k in range(modes):
        print(f"| {k} | {int(np.sum(chosen == k))} | {100 * np.mean(left[:, k]):.1f} |")
    print(f"\npose success, executed candidate: {100 * np.mean(executed_ok):.1f}%; "
          f"the candidate on the expert's side (a ceiling): {100 * np.mean(expert_side_ok):.1f}%")
    train = _go_around(load(Path("data/split") / "train"))
    train_mixture, train_states = plan_mixture(model, train, params.lidar.context)
    train_left = np.array([_expert_left(train, i) for i in range(len(train[keys.SAMPLE_ID]))])
    winner = candidate_errors(train_mixture, params, train).argmin(axis=1)  # the score's training target
    winner_left = candidate_sides(train_mixture, params, train)[1][np.arange(len(winner)), winner]
    print(f"train's {len(winner)}: the winner (the scores' target) passes on the expert's side in "
          f"{100 * np.mean(winner_left == train_left):.1f}%; the highest score is the winner in "
          f"{100 * np.mean(train_mixture.logits.argmax(dim=1).numpy() == winner):.1f}%")
    accuracy, _ = probe("side", train_states, np.where(train_left, 1.0, -1.0), states, np.where(expert_left, 1.0, -1.0))
    margin = (mixture.logits[:, 0] - mixture.logits[:, 1]).numpy()
    print(f"the expert's side from the scores' input (mean step state), ridge probe fit on train's "
          f"{len(train_left)}: {100 * accuracy:.1f}% on {args.split}; the trained scores' margin "
          f"(candidate 0 - 1): mean {margin.mean():+.3f}, std {margin.std():.3f}")


if __name__ == "__main__":
    main()
