"""The project a stage runs in: the DVC project's root directory and the git commit checked out."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path


def repo_root(cwd: Path | None = None) -> Path:
    """``DVC_ROOT``, or the nearest directory holding ``dvc.yaml`` from ``cwd`` up, or ``cwd``."""
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    cwd = (cwd or Path.cwd()).resolve()
    return next((d for d in (cwd, *cwd.parents) if (d / "dvc.yaml").is_file()), cwd)


def git_commit() -> str:
    """HEAD of the git repository around the working directory, or ``unknown``."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip()
