"""Figures: the plot stage writes non-empty PNGs and links each from its report; robust log reading, case selection."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eval_fixtures import evaluated, tiny_models  # noqa: F401  (fixtures)
from zstl.reporting import plots
from zstl.config import load_params
from zstl.stages import plot as plot_stage

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

TRAJECTORY_CSV = (
    "epoch,lr,train_nll,train_collision,train_contrastive,train_total,val_nll,val_collision,val_contrastive,val_total,samples_per_s,seconds\n"
    "1,1e-4,1.5,0.20,1.9,2.1,1.4,0.22,1.7,2.0,10,3\n"
    "2,5e-5,1.2,0.10,1.8,1.6,1.3,0.12,1.7,1.8,10,3\n"
)
EMBEDDING_CSV = (
    "epoch,lr,train_infonce_text_depth,train_total,val_infonce_text_depth,val_total\n1,1e-3,2.0,8.0,1.9,7.5\n"
)


@pytest.fixture(scope="module")
def plotted(evaluated: dict, tmp_path_factory: pytest.TempPathFactory, tiny_dataset: dict[str, Path]) -> Path:
    root = tmp_path_factory.mktemp("plots")
    (root / "logs").mkdir()
    (root / "logs" / "train_trajectory.csv").write_text(TRAJECTORY_CSV)
    (root / "logs" / "train_embedding.csv").write_text(EMBEDDING_CSV)
    plot_stage.run(tiny_dataset["params"], evaluated["eval"], root / "logs", root / "plots")
    return root / "plots"


def test_plot_stage_writes_nonempty_pngs(plotted: Path) -> None:
    figures = sorted((plotted / "figures").glob("*.png"))
    names = {f.name for f in figures}
    assert {
        "fig3_trajectory_nll.png",
        "fig4_total_loss.png",
        "fig5_collision_loss.png",
        "fig6_fpe_histogram.png",
    } <= names
    assert {f"fig{n}_{case}.png" for n, (case, _) in plots.CASES.items()} <= names
    assert {
        "gallery_by_category.png",
        "per_category.png",
        "embedding_recall.png",
        "embedding_similarity_test.png",
    } <= names
    for figure in figures:
        content = figure.read_bytes()
        assert content.startswith(PNG_MAGIC) and len(content) > 5000, figure.name


def test_plot_stage_report_links_every_figure_it_wrote(plotted: Path) -> None:
    report = (plotted / "report.md").read_text()
    links = [line.split("](")[1].rstrip(")") for line in report.splitlines() if line.startswith("![")]
    assert links and all((plotted / link).is_file() for link in links)
    assert len(links) == len(list((plotted / "figures").glob("*.png")))
    table = (plotted / "per_category.csv").read_text()
    assert table.startswith("category,policy,n,pose_success_pct,success_pct")
    assert {line.split(",")[1] for line in table.splitlines()[1:]} == {"model", "blind"}
    assert "{plot_divs}" in (plotted / plot_stage.DVC_PLOTS_TEMPLATE).read_text()


def test_per_category_table_is_long_format_over_the_rows_present() -> None:
    metrics = dict(n=4, pose_success_pct=50.0, success_pct=25.0, collision_free_pct=100.0)
    metrics |= dict(fpe_cm=3.0, heading_error_deg=2.0, mpe_cm=1.0, nll=-1.0)
    per_category = {"forward": metrics, "stop": {**metrics, "pose_success_pct": 75.0}}
    trajectory = {"model": {"test": {"per_category": per_category}}, "blind": {"val": {"per_category": per_category}}}
    table = plots.per_category_table(trajectory)  # blind has no test set: left out
    assert table[["category", "policy", "pose_success_pct"]].values.tolist() == [
        ["forward", "model", 50.0],
        ["stop", "model", 75.0],
    ]
    both = plots.per_category_table({**trajectory, "blind": {"test": {"per_category": per_category}}})
    assert both["policy"].tolist() == ["model", "model", "blind", "blind"]


def test_read_log_tolerates_missing_files_and_columns(tmp_path: Path) -> None:
    assert plots.read_log(tmp_path / "absent.csv") is None
    (tmp_path / "no_epoch.csv").write_text(" train_nll , val_nll\n2.0,2.5\n1.0,1.5\n")
    frame = plots.read_log(tmp_path / "no_epoch.csv")
    assert frame["epoch"].tolist() == [1, 2] and "train_nll" in frame.columns
    fig = plots.loss_curves({"a": frame, "b": None}, "collision", "title")
    assert len(fig.axes) == 2 and all(not ax.lines for ax in fig.axes)  # no such column: a note, no curve
    fig = plots.loss_curves({"a": frame}, "nll", "title")
    assert len(fig.axes[0].lines) == 2  # train and val; no val_total, so no best-epoch marker


def test_fpe_histogram_marks_the_threshold() -> None:
    fig = plots.fpe_histogram({"test": np.array([1.0, 5.0, 30.0])}, threshold_cm=10.0)
    assert any(np.allclose(line.get_xdata(), 10.0) for line in fig.axes[0].lines)


def test_spread_by_error_picks_best_median_worst() -> None:
    fpe = np.array([5.0, 1.0, 9.0, 3.0, 7.0, 100.0])
    assert plots.spread_by_error(fpe, np.array([0, 1, 2, 3, 4]), 3) == [1, 0, 2]
    assert plots.spread_by_error(fpe, np.array([5]), 3) == [5]
    assert plots.spread_by_error(fpe, np.array([], dtype=int), 3) == []


def _pred(paths: list[np.ndarray], categories: list[str], obstacles: list[int]) -> dict[str, np.ndarray]:
    """Predictions with just what ``case_masks`` reads; scene k has k small boxes."""
    scenes = [{"arena_size": 8.0, "walls": [], "boxes": [[0, 3, 0.1, 0.1, 0]] * k, "circles": []} for k in obstacles]
    return {
        "expert_poses": np.stack(paths),
        "mask": np.ones((len(paths), len(paths[0]) - 1)),
        "category": np.array(categories),
        "scene": np.array([json.dumps(s) for s in scenes]),
    }


def test_case_masks() -> None:
    t = np.linspace(0, 1, 51)[:, None]
    straight = np.hstack([2.5 * t, 0 * t, 0 * t])  # 2.5 m ahead: the longest
    curve = np.hstack([np.sin(2 * t), 1 - np.cos(2 * t), 2 * t])  # a 2 rad arc of radius 1
    sideways = np.hstack([0 * t, 1.5 * t, np.pi / 2 * t])  # ends 1.5 m to the left
    masks = plots.case_masks(
        _pred([straight, curve, sideways], ["forward", "follow_corridor", "take_opening"], [0, 1, 5])
    )
    assert masks["curved"].tolist() == [False, True, True]
    assert masks["goal_misalignment"].tolist() == [False, True, True]
    assert masks["corridor"].tolist() == [False, True, True]
    assert masks["cluttered"].tolist() == [False, False, True]
    assert masks["long_horizon"].tolist() == [True, False, False]  # the longest quarter


def test_a_plot_that_fails_part_way_leaves_the_previous_plots(plotted: Path, evaluated: dict, tiny_dataset: dict[str, Path], monkeypatch) -> None:
    from zstl.reporting import report

    before = {p: p.read_bytes() for p in plotted.rglob("*") if p.is_file()}

    def fail(*args, **kwargs):
        raise RuntimeError("the report failed after the figures were drawn")

    monkeypatch.setattr(report, "report_markdown", fail)
    with pytest.raises(RuntimeError, match="after the figures were drawn"):
        plot_stage._draw(load_params(tiny_dataset["params"]), evaluated["eval"], plotted.parent / "logs", plotted)
    assert {p: p.read_bytes() for p in plotted.rglob("*") if p.is_file()} == before
