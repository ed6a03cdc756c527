"""``zstl mlflow-reroot``: point a copied or moved repo's MLflow store at its own ``mlartifacts/``.

``mlflow.db`` records absolute artifact locations. After ``cp -r`` or ``mv`` of the repo they
name the old checkout, so the UI would read, and a new run write, the original's artifacts.
This rewrites them (``tracking.reroot``); copy ``mlartifacts/`` along with the database.
Every tracked stage does the same before it writes, so this is for looking at a copy's runs
in ``mlflow ui`` before any stage has run in it.
"""

from __future__ import annotations

from pathlib import Path

from zstl import tracking


def run(root: Path | None) -> int:
    root = (root or tracking.repo_root()).resolve()
    old, changed = tracking.reroot(root)
    if old is None:
        print(f"mlflow-reroot: {root / 'mlflow.db'} already points at {root / tracking.ARTIFACTS} (or has no zstl experiment)")
    else:
        print(f"mlflow-reroot: {changed} artifact locations moved from {old / tracking.ARTIFACTS} to {root / tracking.ARTIFACTS}")
    return changed
