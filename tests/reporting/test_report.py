"""The Markdown report: the paper's numbers, every row and set, a link per figure, and why a section is absent."""

from __future__ import annotations

import json
from typing import Any

import pytest

from eval_fixtures import evaluated, tiny_models  # noqa: F401  (fixtures)
from zstl.reporting import report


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


def test_report_says_why_closed_loop_did_not_run(summary: dict[str, Any]) -> None:
    summary = {**summary, "closed_loop": {}, "meta": {**summary["meta"], "closed_loop_note": "evaluate.closed_loop_samples is 0"}}
    assert "Not run: evaluate.closed_loop_samples is 0." in report.report_markdown(summary, {})
