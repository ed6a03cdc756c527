"""The per-category CSV: long format over the rows present."""

from __future__ import annotations

from zstl.reporting import tables


def test_per_category_table_is_long_format_over_the_rows_present() -> None:
    metrics = dict(n=4, pose_success_pct=50.0, success_pct=25.0, collision_free_pct=100.0)
    metrics |= dict(fpe_cm=3.0, heading_error_deg=2.0, mpe_cm=1.0, nll=-1.0)
    per_category = {"forward": metrics, "stop": {**metrics, "pose_success_pct": 75.0}}
    trajectory = {"model": {"test": {"per_category": per_category}}, "blind": {"val": {"per_category": per_category}}}
    table = tables.per_category_table(trajectory)  # blind has no test set: left out
    assert table[["category", "policy", "pose_success_pct"]].values.tolist() == [
        ["forward", "model", 50.0],
        ["stop", "model", 75.0],
    ]
    both = tables.per_category_table({**trajectory, "blind": {"test": {"per_category": per_category}}})
    assert both["policy"].tolist() == ["model", "model", "blind", "blind"]


def test_per_category_table_gives_each_interval_its_two_ends() -> None:
    metrics = dict(n=4, pose_success_pct=50.0, success_pct=25.0, collision_free_pct=100.0, fpe_cm=3.0)
    metrics |= dict(heading_error_deg=2.0, mpe_cm=1.0, nll=-1.0, pose_success_pct_ci95=[15.0, 85.0])
    table = tables.per_category_table({"model": {"test": {"per_category": {"forward": metrics}}}})
    assert table[["pose_success_pct_ci95_low", "pose_success_pct_ci95_high"]].values.tolist() == [[15.0, 85.0]]
    assert "success_pct_ci95_low" not in table.columns
