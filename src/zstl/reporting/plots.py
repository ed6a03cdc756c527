"""Figures of the ``plot`` stage (matplotlib, headless); ``reporting.report`` writes the report that shows them.

Figures follow the paper's numbering: Fig. 3-5 are the training curves (trajectory
NLL, total loss, collision loss) from the per-epoch CSVs, Fig. 6 the histogram of
final position errors with the success threshold, Figs. 7-11 galleries of predicted
against expert paths (corridor, long-horizon, cluttered, goal-misalignment and
curved cases, chosen by ``reporting.cases``). Further figures: best / median / worst
plans per category, per-category bars, the embedding model's cross-modal similarity
matrices and recall bars.

Every figure is drawn from evaluate's outputs only (``summary.json`` and the
per-sample ``<set>.npz``); no model or dataset is loaded here.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from zstl.core.errors import UserError
from zstl.schema.names import BLIND, EXPERT, FUTURE_MODEL, MODEL, PER_CATEGORY, ROWS, SAFETY_ROWS, TEST
from zstl.reporting.cases import CASES, case_masks, spread_by_error
from zstl.reporting.render import (
    EXPERT_COLOR,
    PREDICTED_COLOR,
    Figure,
    draw_band,
    draw_candidates,
    draw_path,
    draw_robot,
    draw_scene,
    plt,
)
from zstl.sim.instructions import CATEGORIES, PERCEPTION_CATEGORIES
from zstl.sim.scene import Scene
from zstl.sim.scene_json import scene_from_dict

ROW_COLORS = {MODEL: "tab:blue", FUTURE_MODEL: "tab:purple", BLIND: "tab:gray", EXPERT: "tab:green"}


# ----- training curves ----------------------------------------------------------------


def read_log(path: Path) -> pd.DataFrame | None:
    """A per-epoch CSV with an ``epoch`` column (the row number when absent); None if missing or empty."""
    path = Path(path)
    if not path.is_file() or path.stat().st_size == 0:
        return None
    try:
        frame = pd.read_csv(path)
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read the training log {path}: {exc}") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    if frame.empty:
        return None
    if "epoch" not in frame.columns:
        frame["epoch"] = np.arange(1, len(frame) + 1)
    return frame


def loss_curves(logs: Mapping[str, pd.DataFrame | None], term: str, title: str) -> Figure:
    """``train_<term>`` and ``val_<term>`` per epoch, one panel per log that has them."""
    fig, axes = plt.subplots(1, len(logs), figsize=(5 * len(logs), 3.6), squeeze=False)
    for ax, (name, frame) in zip(axes[0], logs.items()):
        columns = [] if frame is None else [c for c in (f"train_{term}", f"val_{term}") if c in frame.columns]
        for column in columns:
            ax.plot(frame["epoch"], frame[column], marker="o", ms=3, label=column.split("_")[0])
        if columns and "val_total" in frame.columns:
            best = frame["epoch"][frame["val_total"].idxmin()]
            ax.axvline(best, color="gray", ls=":", label=f"best checkpoint (epoch {best})")
        if columns:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, f"no {term} column in this log", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel("epoch")
        ax.set_ylabel(term)
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


# ----- per-sample figures -------------------------------------------------------------


def fpe_histogram(fpe: Mapping[str, np.ndarray], threshold_cm: float) -> Figure:
    """Final position errors per set, log-spaced bins, with the success threshold marked."""
    values = np.concatenate([np.asarray(v) for v in fpe.values()])
    top = max(float(values.max()) if values.size else 1.0, threshold_cm * 2)
    bins = np.logspace(np.log10(0.1), np.log10(top * 1.05), 40)
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, v in fpe.items():
        ax.hist(np.clip(v, 0.1, None), bins=bins, histtype="step", lw=1.8, label=f"{name} (n={len(v)})")
    ax.axvline(threshold_cm, color="tab:red", ls="--", label=f"success threshold {threshold_cm:g} cm")
    ax.set_xscale("log")
    ax.set_xlabel("final position error (cm)")
    ax.set_ylabel("samples")
    ax.set_title("Fig. 6: final position errors (open loop)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _scene(pred: Mapping[str, np.ndarray], i: int) -> Scene:
    stored = json.loads(str(pred["scene"][i]))
    return scene_from_dict(stored, default_arena=stored["arena_size"])


def plan_panel(
    ax: Any, scene: Scene, poses: np.ndarray, cov: np.ndarray, radius: float, expert: np.ndarray | None, title: str
) -> None:
    """Top-down scene with the predicted path, its 1-sigma ellipses and footprint, and the expert's path."""
    draw_scene(ax, scene)
    if expert is not None:
        draw_path(ax, expert, EXPERT_COLOR, "expert", radius=radius)
    draw_band(ax, poses, cov, PREDICTED_COLOR)
    draw_path(ax, poses, PREDICTED_COLOR, "predicted", radius=radius)
    draw_robot(ax, poses[0], radius, "black")
    points = np.concatenate([poses[:, :2]] + ([expert[:, :2]] if expert is not None else []))
    centre, half = (points.max(0) + points.min(0)) / 2, max(float((points.max(0) - points.min(0)).max()) / 2 + 1.0, 1.5)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_title(title, fontsize=7)


