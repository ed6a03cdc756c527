"""Embedding evaluation: retrieval and the zero-shot prompts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from eval_fixtures import params, tiny_models, zs  # noqa: F401  (fixtures)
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


def test_embeddings_from_shared_depth_features_are_the_same_bits(
    tiny_dataset: dict[str, Path], tiny_models: dict[str, Path]
) -> None:
    """The embedding phase takes the trajectory model's open-loop feature maps only where its own
    backbone would compute the same bits, and then embeds exactly as from the images."""
    from zstl.evaluation import pipeline, trajectory
    from zstl.models.checkpoint import load_model
    from zstl.schema import names

    model, _ = load_model(tiny_models["embedding"], "embedding")
    planner, _ = load_model(tiny_models["trajectory"], "trajectory")
    data = load(tiny_dataset["split"] / "test")
    features = trajectory.depth_feature_maps(model.depth, data, batch_size=4)
    direct, reused = (embedding.embed(model, data, "history", 4, f) for f in (None, features))
    assert all(np.array_equal(direct[m], reused[m]) for m in MODALITIES)
    scored = {s: {names.MODEL: trajectory.Scored({}, None, None, None, depth_features=features)} for s in pipeline.EMBEDDING_SETS}
    planner.depth.load_state_dict(model.depth.state_dict())
    assert pipeline.shared_depth_features(model, planner, scored).keys() == set(pipeline.EMBEDDING_SETS)
    planner.depth.backbone.conv1.weight.data.mul_(2.0)
    assert pipeline.shared_depth_features(model, planner, scored) == {}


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
