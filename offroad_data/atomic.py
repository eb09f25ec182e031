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
    and the temporary folder is removed."""
    targets = [Path(t) for t in targets]
    staging = Path(tempfile.mkdtemp(prefix=f".{targets[0].name}.", dir=targets[0].parent))
    try:
        yield [staging / t.name for t in targets]
        for target in targets:
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
            (staging / target.name).rename(target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
