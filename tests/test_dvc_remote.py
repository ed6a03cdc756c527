"""The committed DVC remote: a default that a clone can repoint, and a push / pull round trip through it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
DVC = (sys.executable, "-m", "dvc")
STAGE = {"stages": {"make": {"cmd": "python -c \"open('out.bin', 'wb').write(bytes(range(256)) * 40)\"", "outs": ["out.bin"]}}}


def _run(cwd: Path, *args: str) -> str:
    env = {
        **os.environ,
        "DVC_NO_ANALYTICS": "1",
        "GIT_AUTHOR_NAME": "test",
        "GIT_AUTHOR_EMAIL": "test@example.com",
        "GIT_COMMITTER_NAME": "test",
        "GIT_COMMITTER_EMAIL": "test@example.com",
    }
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"{' '.join(args)}:\n{done.stdout[-2000:]}{done.stderr[-2000:]}"
    return done.stdout


def _dvc_repo(root: Path) -> Path:
    """A git + DVC repository with the project's committed .dvc/config."""
    root.mkdir()
    _run(root, "git", "init", "-q")
    _run(root, *DVC, "init", "-q")
    shutil.copy(REPO / ".dvc" / "config", root / ".dvc" / "config")
    return root


def test_default_remote_is_a_directory_beside_the_repository(tmp_path: Path) -> None:
    repo = _dvc_repo(tmp_path / "repo")
    assert _run(repo, *DVC, "config", "core.remote").strip() == "local"
    listed = _run(repo, *DVC, "remote", "list").split()
    assert listed[:2] == ["local", str(tmp_path / "zstl-dvc-storage")] and "(default)" in listed


def test_push_then_pull_in_a_fresh_clone_restores_the_output(tmp_path: Path) -> None:
    storage, repo = tmp_path / "storage", _dvc_repo(tmp_path / "repo")
    _run(repo, *DVC, "remote", "modify", "--local", "local", "url", str(storage))
    (repo / "dvc.yaml").write_text(yaml.safe_dump(STAGE))
    _run(repo, *DVC, "repro", "-q")
    _run(repo, "git", "add", "-A")
    _run(repo, "git", "commit", "-q", "-m", "pipeline")
    assert "config.local" not in _run(repo, "git", "ls-files", ".dvc")  # the override stays out of git
    _run(repo, *DVC, "push", "-q")

    clone = tmp_path / "clone"
    _run(tmp_path, "git", "clone", "-q", str(repo), str(clone))
    _run(clone, *DVC, "remote", "modify", "--local", "local", "url", str(storage))
    assert not (clone / "out.bin").exists()
    _run(clone, *DVC, "pull", "-q")
    assert (clone / "out.bin").read_bytes() == (repo / "out.bin").read_bytes() == bytes(range(256)) * 40
