"""``zstl check-params``: validate a whole params file without running a stage."""

from __future__ import annotations

from pathlib import Path

from zstl.config import load_params


def run(params_path: Path) -> None:
    load_params(params_path)
    print(f"{params_path}: ok")
