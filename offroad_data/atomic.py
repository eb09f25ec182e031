"""Atomic writes: a temporary file (or folder) beside the target, renamed into place.

A reader never sees half a file: the target holds either its old content or the new one,
and a write that fails (or is interrupted) leaves only the old content behind, the
temporary name removed.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from offroad_data.errors import OffroadDataError
from offroad_data.files import check_output_folder


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed onto ``path`` on success."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` (text is UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return Path(path)


@contextmanager
def staged(targets: Sequence[str | Path]) -> Iterator[list[Path]]:
    """Temporary paths, in one folder beside the first target, for files or folders that
    replace ``targets`` (all in the same folder) on success; on failure nothing is replaced
    and the temporary folder is removed. Each old target is renamed aside before its new one
    is renamed in, then removed, so a crash between leaves the old one in the temporary
    folder, never neither."""
    targets = [Path(t) for t in targets]
    targets[0].parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{targets[0].name}.", dir=targets[0].parent))
    try:
        yield [staging / t.name for t in targets]
        for target in targets:  # the old moves aside before the new moves in: never neither
            if target.exists() or target.is_symlink():
                target.rename(staging / f".old-{target.name}")
            (staging / target.name).rename(target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _lock_holder(lock: Path) -> int | None:
    try:
        return int(lock.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


@contextmanager
def locked(out: str | Path) -> Iterator[Path]:
    """Hold the write lock of the output ``out`` while the block runs: the file
    ``.<name>.lock`` beside it, created exclusively, holding this process's pid. A second
    writer gets an OffroadDataError naming the holder's pid; a lock whose process is gone
    (a killed command) is taken over. Yields the lock file's path."""
    out = check_output_folder(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    lock = out.parent / f".{out.name}.lock"
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            pid = _lock_holder(lock)
            if pid is not None and pid != os.getpid() and _alive(pid):
                raise OffroadDataError(f"{out} is being written by process {pid} (lock "
                                       f"{lock}); wait for it to finish, or remove the lock "
                                       "if that process is not this toolkit's") from None
            if pid == os.getpid():
                raise OffroadDataError(f"{out} is already being written by this process "
                                       f"(lock {lock})") from None
            lock.unlink(missing_ok=True)  # left by a process that is gone
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(f"{os.getpid()}\n")
        break
    else:
        raise OffroadDataError(f"{out}: could not take the lock {lock}")
    try:
        yield lock
    finally:
        if _lock_holder(lock) == os.getpid():
            lock.unlink(missing_ok=True)
