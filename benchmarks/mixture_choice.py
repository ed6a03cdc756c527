"""Which candidate a mixture planner executes, per category, on the workspace's val samples.

    python benchmarks/mixture_choice.py NAME [--split val]

``NAME`` is an experiment whose planner has a mixture head (``trajectory.modes`` > 1), as it
registered itself (``models:/zstl-planner@<alias>``, loaded as ``closed_loop_val.py`` does).
Prints, per category, how many samples execute each candidate (the highest score at the
start pose): whether the candidates split the work by category, or by something the robot
senses (``go_around``'s side).
"""

from __future__ import annotations

import argparse
import collections
import os
import tempfile
from pathlib import Path

import numpy as np
import torch

from ablation import REPO
from closed_loop_val import _model
from zstl.data.reader import load
from zstl.inference.policy import model_batch, stored_observation
from zstl.schema import keys


def chosen_candidates(model: torch.nn.Module, data: dict, lidar_context: str, batch_size: int = 64) -> np.ndarray:
    """(N,) the candidate each sample's plan executes."""
    n, chosen = len(data[keys.SAMPLE_ID]), []
    for start in range(0, n, batch_size):
        rows = np.arange(start, min(start + batch_size, n))
        batch = model_batch(stored_observation(data, rows, lidar_context))
        batch |= {"actions": torch.zeros(len(rows), keys.HORIZON, 3), "mask": torch.ones(len(rows), keys.HORIZON)}  # for the contrastive embeddings only
        with torch.inference_mode():
            out = model(batch)
        if "mixture" not in out:
            raise SystemExit("error: this planner has no mixture head (trajectory.modes: 1)")
        chosen.append(out["mixture"].logits.argmax(dim=1))
    return torch.cat(chosen).numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name")
    parser.add_argument("--split", default="val", choices=["val", "test"])
    args = parser.parse_args()
    torch.set_num_threads(int(os.environ.get("ZSTL_THREADS", "2")))
    data = load(REPO / "data" / "split" / args.split)
    with tempfile.TemporaryDirectory() as tmp:
        model = _model(args.name, Path(tmp)).eval()
        chosen = chosen_candidates(model, data, "history")
    categories = np.asarray(data[keys.CATEGORY])
    modes = int(chosen.max()) + 1
    print(f"| category | n | {' | '.join(f'candidate {k}' for k in range(modes))} |\n|" + "---|" * (modes + 2))
    for c in sorted(set(categories.tolist())):
        counts = collections.Counter(chosen[categories == c].tolist())
        print(f"| {c} | {int((categories == c).sum())} | " + " | ".join(str(counts.get(k, 0)) for k in range(modes)) + " |")


if __name__ == "__main__":
    main()
