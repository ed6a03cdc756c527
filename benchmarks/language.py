"""The text pathway's changes: one real ``dvc exp run`` per row, then the table of their metrics.

    python benchmarks/language.py run [ROW ...]    # queue the rows and run them one at a time
    python benchmarks/language.py table            # print the Markdown table of what ran
    python benchmarks/language.py grammar-table    # the rows on the 16-epoch config, against its run
    python benchmarks/language.py pathway-table    # the sentence pathway and token and more text noise, against the committed seeds

Each row is the committed ``params.yaml`` with the text pathway's params of ``ROWS`` set,
queued as ``dvc exp run --queue -n <row> -S ...`` and run by ``dvc queue start`` in a
temporary copy of the repository. ``lang-base`` has none of the changes.

Changes are chosen on ``zs_val`` (held-out phrasings made for it) and ``val``: the table shows
each row's zs_val pose success and its difference from ``lang-base`` on the same samples (paired
bootstrap interval and exact McNemar p), and from ``lang-numerals``, the row the later ones build on.
``zs_instructions``, ``zs_values`` and ``test`` are reported beside them and never used to choose.
"""

from __future__ import annotations

import sys
from typing import Any

from ablation import _outcomes, _succeeded, _summary, paired_cells, rows_main
from learning_curve import _minutes, _rate

from zstl.sim.tasks import VALUE_CATEGORIES

