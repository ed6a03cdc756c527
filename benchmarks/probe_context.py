"""Does the trajectory model's context carry the scene geometry the perception tasks need?

    python benchmarks/probe_context.py [--checkpoint models/trajectory] [--train data/split/train] [--val data/split/val]

Linear probes (ridge regression, its penalty chosen by 5-fold cross-validation on ``train``) from
the frozen context tokens to geometric labels that the generator's scenes and experts define,
scored on ``val``: R^2 and the root-mean-square error for a quantity, accuracy for a side (the
sign of a ridge fit to +-1).
The labels are read from the stored scene and the expert's path, for the diagnosis only; nothing
at inference reads them.

* ``go_around``: the obstacle's distance ahead and lateral offset (m, left +), and the side the
  expert passes it on;
* ``take_opening``: the distance the expert drives before it turns (m), and the instructed side;
* ``follow_corridor``: the corridor's heading change over the expert's path (rad, left +);
* ``approach``: the distance the expert drives to the stop (m).

Feature sets: the current scan's LiDAR token (the last of the 51, history LiDAR), the mean of the
49 depth tokens, both, and as the ceiling a probe can reach from the raw input, the current scan's
360 ranges themselves. A label the raw scan predicts and the tokens do not is geometry the encoders
lose.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from zstl.data.reader import load
from zstl.inference.policy import model_batch, stored_observation
from zstl.models.checkpoint import load_model
from zstl.schema import keys

ALPHAS = np.logspace(-3, 4, 15)
TURN_DEG = 30.0  # the expert "turns" where its heading first leaves the start's by this much


def _frame(data: dict, i: int, xy: np.ndarray) -> np.ndarray:
    """Points (N, 2) in sample i's start frame: x ahead, y left."""
    x0, y0, theta = data[keys.START][i]
    c, s = math.cos(theta), math.sin(theta)
    d = np.asarray(xy, dtype=np.float64) - [x0, y0]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def _expert_path(data: dict, i: int) -> np.ndarray:
    steps = int(round(float(np.sum(data[keys.MASK][i]))))
    return np.asarray(data[keys.EXPERT_POSES][i][: steps + 1], dtype=np.float64)  # (steps + 1, 3)


def _heading_change(path: np.ndarray) -> np.ndarray:
    return np.unwrap(path[:, 2]) - path[0, 2]


def _driven(path: np.ndarray) -> np.ndarray:
    """Cumulative distance along the path (steps + 1,)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1))])


def _obstacle(data: dict, i: int) -> np.ndarray:
    """go_around's obstacle (the scene's last circle) ahead and left of the start (2,)."""
    return _frame(data, i, np.asarray(data[keys.CIRCLES][i])[-1:, :2])[0]


def _pass_side(data: dict, i: int) -> float:
    """+1 where the expert passes go_around's obstacle on the left, -1 on the right."""
    path = _frame(data, i, _expert_path(data, i)[:, :2])
    ahead = _obstacle(data, i)[0]
    return 1.0 if path[np.argmin(np.abs(path[:, 0] - ahead)), 1] > _obstacle(data, i)[1] else -1.0


def _distance_before_turn(data: dict, i: int) -> float:
    path = _expert_path(data, i)
    turned = np.abs(_heading_change(path)) > math.radians(TURN_DEG)
    return float(_driven(path)[int(np.argmax(turned)) if turned.any() else -1])


LABELS: dict[str, dict[str, tuple[str, Callable[[dict, int], float]]]] = {
    "go_around": {
        "obstacle distance ahead (m)": ("quantity", lambda d, i: float(_obstacle(d, i)[0])),
        "obstacle lateral offset (m)": ("quantity", lambda d, i: float(_obstacle(d, i)[1])),
        "side the expert passes on": ("side", _pass_side),
    },
    "take_opening": {
        "distance driven before the turn (m)": ("quantity", _distance_before_turn),
        "instructed side": ("side", lambda d, i: 1.0 if json.loads(d[keys.TASK_PARAMS][i])["side"] == "left" else -1.0),
    },
    "follow_corridor": {
        "heading change along the corridor (rad)": ("quantity", lambda d, i: float(_heading_change(_expert_path(d, i))[-1])),
    },
    "approach": {
        "distance to the stop (m)": ("quantity", lambda d, i: float(_driven(_expert_path(d, i))[-1])),
    },
}


