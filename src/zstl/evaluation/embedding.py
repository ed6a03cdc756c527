"""Evaluation of the embedding model: retrieval, cosine similarity and zero-shot classification."""

from __future__ import annotations

import json
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from zstl.schema import keys

from zstl.evaluation import metrics
from zstl.schema.modalities import MODALITIES
from zstl.inference.policy import num_samples, to_tensor
from zstl.sim.instructions import CATEGORIES, phrasings, render

PAIRS = (("text", "depth"), ("text", "lidar"), ("text", "action"), ("depth", "lidar"))


def embed(
    model: torch.nn.Module, data: Mapping[str, Any], lidar_context: str, batch_size: int,
    depth_features: Tensor | None = None,
) -> dict[str, np.ndarray]:
    """Unit embeddings (N, D) of the four modalities from the embedding model; ``depth_features``
    (N, 512, 7, 7), where given, are its depth backbone's feature maps of the set, already computed."""
    model.eval()
    n, parts = num_samples(data), []
    for a in range(0, n, batch_size):
        rows = np.arange(a, min(a + batch_size, n))
        batch = {
            "instruction": [str(s) for s in data[keys.INSTRUCTION][rows]],
            "lidar": to_tensor(data[keys.LIDAR_COLUMN[lidar_context]][rows], torch.float32),
            "actions": to_tensor(data[keys.ACTIONS][rows], torch.float32),
            "mask": to_tensor(data[keys.MASK][rows], torch.float32),
        }
        if depth_features is None:
            batch["depth"] = to_tensor(data[keys.DEPTH][rows], torch.float32).unsqueeze(1)  # (B, 1, H, W)
        else:
            batch["depth_features"] = depth_features[a : a + len(rows)]
        with torch.inference_mode():
            parts.append({m: e.double().numpy() for m, e in model(batch).items()})
    return {m: np.concatenate([p[m] for p in parts]) for m in MODALITIES}


def _sample_groups(data: Mapping[str, Any], pair: tuple[str, str]) -> np.ndarray:
    """Sample-level positives: the sample itself, and for pairs with text every sample of the
    same instruction, since identical instructions have identical text embeddings."""
    if "text" in pair:
        return np.unique(np.asarray(data[keys.INSTRUCTION]), return_inverse=True)[1]
    return np.arange(num_samples(data))


def retrieval_metrics(emb: Mapping[str, np.ndarray], data: Mapping[str, Any]) -> dict[str, Any]:
    """Recall@1/5/10 and median rank for each pair in both directions, at sample and category level,
    and the mean cosine similarity of positive and negative (sample-level) pairs."""
    out: dict[str, Any] = {"sample": {}, "category": {}, "cosine": {}}
    categories = np.asarray(data[keys.CATEGORY_ID])
    for a, b in PAIRS:
        similarity = emb[a] @ emb[b].T  # (N, N)
        samples = _sample_groups(data, (a, b))
        for level, groups in (("sample", samples), ("category", categories)):
            positive = groups[:, None] == groups[None, :]
            out[level][f"{a}_to_{b}"] = metrics.retrieval_summary(metrics.retrieval_ranks(similarity, positive))
            out[level][f"{b}_to_{a}"] = metrics.retrieval_summary(metrics.retrieval_ranks(similarity.T, positive.T))
        out["cosine"][f"{a}_{b}"] = metrics.cosine_by_pair_type(emb[a], emb[b], samples[:, None] == samples[None, :])
    return out


PROMPT_TASKS = 3  # task parameter sets each training phrasing is rendered with


def category_prompts(train: Mapping[str, Any], seed: int) -> tuple[list[str], np.ndarray]:
    """Every training phrasing of every category, rendered with ``PROMPT_TASKS`` task parameter
    sets of the training data (drawn with ``seed``).

    These texts, embedded and averaged per category, are the zero-shot classifier; the
    held-out phrasings (``zs_val``, ``zs_instructions``) are never among them.
    """
    rng = np.random.default_rng(seed)
    texts, labels = [], []
    for label, category in enumerate(CATEGORIES):
        tasks = sorted({p for c, p in zip(train[keys.CATEGORY], train[keys.TASK_PARAMS]) if c == category})
        for template in phrasings(category, "train"):
            for k in rng.permutation(len(tasks))[:PROMPT_TASKS]:
                texts.append(render(category, json.loads(tasks[k]), template, rng))
                labels.append(label)
    return texts, np.asarray(labels, dtype=int)


def embed_texts(model: torch.nn.Module, texts: Sequence[str], batch_size: int) -> np.ndarray:
    """Unit text embeddings (M, D) of free-standing texts, through the model's text tower."""
    model.eval()
    parts = []
    for a in range(0, len(texts), batch_size):
        with torch.inference_mode():
            features = model.proj["text"](model.text(list(texts[a : a + batch_size])))
        parts.append(torch.nn.functional.normalize(features, dim=-1).double().numpy())
    return np.concatenate(parts) if parts else np.zeros((0, 1))


def zero_shot_accuracy(emb: Mapping[str, np.ndarray], labels: np.ndarray, prototypes: np.ndarray) -> dict[str, float]:
    """Per modality, the percentage of samples whose nearest category prototype is their category."""
    return {
        m: float(100.0 * np.mean(metrics.nearest_prototype(emb[m], prototypes) == labels)) for m in MODALITIES
    }


def similarity_matrices(emb: Mapping[str, np.ndarray], labels: np.ndarray) -> dict[str, list[list[float | None]]]:
    """Per pair, the (11, 11) mean cosine similarity between categories, for the figure.

    Rows and columns of categories absent from the set are null.
    """
    absent = ~np.isin(np.arange(len(CATEGORIES)), labels)
    out = {}
    for a, b in PAIRS:
        matrix = metrics.class_similarity(emb[a], emb[b], labels, len(CATEGORIES)).astype(object)
        matrix[absent, :] = None
        matrix[:, absent] = None
        out[f"{a}_{b}"] = matrix.tolist()
    return out


def evaluate_embedding(
    model: torch.nn.Module,
    lidar_context: str,
    sets: Mapping[str, Mapping[str, Any]],
    train: Mapping[str, Any],
    seed: int,
    batch_size: int,
    depth_features: Mapping[str, Tensor] | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Retrieval, cosine and zero-shot classification per set, and the category similarity matrices.
    ``depth_features``: set -> the embedding model's depth feature maps of it (``embed``), where already computed."""
    texts, labels = category_prompts(train, seed)
    prototypes = metrics.class_prototypes(embed_texts(model, texts, batch_size), labels, len(CATEGORIES))
    results, similarity = {}, {}
    for split, data in sets.items():
        emb = embed(model, data, lidar_context, batch_size, (depth_features or {}).get(split))
        categories = np.asarray(data[keys.CATEGORY_ID])
        results[split] = {"n": num_samples(data), **retrieval_metrics(emb, data)}
        results[split]["zero_shot_accuracy_pct"] = zero_shot_accuracy(emb, categories, prototypes)
        similarity[split] = similarity_matrices(emb, categories)
    return results, similarity
