"""Would nearest-template projection find the task? The category of each instruction's nearest
training instruction in the frozen text model's mean-pooled sentence space.

    python benchmarks/nearest_template.py [--train data/split/train] [SET ...]

Projection (Marzoev et al. 2020) replaces an unseen instruction with its nearest training
instruction before the planner reads it; it can only help where that neighbour is of the
same task. Prints, per set (default: ``zs_val`` and ``val``, where choices are made), the share
of instructions whose nearest training instruction (cosine similarity) has the same category,
overall and per category.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from zstl.config import load_params
from zstl.data.reader import load
from zstl.models.text import build_text_encoder, pool
from zstl.schema import keys


def sentence_embeddings(encoder: torch.nn.Module, texts: list[str], batch_size: int = 128) -> torch.Tensor:
    """Unit mean-pooled sentence embeddings (N, H)."""
    parts = []
    for a in range(0, len(texts), batch_size):
        with torch.inference_mode():
            states, mask = encoder.token_states(texts[a : a + batch_size])
            parts.append(torch.nn.functional.normalize(pool(states, mask, "mean"), dim=-1))
    return torch.cat(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=Path, default=Path("data/split/train"))
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("sets", nargs="*", type=Path, default=[Path("data/generated/zs_val"), Path("data/split/val")])
    args = parser.parse_args()
    encoder = build_text_encoder(load_params(args.params).text, pooling="mean").eval()
    train = load(args.train)
    train_categories = np.asarray(train[keys.CATEGORY])
    train_embeddings = sentence_embeddings(encoder, [str(s) for s in train[keys.INSTRUCTION]])
    for path in args.sets:
        data = load(path)
        categories = np.asarray(data[keys.CATEGORY])
        nearest = (sentence_embeddings(encoder, [str(s) for s in data[keys.INSTRUCTION]]) @ train_embeddings.T).argmax(1)
        same = train_categories[nearest.numpy()] == categories
        per = ", ".join(f"{c} {100 * same[categories == c].mean():.1f}" for c in sorted(set(categories)))
        print(f"{path}: nearest training instruction of the same category for {100 * same.mean():.1f}% of {len(same)} ({per})")


if __name__ == "__main__":
    main()
