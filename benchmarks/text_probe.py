"""How much of the task the frozen text backbone carries: a linear probe on its pooled features.

    python benchmarks/text_probe.py [--model all-MiniLM-L6-v2]

Fits a logistic regression from the frozen backbone's pooled instruction features
([CLS] and mean pooling) of the training split to the category, and to the task
(category and parameters), and prints its accuracy on train, val, ``zs_val`` and
``zs_instructions`` (held-out phrasings), the category's also per category on the last two. Reads ``data/split`` and ``data/generated``
of ``dvc repro``. A probe that generalises where the planner does not says the
meaning is in the backbone and the planner's text pathway does not use it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from sklearn.linear_model import LogisticRegression

from zstl.schema import keys
from zstl.config import TextConfig
from zstl.data.reader import load
from zstl.models.text import build_text_encoder

SETS = {
    "train": "data/split/train", "val": "data/split/val",
    "zs_val": "data/generated/zs_val", "zs_instructions": "data/generated/zs_instructions",
}  # fmt: skip
HELD_OUT = ("zs_val", "zs_instructions")  # held-out phrasings: the category probe's accuracy per category


def features(texts: list[str], pooling: str, model: str) -> np.ndarray:
    """(N, H) frozen pooled features."""
    encoder = build_text_encoder(TextConfig(model=model), pooling=pooling).eval()
    with torch.no_grad():
        return torch.cat([encoder.features(texts[i : i + 64]) for i in range(0, len(texts), 64)]).numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="all-MiniLM-L6-v2")
    args = parser.parse_args()
    data = {s: load(Path(p), columns=[keys.INSTRUCTION, keys.CATEGORY, keys.TASK_PARAMS]) for s, p in SETS.items()}
    for pooling in ("cls", "mean"):
        x = {s: features([str(t) for t in d[keys.INSTRUCTION]], pooling, args.model) for s, d in data.items()}
        for target in ("category", "task"):
            y = {
                s: np.array([c if target == "category" else f"{c}|{p}" for c, p in zip(d[keys.CATEGORY], d[keys.TASK_PARAMS])])
                for s, d in data.items()
            }
            probe = LogisticRegression(max_iter=2000, C=10.0).fit(x["train"], y["train"])
            predicted = {s: probe.predict(x[s]) for s in SETS}
            accuracy = {s: f"{100 * np.mean(predicted[s] == y[s]):.1f}%" for s in SETS}
            print(f"{pooling:4s} pooling, {target:8s}: " + ", ".join(f"{s} {a}" for s, a in accuracy.items()))
            if target == "category":
                for s in HELD_OUT:
                    per = {c: 100 * np.mean(predicted[s][y[s] == c] == c) for c in sorted(set(y[s]))}
                    print(f"    {s}: " + ", ".join(f"{c} {a:.0f}%" for c, a in per.items()))


if __name__ == "__main__":
    main()
