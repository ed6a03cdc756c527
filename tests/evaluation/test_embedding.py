"""Embedding evaluation: retrieval and the zero-shot prompts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from eval_fixtures import params, zs  # noqa: F401  (fixtures)
from zstl.schema import keys
from zstl.evaluation import embedding
from zstl.schema.modalities import MODALITIES
from zstl.config import Params
from zstl.data.reader import load
from zstl.sim.instructions import CATEGORIES, TEMPLATES, phrasings


def test_retrieval_is_perfect_for_identical_embeddings(zs: dict) -> None:
    rng = np.random.default_rng(0)
    shared = rng.normal(size=(len(CATEGORIES), 8))
    shared /= np.linalg.norm(shared, axis=1, keepdims=True)
    result = embedding.retrieval_metrics({m: shared for m in MODALITIES}, zs)
    for level in ("sample", "category"):
        assert all(r["recall_at_1_pct"] == 100.0 and r["median_rank"] == 1.0 for r in result[level].values())
    assert result["cosine"]["text_depth"]["positive"] == pytest.approx(1.0)


def test_zero_shot_prompts_never_use_held_out_phrasings(tiny_dataset: dict[str, Path], params: Params) -> None:
    train = load(tiny_dataset["split"] / "train", columns=[keys.CATEGORY, keys.TASK_PARAMS])
    texts, labels = embedding.category_prompts(train, seed=0)
    for held_out_set in (keys.ZS_INSTRUCTIONS, keys.ZS_VAL):
        zs = load(tiny_dataset["generated"] / held_out_set, columns=[keys.INSTRUCTION])
        assert set(texts).isdisjoint(set(zs[keys.INSTRUCTION]))
    groups = ("zs_val", "zs_instructions")
    held_out = [TEMPLATES[c][i] for c in CATEGORIES for g in groups for i in phrasings(c, g) if "{" not in TEMPLATES[c][i]]
    assert held_out and not any(h in text for h in held_out for text in texts)
    assert set(labels) <= set(range(len(CATEGORIES)))
