"""The process tree as Linux's ``/proc`` shows it: which process owns a run, and whether it lives.

A pid alone is reused after its process ends, so a process is named by its pid and its start
time (``process_start``); ``pipeline_pid`` finds the ``dvc`` process above a stage.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path


def _stat(pid: int, field: int) -> str:
    """Field ``field`` of ``/proc/<pid>/stat`` after the command name (0: the state), or ``""``."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[field]
    except (OSError, IndexError):
        return ""


def process_start(pid: int) -> str:
    """The start time of process ``pid`` in clock ticks since boot (Linux), so a reused pid is
    told apart; ``""`` where unknown."""
    return _stat(pid, 19)


def _parent_pid(pid: int) -> int:
    parent = _stat(pid, 1)
    return int(parent) if parent.isdigit() else 0


def _is_dvc(pid: int) -> bool:
    """Whether process ``pid`` is the DVC command line (``dvc ...`` or ``python -m dvc ...``)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    names = [Path(a.decode(errors="replace")).name for a in argv[:3]]
    return "dvc" in names[:2] or names[1:3] == ["-m", "dvc"]


def pipeline_pid(pid: int | None = None) -> int:
    """The nearest ``dvc`` ancestor of ``pid`` (default: this process), else ``pid`` itself."""
    pid = pid or os.getpid()
    ancestor = _parent_pid(pid)
    while ancestor > 1:
        if _is_dvc(ancestor):
            return ancestor
        ancestor = _parent_pid(ancestor)
    return pid


def process_alive(pid: int, started: str) -> bool:
    """Whether process ``pid``, started at ``started`` (``process_start``), is still running."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: it exists
    return not started or process_start(pid) in ("", started)


def owner_tags(pid: int | None = None) -> dict[str, str]:
    """The tags that say which process owns a run."""
    pid = pid or os.getpid()
    return {"zstl.host": socket.gethostname(), "zstl.pid": str(pid), "zstl.pid_start": process_start(pid)}
