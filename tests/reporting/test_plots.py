"""Figures: robust log reading, loss curves, the FPE histogram."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from zstl.reporting import plots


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
