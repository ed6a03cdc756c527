"""The Markdown report: the paper's numbers, every row and set, a link per figure, and why a section is absent."""

from __future__ import annotations

import json
from typing import Any

import pytest

from eval_fixtures import evaluated, tiny_models  # noqa: F401  (fixtures)
from zstl.reporting import report, report_tables


@pytest.fixture(scope="module")
def summary(evaluated: dict) -> dict[str, Any]:
    return json.loads((evaluated["eval"] / "summary.json").read_text())


def test_report_compares_with_the_paper_and_links_every_figure(summary: dict[str, Any]) -> None:
    figures = {"Fig. 6: final position errors": "figures/fig6.png", "Per-category metrics": "figures/bars.png"}
    markdown = report.report_markdown(summary, figures)
    for number in ("9.97", "65.90", "59.20"):
        assert number in markdown
    for row in (
        "expert (evaluator check)",
        "blind baseline",
        "Closed loop",
        "zs_instructions",
        "zs_layouts",
        "within 1 sigma",
    ):
        assert row in markdown
    assert "latency" not in markdown.lower() and " ms" not in markdown  # timing: never in a hashed output
    links = [line for line in markdown.splitlines() if line.startswith("![")]
    assert links == [f"![{caption}]({path})" for caption, path in figures.items()]


def test_report_names_the_closed_loops_horizon_rule(summary: dict[str, Any]) -> None:
    """The summary's ``replan_horizon`` titles the closed-loop section and says where a replanned task ends;
    a summary written before the setting existed ran the receding rule."""
    for rule, says in (("shrinking", "where the first plan stops"), ("receding", "where the plan made last stops")):
        markdown = report.report_markdown({**summary, "meta": {**summary["meta"], "replan_horizon": rule}}, {})
        assert f"## Closed loop ({rule} horizon)" in markdown and says in markdown
    older = {k: v for k, v in summary["meta"].items() if k != "replan_horizon"}
    assert "## Closed loop (receding horizon)" in report.report_markdown({**summary, "meta": older}, {})


def test_report_says_why_closed_loop_did_not_run(summary: dict[str, Any]) -> None:
    summary = {**summary, "closed_loop": {}, "meta": {**summary["meta"], "closed_loop_note": "evaluate.closed_loop_samples is 0"}}
    assert "Not run: evaluate.closed_loop_samples is 0." in report.report_markdown(summary, {})


def _shown(results: dict[str, Any], key: str) -> str:
    low, high = results[f"{key}_ci95"]
    return f"| {results[key]:.1f} [{low:.1f}, {high:.1f}] |"


def test_report_shows_each_rate_with_its_interval(summary: dict[str, Any]) -> None:
    markdown = report.report_markdown(summary, {})
    test = summary["trajectory"]["model"]["test"]
    for key in ("pose_success_pct", "success_pct", "collision_free_pct", "stop_on_time_pct", "stopped_pct", "within_1sigma_pct"):
        assert _shown(test["overall"], key) in markdown
    for results in test["per_category"].values():  # the per-category tables too
        assert _shown(results, "pose_success_pct") in markdown
    assert "Wilson score interval" in markdown


def test_a_rate_without_an_interval_is_a_plain_number() -> None:
    rate = report_tables.metric({"success_pct": 65.45, "success_pct_ci95": [61.64, 69.24]}, "success_pct")
    assert report_tables.cell(rate) == "65.5 [61.6, 69.2]"
    assert report_tables.metric({"success_pct": 65.45}, "success_pct") == 65.45
    assert report_tables.cell(report_tables.metric({}, "success_pct")) == "-"
