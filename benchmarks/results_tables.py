"""The README's Results tables, printed from evaluate's ``eval/summary.json``.

    python benchmarks/results_tables.py [SUMMARY]      # default: eval/summary.json

Prints the headline table (test, the selection and zero-shot sets, closed loop, blind and
expert rows), the per-category pose success table and the figures the Results bullets
quote, each rate with its 95% interval as evaluate computed it. Nothing is recomputed:
every figure is read from the summary, so the README says what ``dvc repro`` wrote.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from zstl.evaluation.stats import mcnemar_exact, paired_bootstrap
from zstl.sim.instructions import CATEGORIES

ZERO_SHOT = (
    ("zs_instructions", "held-out phrasings"),
    ("zs_values", "held-out values"),
    ("zs_val", "held-out phrasings for choosing"),
    ("zs_layouts", "held-out `cross` family"),
)
HEADER = (
    "| | pose success (%) | success, FPE < 10 cm (%) | mean FPE (cm) | mean heading error (deg) "
    "| collision-free (%) | stop on time (%) |\n|---|---|---|---|---|---|---|"
)
CATEGORY_COLUMNS = (
    ("model", "model", "test"), ("model, masked", "model_masked", "test"), ("blind", "blind", "test"),
    *((f"model, `{name}`", "model", name) for name in ("zs_values", "zs_instructions", "zs_val", "zs_layouts")),
)  # fmt: skip


def rate(metrics: dict[str, Any], key: str) -> str:
    """``65.8 [61.9, 69.5]``, or ``-`` where the summary has no such rate."""
    if key not in metrics:
        return "-"
    low, high = metrics[f"{key}_ci95"]
    return f"{metrics[key]:.1f} [{low:.1f}, {high:.1f}]"


def headline_row(label: str, metrics: dict[str, Any]) -> str:
    cells = (
        rate(metrics, "pose_success_pct"), rate(metrics, "success_pct"),
        f"{metrics['fpe_cm']:.1f} (median {metrics['fpe_cm_median']:.1f})", f"{metrics['heading_error_deg']:.1f}",
        rate(metrics, "collision_free_pct"), rate(metrics, "stop_on_time_pct"),
    )  # fmt: skip
    return f"| {label} | " + " | ".join(cells) + " |"


def headline(summary: dict[str, Any]) -> list[str]:
    runs, closed = summary["trajectory"], summary["closed_loop"]
    n_closed = closed["model"]["overall"]["n"]
    rows = [
        ("**zstl model**", runs["model"]["test"]),
        ("zstl model, the paper's masked protocol", runs["model_masked"]["test"]),
        ("zstl model + LiDAR safety filter", runs["model_safety"]["test"]),
        (f"zstl model, closed loop ({n_closed} test samples)", closed["model"]),
        *((f"zstl model, `{name}` ({what}, {runs['model'][name]['overall']['n']})", runs["model"][name])
          for name, what in ZERO_SHOT),
        (f"zstl model, `val` (where configurations are chosen, {runs['model']['val']['overall']['n']})",
         runs["model"]["val"]),
        ("blind baseline", runs["blind"]["test"]),
        ("blind baseline, `zs_values`", runs["blind"]["zs_values"]),
        ("expert (evaluator check)", runs["expert"]["test"]),
        ("expert, `zs_values`", runs["expert"]["zs_values"]),
    ]  # fmt: skip
    return [HEADER, *(headline_row(label, run["overall"]) for label, run in rows)]


def per_category(summary: dict[str, Any]) -> list[str]:
    runs = summary["trajectory"]
    test = runs["model"]["test"]["per_category"]
    names = [label for label, _, _ in CATEGORY_COLUMNS]
    lines = [
        "| category | n | " + " | ".join(names) + " | intent (model) |",
        "|---|---|" + "---|" * (len(names) + 1),
    ]
    for category in sorted(CATEGORIES):
        cells = [rate(runs[run][split]["per_category"].get(category, {}), "pose_success_pct")
                 for _, run, split in CATEGORY_COLUMNS]  # fmt: skip
        cells.append(rate(test[category], "intent_success_pct"))
        lines.append(f"| {category} | {test[category]['n']} | " + " | ".join(cells) + " |")
    return lines


def bullets(summary: dict[str, Any]) -> list[str]:
    """The figures the Results bullets quote."""
    runs, closed = summary["trajectory"], summary["closed_loop"]
    test = runs["model"]["test"]
    perception = {name: closed[name]["perception"] for name in ("model", "model_open_loop", "model_safety")}
    order = sorted(CATEGORIES, key=lambda c: -test["per_category"][c]["pose_success_pct"])
    return [
        "word-determined pose success: " + rate(test["word"], "pose_success_pct"),
        "per category: " + ", ".join(f"{c} {test['per_category'][c]['pose_success_pct']:.1f}" for c in order),
        "perception pose success: " + rate(test["perception"], "pose_success_pct")
        + "; intent " + rate(test["perception"], "intent_success_pct")
        + "; blind intent " + rate(runs["blind"]["test"]["perception"], "intent_success_pct")
        + "; with the filter " + rate(runs["model_safety"]["test"]["perception"], "intent_success_pct"),
        "intent per category: " + ", ".join(
            f"{c} {test['per_category'][c]['intent_success_pct']:.1f} (pose {test['per_category'][c]['pose_success_pct']:.1f})"
            for c in CATEGORIES if "intent_success_pct" in test["per_category"][c]),
        f"closed loop, {perception['model']['n']} perception samples: pose "
        f"{perception['model']['pose_success_pct']:.1f} (open loop {perception['model_open_loop']['pose_success_pct']:.1f}), "
        f"intent {perception['model']['intent_success_pct']:.1f} (with the filter "
        f"{perception['model_safety']['intent_success_pct']:.1f}; open loop "
        f"{perception['model_open_loop']['intent_success_pct']:.1f}), mean FPE {perception['model']['fpe_cm']:.1f} cm",
        f"calibration: {test['overall']['within_1sigma_pct']:.1f} within 1 sigma, "
        f"{test['overall']['within_2sigma_pct']:.1f} within 2; zs_instructions "
        f"{runs['model']['zs_instructions']['overall']['within_1sigma_pct']:.1f} within 1",
        "embedding zero-shot category from text, test: "
        f"{summary['embedding']['test']['zero_shot_accuracy_pct']['text']:.1f}",
    ]  # fmt: skip


def against_blind(eval_dir: Path) -> list[str]:
    """The model against the blind row on the same samples (``<set>.npz`` beside the summary):
    the paired difference in points with its bootstrap interval and the exact McNemar p."""
    lines = []
    for split in ("test", "val", "zs_values"):
        if not (eval_dir / f"{split}.npz").exists():
            continue
        z = np.load(eval_dir / f"{split}.npz", allow_pickle=False)
        for metric in ("pose_success", "collision_free"):
            d = paired_bootstrap(z[metric], z[f"blind_{metric}"])
            p = mcnemar_exact(z[metric], z[f"blind_{metric}"])
            lines.append(f"{split} {metric} against blind: {d.difference_pts:+.1f} [{d.low_pts:+.1f}, {d.high_pts:+.1f}], McNemar p = {p:.3g}")
    return lines


def main(argv: list[str]) -> None:
    path = Path(argv[0] if argv else "eval/summary.json")
    summary = json.loads(path.read_text())
    notes = [*bullets(summary), *against_blind(path.parent)]
    print("\n".join([*headline(summary), "", *per_category(summary), "", *(f"* {b}" for b in notes)]))


if __name__ == "__main__":
    main(sys.argv[1:])