def context_features(model: torch.nn.Module, data: dict, context: str, batch_size: int = 64) -> dict[str, np.ndarray]:
    """Per sample: the current scan's LiDAR token, the mean depth token (N, d) each, and the raw scan (N, 360)."""
    n, lidar, depth, raw = len(data[keys.SAMPLE_ID]), [], [], []
    for a in range(0, n, batch_size):
        obs = stored_observation(data, np.arange(a, min(a + batch_size, n)), context)
        with torch.inference_mode():
            tokens = model.tokens(model_batch(obs))
        lidar.append(tokens["lidar"][:, -1].float().numpy())  # (b, d): the scan at the start pose
        depth.append(tokens["depth"].mean(dim=1).float().numpy())
        raw.append(np.asarray(obs.lidar, dtype=np.float64)[:, -1])  # (b, 360)
    lidar_tokens, depth_tokens = np.concatenate(lidar), np.concatenate(depth)
    return {
        "LiDAR token": lidar_tokens,
        "depth tokens (mean)": depth_tokens,
        "LiDAR + depth tokens": np.concatenate([lidar_tokens, depth_tokens], axis=1),
        "raw current scan (ceiling)": np.concatenate(raw),
    }


def _ridge(x: np.ndarray, y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Standardised ridge fit: (mean, scale, weights, intercept)."""
    mean, scale = x.mean(0), x.std(0) + 1e-8
    z = (x - mean) / scale
    w = np.linalg.solve(z.T @ z + alpha * np.eye(z.shape[1]), z.T @ (y - y.mean()))
    return mean, scale, w, float(y.mean())


def _predict(fit: tuple[np.ndarray, np.ndarray, np.ndarray, float], x: np.ndarray) -> np.ndarray:
    mean, scale, w, b = fit
    return ((x - mean) / scale) @ w + b


def _score(kind: str, y: np.ndarray, pred: np.ndarray) -> float:
    if kind == "side":
        return float(np.mean(np.sign(pred) == y))
    return float(1.0 - np.sum((y - pred) ** 2) / max(np.sum((y - y.mean()) ** 2), 1e-12))


def probe(kind: str, x: np.ndarray, y: np.ndarray, x_val: np.ndarray, y_val: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """Val score of the ridge probe whose penalty wins 5-fold cross-validation on the training rows,
    and its val root-mean-square error (in the label's unit; for a side, of the +-1 fit)."""
    folds = np.random.default_rng(seed).permutation(len(y)) % 5
    cv = []
    for alpha in ALPHAS:
        scores = []
        for k in range(5):
            fit = _ridge(x[folds != k], y[folds != k], alpha)
            scores.append(_score(kind, y[folds == k], _predict(fit, x[folds == k])))
        cv.append(np.mean(scores))
    pred = _predict(_ridge(x, y, float(ALPHAS[int(np.argmax(cv))])), x_val)
    return _score(kind, y_val, pred), float(np.sqrt(np.mean((y_val - pred) ** 2)))


def _shown(kind: str, label: str, score: float, rmse: float) -> str:
    """A cell: accuracy % for a side; R^2 and the residual, in cm or degrees, for a quantity."""
    if kind == "side":
        return f"{100 * score:.1f}"
    residual = f"{100 * rmse:.1f} cm" if label.endswith("(m)") else f"{math.degrees(rmse):.1f} deg"
    return f"{score:.2f} ({residual})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=Path("models/trajectory"))
    parser.add_argument("--train", type=Path, default=Path("data/split/train"))
    parser.add_argument("--val", type=Path, default=Path("data/split/val"))
    args = parser.parse_args()
    model, params = load_model(args.checkpoint, "trajectory")
    model.eval()
    splits = {name: load(path) for name, path in (("train", args.train), ("val", args.val))}
    rows = []
    for category, labels in LABELS.items():
        subsets, features = {}, {}
        for name, data in splits.items():
            index = np.flatnonzero(np.asarray(data[keys.CATEGORY]) == category)
            subsets[name] = {k: (v[index] if isinstance(v, np.ndarray) else [v[i] for i in index]) for k, v in data.items()}
        targets = {  # the labels first: a bad label fails before the slow forward passes
            label: {name: np.array([fn(d, i) for i in range(len(d[keys.SAMPLE_ID]))]) for name, d in subsets.items()}
            for label, (_, fn) in labels.items()
        }
        for name in splits:
            features[name] = context_features(model, subsets[name], params.lidar.context)
        for label, (kind, _) in labels.items():
            y = targets[label]
            cells = [probe(kind, features["train"][f], y["train"], features["val"][f], y["val"]) for f in features["train"]]
            metric = "accuracy %" if kind == "side" else "R^2 (val RMSE)"
            shown = [_shown(kind, label, *c) for c in cells]
            rows.append([category, label, metric, f"{len(y['train'])} / {len(y['val'])}", *shown])
    header = ["category", "label", "val metric", "n train / val", *features["train"]]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
