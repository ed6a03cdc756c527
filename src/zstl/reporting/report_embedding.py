"""The report's embedding section: retrieval recall and ranks, cosine similarities, zero-shot classification."""

from __future__ import annotations

from typing import Any, Mapping

from zstl.reporting.report_tables import table


def embedding_section(embedding: Mapping[str, Any]) -> list[str]:
    out = ["## Embedding mode", ""]
    for split, results in embedding.items():
        rows = []
        for direction, sample in results["sample"].items():
            category = results["category"][direction]
            rows.append(
                [
                    direction.replace("_to_", " -> "),
                    sample["recall_at_1_pct"],
                    sample["recall_at_5_pct"],
                    sample["recall_at_10_pct"],
                    sample["median_rank"],
                    category["recall_at_1_pct"],
                    category["median_rank"],
                ]
            )
        out += [
            f"### {split} ({results['n']} samples)",
            "",
            table(
                ["direction", "R@1 %", "R@5 %", "R@10 %", "median rank", "category R@1 %", "category median rank"], rows
            ),
            "",
        ]
        cosine = [[pair.replace("_", "-"), v["positive"], v["negative"]] for pair, v in results["cosine"].items()]
        out += [table(["pair", "mean cosine, positives", "mean cosine, negatives"], cosine), ""]
        zero_shot = results["zero_shot_accuracy_pct"]
        out += [
            "Zero-shot 11-way category classification, nearest averaged text embedding of each category's seen phrasings "
            "(chance 9.1%): " + ", ".join(f"{m} {v:.1f}%" for m, v in zero_shot.items()) + ".",
            "",
        ]
    return out
