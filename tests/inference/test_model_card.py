"""``zstl.inference.model_card``: Wilson intervals, and the card's sections and figures from a summary."""

from __future__ import annotations

import math

import pytest

from card_fixtures import example_summary
from zstl.inference import model_card
from zstl.schema import names
from zstl.config import Params

DATASETS = {"train": "4c82b0a49eeb81182fb11961764e7533.dir", "test": "0f1e2d3c4b5a69788796a5b4c3d2e1f0.dir"}
PROVENANCE = {"zstl.git_commit": "8aa22ed" + "0" * 33, "zstl.params_sha256": "ab" * 32}
SECTIONS = ("## What it plans", "## Inputs and outputs", "## Protocol", "## Results", "## Known limits", "## Training data")


def test_wilson_intervals_match_their_closed_form_and_known_values() -> None:
    low, high = model_card.wilson_interval(0.0, 10)
    assert low == 0.0 and high == pytest.approx(27.75, abs=0.01)  # the textbook 0 of 10
    low, high = model_card.wilson_interval(100.0, 10)
    assert low == pytest.approx(72.25, abs=0.01) and high == pytest.approx(100.0)
    for rate, n in ((65.45454545454545, 165), (35.5, 220), (3.0, 7)):
        low, high = model_card.wilson_interval(rate, n)
        mirrored = model_card.wilson_interval(100.0 - rate, n)
        assert (low, high) == pytest.approx((100.0 - mirrored[1], 100.0 - mirrored[0]))
        assert low < rate < high
    # large n: the normal approximation's interval
    low, high = model_card.wilson_interval(50.0, 1_000_000)
    assert (high - low) / 2 == pytest.approx(100 * 1.96 * math.sqrt(0.25 / 1_000_000), rel=1e-3)
    for rate, n in ((50.0, 0), (101.0, 10), (-1.0, 10)):
        with pytest.raises(ValueError):
            model_card.wilson_interval(rate, n)


def test_the_card_has_its_sections_and_the_summary_figures_with_intervals() -> None:
    card = model_card.model_card(example_summary(), Params(), DATASETS, PROVENANCE)
    assert card.startswith("# zstl-planner: model card\n")
    assert [line for line in card.splitlines() if line.startswith("## ")] == list(SECTIONS)
    assert "| test, open loop | pose success (%) | 65.5 | 57.9–72.3 | 165 |" in card
    assert "| test, open loop | mean final position error (cm) | 15.2 | — | 165 |" in card  # not a rate: no interval
    assert "| test, the paper's masked protocol | pose success (%) | 72.1 | 64.8–78.4 | 165 |" in card
    assert "| zs_instructions (held-out phrasings) | pose success (%) | 35.5 | 29.4–42.0 | 220 |" in card
    assert "| test, closed loop with the safety filter | collision-free (%) | 100.0 | 97.7–100.0 | 165 |" in card
    assert "| test, embedding mode | zero-shot 11-way category accuracy from text (%) | 91.5 | 86.3–94.9 | 165 |" in card
    assert "`go_around` 0% (n = 13), `take_opening` 18% (n = 11), `follow_corridor` 29% (n = 17)." in card
    assert "reaches 38.2% pose success against 65.5% open loop" in card
    assert "within 10 cm of the expert's" in card and "replans every 10 steps" in card
    for name, digest in DATASETS.items():
        assert f"| {name} | `{digest}` |" in card
    for key, value in PROVENANCE.items():
        assert f"* {key}: `{value}`" in card
    assert f"{Params().world.num_samples} samples" in card and f"`{Params().text.model}`" in card


def test_rows_of_what_was_not_evaluated_are_left_out() -> None:
    summary = example_summary()
    del summary["closed_loop"][names.MODEL_SAFETY]
    card = model_card.model_card(summary, Params(), DATASETS, PROVENANCE)
    assert "closed loop with the safety filter" not in card and "| test, closed loop | pose success (%) | 38.2 |" in card
    bare = model_card.model_card(None, Params(), DATASETS, PROVENANCE)
    assert "No evaluation was given when this version was registered." in bare and "| test, open loop |" not in bare


def test_the_description_is_the_card_or_its_first_sections_with_where_the_card_is() -> None:
    card = model_card.model_card(example_summary(), Params(), DATASETS, PROVENANCE)
    uri = "file:///store/models/m-1/artifacts/model_card.md"
    whole = model_card.description(card, uri)
    assert whole.startswith(card) and whole.rstrip().endswith(f"`{uri}`.") and len(whole) <= model_card.MAX_DESCRIPTION
    cut = model_card.description(card, uri, limit=1500)
    head = cut[: cut.index("\n\nThe whole card:")]
    assert len(cut) <= 1500 and card.startswith(head) and card[len(head) :].startswith("\n\n## ")