def gallery(
    pred: Mapping[str, np.ndarray], rows: Sequence[Sequence[int]], row_labels: Sequence[str], radius: float, title: str
) -> Figure:
    """A grid of plan panels: one row per list of sample indices, each the whole executed path
    (with no ground-truth length: an overshoot shows) against the expert's."""
    columns = max([len(r) for r in rows] + [1])
    fig, axes = plt.subplots(len(rows), columns, figsize=(3.0 * columns, 3.2 * len(rows)), squeeze=False)
    for axes_row, indices, label in zip(axes, rows, row_labels):
        for ax in axes_row:
            ax.axis("off")
        for ax, i in zip(axes_row, indices):
            ax.axis("on")
            instruction = textwrap.fill(f'{label + ": " if label else ""}"{pred["instruction"][i]}"', 42)
            outcome = f"{pred['category'][i]}, FPE {pred['fpe_cm'][i]:.1f} cm, {'clear' if pred['collision_free'][i] else 'COLLIDES'}"
            caption = f"{instruction}\n{outcome}"
            plan_panel(
                ax,
                _scene(pred, i),
                pred["pred_poses"][i],
                pred["position_cov"][i],
                radius,
                pred["expert_poses"][i],
                caption,
            )
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.03, 1, 0.98))
    return fig


def case_gallery(pred: Mapping[str, np.ndarray], case: str, title: str, k: int, radius: float) -> Figure:
    rows = np.flatnonzero(case_masks(pred)[case])
    picks = spread_by_error(pred["fpe_cm"], rows, k)
    labels = ["best", "median", "worst"] if len(picks) == 3 else [f"#{j + 1} by FPE" for j in range(len(picks))]
    fig = gallery(pred, [picks], [""], radius, f"{title}: {len(rows)} test samples")
    for ax, label in zip(fig.axes, labels):
        ax.set_title(f"{label}: " + ax.get_title(), fontsize=7)
    return fig


def category_gallery(pred: Mapping[str, np.ndarray], k: int, radius: float) -> Figure:
    """Best, median and worst plans of each category (one row per category)."""
    present = [c for c in CATEGORIES if np.any(pred["category"] == c)]
    rows = [spread_by_error(pred["fpe_cm"], np.flatnonzero(pred["category"] == c), k) for c in present]
    return gallery(pred, rows, present, radius, "Best, median and worst test plans per category")


def safety_figure(pred: Mapping[str, np.ndarray], radius: float) -> Figure:
    """One test scene with the safety filter's candidates: rejected grey, clear green, the chosen one bold."""
    i = int(pred["safety_example_index"])
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    draw_scene(ax, _scene(pred, i))
    draw_candidates(ax, pred["safety_example_candidate_poses"], pred["safety_example_candidate_clear"])
    draw_path(ax, pred["expert_poses"][i], EXPERT_COLOR, "expert")
    draw_path(ax, pred["pred_poses"][i], "tab:red", "plan (mu)")
    draw_path(ax, pred["safety_poses"][i], PREDICTED_COLOR, "executed (filtered)", radius=radius)
    draw_robot(ax, pred["expert_poses"][i][0], radius, "black")
    fallback = " (fallback: no candidate clear)" if pred["model_safety_fallback"][i] else ""
    ax.set_title(f'"{pred["instruction"][i]}"{fallback}', fontsize=9)
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    return fig


# ----- summary figures ----------------------------------------------------------------


def category_bars(trajectory: Mapping[str, Any], split: str = TEST) -> Figure:
    """Pose success, the paper's success and FPE per category for the model(s) and the blind baseline."""
    rows = {
        name: trajectory[name][split][PER_CATEGORY]
        for name in ROWS
        if name not in (EXPERT, *SAFETY_ROWS) and split in trajectory.get(name, {})
    }
    present = [c for c in CATEGORIES if any(c in r for r in rows.values())]
    fig, axes = plt.subplots(3, 1, figsize=(12, 9), sharex=True)
    width = 0.8 / max(len(rows), 1)
    x = np.arange(len(present))
    for ax, metric in zip(axes, ("pose_success_pct", "success_pct", "fpe_cm")):
        for j, (name, per_category) in enumerate(rows.items()):
            values = [per_category.get(c, {}).get(metric, np.nan) for c in present]
            ax.bar(x + (j - (len(rows) - 1) / 2) * width, values, width, label=name, color=ROW_COLORS.get(name))
        ax.set_ylabel(metric)
        ax.grid(axis="y", alpha=0.3)
    axes[2].set_yscale("log")
    axes[2].set_ylim(bottom=0.1)
    axes[0].legend(fontsize=8, ncol=len(rows))
    axes[2].set_xticks(x, [f"{c}*" if c in PERCEPTION_CATEGORIES else c for c in present], rotation=30, ha="right")
    fig.suptitle(f"Per-category open-loop metrics on {split} (* perception-dependent)")
    fig.tight_layout()
    return fig