BASE = "lang-base"
KEPT = "lang-numerals"  # the row the later rows build on
ROWS: dict[str, dict[str, str]] = {
    BASE: {"trajectory.numeral_tokens": "0", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.0"},
    "lang-numerals": {"trajectory.numeral_tokens": "2", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.0"},
    "lang-sentence": {"trajectory.numeral_tokens": "0", "trajectory.sentence_token": "true", "trajectory.text_noise": "0.0"},
    "lang-noise": {"trajectory.numeral_tokens": "0", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.2"},
    "lang-all": {"trajectory.numeral_tokens": "2", "trajectory.sentence_token": "true", "trajectory.text_noise": "0.2"},
    "lang-numerals-noise": {"trajectory.numeral_tokens": "2", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.3"},
    # the stop head also reads the plan's progress and the instruction's quantities (models/stop.py)
    "lang-numerals-stop": {
        "trajectory.numeral_tokens": "2", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.0",
        "trajectory.stop_progress": "true",
    },
    # on the committed params (text noise, 16 epochs, mid-task views): the stop head reads one length per plan
    "lang-length": {
        "trajectory.numeral_tokens": "2", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.3",
        "trajectory.stop_progress": "false", "trajectory.stop_length": "true",
    },
    # on the committed params: the stop head's loss weighted three times
    "lang-stop-weight": {
        "trajectory.numeral_tokens": "2", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.3",
        "trajectory.stop_progress": "false", "w_stop": "3.0",
    },
    # on the committed params: each step reads the task's length and subtracts its own index
    "lang-count": {
        "trajectory.numeral_tokens": "2", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.3",
        "trajectory.stop_progress": "false", "trajectory.stop_count": "true",
    },
    # lang-count retrained with another initialisation and batch order, on the same data
    "lang-count-seed1": {
        "trajectory.numeral_tokens": "2", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.3",
        "trajectory.stop_progress": "false", "trajectory.stop_count": "true", "trajectory.seed": "1",
    },
    # on the committed params: every distance as common as every other (the whole pipeline reruns)
    "lang-uniform-values": {
        "trajectory.numeral_tokens": "2", "trajectory.sentence_token": "false", "trajectory.text_noise": "0.3",
        "trajectory.stop_progress": "false", "world.uniform_values": "true",
    },
    # on the committed params: each text token state but [CLS] dropped with probability 0.2 in training
    "lang-token-dropout": {"trajectory.token_dropout": "0.2", "trajectory.epochs": "16"},
    "lang-token-dropout-seed1": {"trajectory.token_dropout": "0.2", "trajectory.seed": "1", "trajectory.epochs": "16"},
    # on the committed params (20 epochs): the instruction tokens made from the mean-pooled token states alone
    "lang-sentence-pathway": {"trajectory.text_pathway": "sentence"},
    "lang-sentence-pathway-seed1": {"trajectory.text_pathway": "sentence", "trajectory.seed": "1"},
    # on the committed params (20 epochs): the mean-pooled token states as one more token beside the adapter's
    "lang-sentence-token": {"trajectory.sentence_token": "true"},
    "lang-sentence-token-seed1": {"trajectory.sentence_token": "true", "trajectory.seed": "1"},
    # on the committed params (20 epochs): twice the text noise
    "lang-noise-0.6": {"trajectory.text_noise": "0.6"},
    "lang-noise-0.6-seed1": {"trajectory.text_noise": "0.6", "trajectory.seed": "1"},
}  # fmt: skip
for row in ROWS.values():  # the rows before the progress stop head had none
    row.setdefault("trajectory.stop_progress", "false")
SELECTION = "zs_val"


def _overall(summary: dict[str, Any], split: str) -> dict[str, Any]:
    return summary["trajectory"]["model"][split]["overall"]


def _worst_value_category(summary: dict[str, Any]) -> str:
    """The lowest test pose success among the categories that carry a value, and its name."""
    per = summary["trajectory"]["model"]["test"]["per_category"]
    name = min(VALUE_CATEGORIES, key=lambda c: per[c]["pose_success_pct"])
    return f"{per[name]['pose_success_pct']:.1f} ({name})"


def _coverage(summary: dict[str, Any], split: str) -> str:
    value = _overall(summary, split).get("within_1sigma_pct")
    return "-" if value is None else f"{value:.1f}"


HEADER = (
    "row", "changes", f"{SELECTION} pose %", f"{SELECTION} vs {BASE}, pts [95%]", "McNemar p",
    f"{SELECTION} vs {KEPT}, pts [95%]", "McNemar p", "val pose %",
    "zs_instructions pose %", "zs_values pose %", "test pose %", "worst value category, test %",
    "zs_instructions within 1 sigma %", "test within 1 sigma %", "train-trajectory min",
)  # fmt: skip


def table() -> str:
    done = _succeeded()
    reference = _outcomes(BASE, SELECTION) if BASE in done else None
    kept = _outcomes(KEPT, SELECTION) if KEPT in done else None
    lines = []
    for name, overrides in ROWS.items():
        summary = _summary(name) if name in done else None
        if not summary:
            continue
        changes = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in overrides.items())
        cells = [
            name,
            changes,
            _rate(_overall(summary, SELECTION)),
            *paired_cells(_outcomes(name, SELECTION), reference),
            *paired_cells(_outcomes(name, SELECTION), kept),
            _rate(_overall(summary, "val")),
            _rate(_overall(summary, "zs_instructions")),
            _rate(_overall(summary, "zs_values")),
            _rate(_overall(summary, "test")),
            _worst_value_category(summary),
            _coverage(summary, "zs_instructions"),
            _coverage(summary, "test"),
            "-" if (m := _minutes(name, "train-trajectory", "trajectory/seconds")) is None else f"{m:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER), *lines])


# The larger training grammar (more verbs, directions, orders, stop and turn-around phrasings) was
# the code of commit ce66eab, not a param, and is not kept; its rows ran from that commit with no
# override (`git checkout ce66eab && dvc exp run --queue -n lang-grammar [-S trajectory.seed=1]`).
# Its rows, lang-token-dropout and the committed config's two trainings share the same scenes,
# tasks and expert paths and the same zs_val, zs_instructions and zs_values instructions (the
# grammar changes only the main set's phrasings), so every set is paired by sample id.
GRAMMAR_REFERENCE = "modes-2-spread-stop3"
GRAMMAR_ROWS = (GRAMMAR_REFERENCE, "modes-2-spread-stop3-seed1", "lang-grammar", "lang-grammar-seed1", "lang-token-dropout",
    "lang-token-dropout-seed1",
)
WORD_CATEGORIES = ("forward", "backward", "turn_around", "forward_then_turn")
# The sentence pathway's, the sentence token's and the doubled text noise's trainings, each against the committed config's training of its own seed
# (the same data, initialisation and batch order but for the text pathway).
PATHWAY_PAIRS = {
    "modes-2-spread-stop3-epochs20": None, "modes-2-spread-stop3-epochs20-seed1": None,
    "lang-sentence-pathway": "modes-2-spread-stop3-epochs20",
    "lang-sentence-pathway-seed1": "modes-2-spread-stop3-epochs20-seed1",
    "lang-sentence-token": "modes-2-spread-stop3-epochs20",
    "lang-sentence-token-seed1": "modes-2-spread-stop3-epochs20-seed1",
    "lang-noise-0.6": "modes-2-spread-stop3-epochs20",
    "lang-noise-0.6-seed1": "modes-2-spread-stop3-epochs20-seed1",
}  # fmt: skip


def _paired_header(reference: str) -> tuple[str, ...]:
    return (
        "row", f"{SELECTION} pose %", f"{SELECTION} vs {reference}, pts [95%]", "McNemar p",
        "val pose %", f"val vs {reference}, pts [95%]", "McNemar p", "val collision-free %",
        "zs_instructions pose %", f"zs_instructions vs {reference}, pts [95%]",
        *(f"zs_instructions {c} %" for c in WORD_CATEGORIES), "zs_values pose %", "test pose %",
        "train-trajectory min",
    )  # fmt: skip


def _category_rate(summary: dict[str, Any], split: str, category: str) -> str:
    value = summary["trajectory"]["model"][split]["per_category"][category]["pose_success_pct"]
    return f"{value:.1f}"


def paired_table(pairs: dict[str, str | None], reference: str) -> str:
    """Each row of ``pairs`` (row -> the run it is paired with on the same samples, None for none;
    ``workspace``: the outputs in ``eval/``) that ran, with its differences from that run;
    ``reference`` names the runs in the header."""
    done = _succeeded() | {"workspace"}
    splits = (SELECTION, "val", "zs_instructions")
    lines = []
    for name, against in pairs.items():
        summary = _summary(name) if name in done else None
        if not summary:
            continue
        base = {split: _outcomes(against, split) if against in done else None for split in splits}
        paired = {split: paired_cells(_outcomes(name, split), base[split]) for split in splits}
        minutes = _minutes(name, "train-trajectory", "trajectory/seconds")
        cells = [
            name,
            _rate(_overall(summary, SELECTION)),
            *paired[SELECTION],
            _rate(_overall(summary, "val")),
            *paired["val"],
            _rate(_overall(summary, "val"), "collision_free_pct"),
            _rate(_overall(summary, "zs_instructions")),
            paired["zs_instructions"][0],
            *(_category_rate(summary, "zs_instructions", c) for c in WORD_CATEGORIES),
            _rate(_overall(summary, "zs_values")),
            _rate(_overall(summary, "test")),
            "-" if minutes is None else f"{minutes:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    header = _paired_header(reference)
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *lines])


def grammar_table() -> str:
    return paired_table({name: GRAMMAR_REFERENCE for name in GRAMMAR_ROWS}, GRAMMAR_REFERENCE)


def pathway_table() -> str:
    return paired_table(PATHWAY_PAIRS, "the committed config, same seed")


def main(argv: list[str]) -> None:
    if argv[:1] == ["grammar-table"]:
        print(grammar_table())
        return
    if argv[:1] == ["pathway-table"]:
        print(pathway_table())
        return
    rows_main(argv, "language.py", ROWS, table)


if __name__ == "__main__":
    main(sys.argv[1:])
