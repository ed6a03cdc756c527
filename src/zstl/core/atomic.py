"""Atomic writes: a file or a directory is either the old one or the complete new one.

A file is written to a temporary sibling and renamed over the target. A directory is
built in a temporary sibling and swapped in: the old one is renamed aside, the new
one renamed into place, and the old one removed. A crash leaves the old output, the
new one, or (during the two renames) none, never a mix; the temporary siblings it
leaves behind are removed by the next ``replace_dir`` of the same target.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping

from zstl.core.errors import OutputError

_BUILD, _OLD = ".partial", ".old"


def _umask() -> int:
    """The process's umask, read without changing it where Linux tells it (``/proc``)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _write_fd(fd: int, data: bytes) -> None:
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _stage(path: Path, data: bytes) -> str:
    """``data`` in a new temporary sibling of ``path``, with the mode the umask gives a new file;
    ``OutputError`` naming ``path`` if it can't be written (a full disk), leaving no sibling."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        _write_fd(fd, data)
        os.chmod(tmp, 0o666 & ~_umask())
    except BaseException as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}; the previous outputs are unchanged") from None
        raise
    return tmp


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary sibling and a rename."""
    write_files({Path(path): data})


def write_files(files: Mapping[Path, bytes]) -> None:
    """Write several files as one step: every temporary sibling is written first, then each is
    renamed over its target. A failure while writing (a full disk) changes none of the targets."""
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in files.items():
            staged.append((_stage(Path(path), data), Path(path)))
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            Path(tmp).unlink(missing_ok=True)
        raise


def json_bytes(obj: Any) -> bytes:
    """The canonical JSON text of ``obj``: sorted keys, two-space indent, final newline."""
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


def write_json(path: Path, obj: Any) -> None:
    write_bytes(Path(path), json_bytes(obj))


def _siblings(target: Path) -> list[Path]:
    """Leftovers of earlier, interrupted ``replace_dir`` calls on ``target``."""
    return [p for suffix in (_BUILD, _OLD) for p in target.parent.glob(f".{target.name}.*{suffix}")]


def _lock_file(target: Path) -> Path:
    """The lock of output ``target``: a file in the system's temporary directory named by the
    hash of ``target``'s absolute path, so that the repository holds no lock files."""
    directory = Path(tempfile.gettempdir()) / "zstl-locks"
    if not directory.is_dir():
        directory.mkdir(exist_ok=True)
        os.chmod(directory, 0o1777)  # shared by every user, as /tmp is
    key = hashlib.sha256(str(Path(target).absolute()).encode()).hexdigest()[:32]
    return directory / f"{key}.lock"


@contextmanager
def output_lock(target: Path) -> Iterator[None]:
    """Hold the lock of output ``target`` (a file or directory) for the block: a second zstl
    process writing ``target`` at the same time is refused with ``OutputError``. The lock
    (``flock``) is released when the block ends or the process dies."""
    path = _lock_file(target)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise OutputError(f"another zstl process (pid {holder}) is writing {target}; wait for it to end, or stop it") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        os.close(fd)


@contextmanager
def replace_dir(target: Path) -> Iterator[Path]:
    """Yield an empty temporary sibling of ``target`` to fill; on success it replaces ``target``.

    On an exception the sibling is removed and ``target`` is left as it was. The block holds
    ``output_lock(target)``: a second writer of ``target`` is refused, not interleaved.
    """
    target = Path(target)
    with output_lock(target):
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            for leftover in _siblings(target):
                shutil.rmtree(leftover, ignore_errors=True)
            build = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=_BUILD))
        except OSError as exc:
            raise OutputError(f"cannot write {target}: {exc.strerror or exc}; the previous outputs are unchanged") from None
        try:
            yield build
            os.chmod(build, 0o777 & ~_umask())
            _swap(build, target)
        except BaseException:
            shutil.rmtree(build, ignore_errors=True)
            raise


def _swap(build: Path, target: Path) -> None:
    old = None
    if target.exists():
        old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=_OLD))
        os.replace(target, old / target.name)
    os.replace(build, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
