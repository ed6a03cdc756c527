"""``zstl info``: parameter counts of both models, for the configured text model and bert-base-uncased."""

from __future__ import annotations

from pathlib import Path

from zstl.config import load_params
from zstl.models.param_counts import format_info


def run(params_path: Path) -> None:
    print(format_info(load_params(params_path)))