def similarity_figure(matrices: Mapping[str, Sequence[Sequence[float]]], split: str) -> Figure:
    """Mean cross-modal cosine similarity between categories, one heatmap per modality pair."""
    fig, axes = plt.subplots(1, len(matrices), figsize=(4.6 * len(matrices), 4.6), squeeze=False)
    for ax, (pair, matrix) in zip(axes[0], matrices.items()):
        image = ax.imshow(np.asarray(matrix, dtype=float), cmap="viridis")  # null (absent category) -> NaN, blank
        a, b = pair.split("_")
        ax.set_title(f"{a} (rows) vs {b} (columns)", fontsize=9)
        ax.set_xticks(range(len(CATEGORIES)), CATEGORIES, rotation=90, fontsize=6)
        ax.set_yticks(range(len(CATEGORIES)), CATEGORIES, fontsize=6)
        fig.colorbar(image, ax=ax, fraction=0.046)
    fig.suptitle(f"Embedding mode: mean cosine similarity between categories ({split})")
    fig.tight_layout()
    return fig


def recall_figure(embedding: Mapping[str, Any]) -> Figure:
    """Recall@1/5/10 per retrieval direction, at sample and category level, per set."""
    levels = ("sample", "category")
    fig, axes = plt.subplots(len(embedding), len(levels), figsize=(13, 3.8 * len(embedding)), squeeze=False)
    for axes_row, (split, results) in zip(axes, embedding.items()):
        for ax, level in zip(axes_row, levels):
            directions = list(results[level])
            x = np.arange(len(directions))
            for j, k in enumerate((1, 5, 10)):
                ax.bar(
                    x + (j - 1) * 0.27,
                    [results[level][d][f"recall_at_{k}_pct"] for d in directions],
                    0.27,
                    label=f"R@{k}",
                )
            ax.set_xticks(x, [d.replace("_to_", "->") for d in directions], rotation=30, ha="right", fontsize=7)
            ax.set_ylim(0, 100)
            ax.set_ylabel("recall (%)")
            ax.set_title(f"{split}, {level} level", fontsize=9)
            ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def figure_jobs(
    summary: Mapping[str, Any],
    predictions: Mapping[str, Mapping[str, np.ndarray]],
    logs: Mapping[str, pd.DataFrame | None],
    k: int,
) -> dict[str, tuple[str, Callable[[], Figure]]]:
    """File name -> (caption, function drawing the figure) for everything the report shows."""
    meta, test = summary["meta"], predictions[TEST]
    radius, trajectory_log = meta["robot_radius"], {"train-trajectory": logs.get("trajectory")}
    jobs: dict[str, tuple[str, Callable[[], Figure]]] = {
        "fig3_trajectory_nll.png": (
            "Fig. 3: trajectory NLL per epoch",
            lambda: loss_curves(trajectory_log, "nll", "Fig. 3: trajectory NLL"),
        ),
        "fig4_total_loss.png": (
            "Fig. 4: total loss per epoch",
            lambda: loss_curves(
                {"train-trajectory": logs.get("trajectory"), "train-embedding": logs.get("embedding")},
                "total",
                "Fig. 4: total loss",
            ),
        ),
        "fig5_collision_loss.png": (
            "Fig. 5: collision loss per epoch",
            lambda: loss_curves(trajectory_log, "collision", "Fig. 5: collision loss"),
        ),
        "fig6_fpe_histogram.png": (
            "Fig. 6: final position errors",
            lambda: fpe_histogram({s: p["fpe_cm"] for s, p in predictions.items()}, meta["success_threshold_cm"]),
        ),
    }
    for number, (case, title) in CASES.items():
        jobs[f"fig{number}_{case}.png"] = (
            f"Fig. {number}: {title}",
            lambda case=case, title=title, n=number: case_gallery(test, case, f"Fig. {n}: {title}", k, radius),
        )
    jobs["gallery_by_category.png"] = (
        "Best, median and worst plans per category",
        lambda: category_gallery(test, k, radius),
    )
    jobs["per_category.png"] = ("Per-category metrics", lambda: category_bars(summary["trajectory"]))
    if "safety_example_index" in predictions[TEST]:
        jobs["safety_candidates.png"] = (
            "Safety filter candidates",
            lambda: safety_figure(predictions[TEST], summary["meta"]["robot_radius"]),
        )
    for split, matrices in summary.get("similarity", {}).items():
        jobs[f"embedding_similarity_{split}.png"] = (
            f"Embedding similarity between categories ({split})",
            lambda m=matrices, s=split: similarity_figure(m, s),
        )
    if summary.get("embedding"):
        jobs["embedding_recall.png"] = ("Embedding retrieval recall", lambda: recall_figure(summary["embedding"]))
    return jobs
