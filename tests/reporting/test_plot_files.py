"""The plot stage's files: non-empty PNGs, each linked from the report, the CSV and the page; all or nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from eval_fixtures import evaluated, tiny_models  # noqa: F401  (fixtures)
from zstl.reporting import cases, plot_files, report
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


def _files(root: Path, eval_dir: Path) -> tuple[plot_files.PlotInputs, plot_files.PlotOutputs]:
    """The plot stage's files: evaluate's ``eval_dir``, the rest under ``root`` as dvc.yaml lays them out."""
    logs, out = root / "logs", root / "plots"
    inputs = plot_files.PlotInputs(
        eval_dir,
        {"trajectory": logs / "train_trajectory.csv", "embedding": logs / "train_embedding.csv"},
        {"split": logs / "split.json", "generate": logs / "generate.json"},
    )
    outputs = plot_files.PlotOutputs(out / "report.md", out / "per_category.csv", out / "dvc_plots_template.html", out / "figures")
    return inputs, outputs


@pytest.fixture(scope="module")
def plotted(evaluated: dict, tmp_path_factory: pytest.TempPathFactory, tiny_dataset: dict[str, Path]) -> Path:
    root = tmp_path_factory.mktemp("plots")
    (root / "logs").mkdir()
    (root / "logs" / "train_trajectory.csv").write_text(TRAJECTORY_CSV)
    (root / "logs" / "train_embedding.csv").write_text(EMBEDDING_CSV)
    inputs, outputs = _files(root, evaluated["eval"])
    plot_stage.run(
        tiny_dataset["params"],
        inputs.eval,
        *inputs.training_logs.values(),
        *inputs.data_logs.values(),
        outputs.report,
        outputs.per_category,
        outputs.template,
        outputs.figures,
    )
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
    assert {f"fig{n}_{case}.png" for n, (case, _) in cases.CASES.items()} <= names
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
    markdown = (plotted / "report.md").read_text()
    links = [line.split("](")[1].rstrip(")") for line in markdown.splitlines() if line.startswith("![")]
    assert links and all((plotted / link).is_file() for link in links)
    assert len(links) == len(list((plotted / "figures").glob("*.png")))
    table = (plotted / "per_category.csv").read_text()
    assert table.startswith("category,policy,n,pose_success_pct,success_pct")
    assert {line.split(",")[1] for line in table.splitlines()[1:]} == {"model", "blind"}
    assert "{plot_divs}" in (plotted / "dvc_plots_template.html").read_text()


def test_a_plot_that_fails_part_way_leaves_the_previous_plots(plotted: Path, evaluated: dict, monkeypatch) -> None:
    before = {p: p.read_bytes() for p in plotted.rglob("*") if p.is_file()}

    def fail(*args, **kwargs):
        raise RuntimeError("the report failed after the figures were drawn")

    monkeypatch.setattr(report, "report_markdown", fail)
    with pytest.raises(RuntimeError, match="after the figures were drawn"):
        plot_files.draw(*_files(plotted.parent, evaluated["eval"]), dpi=40, gallery_per_category=3)
    assert {p: p.read_bytes() for p in plotted.rglob("*") if p.is_file()} == before
