"""File digests: the bytes of a file fed into a hash a megabyte at a time (bags are large)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def hash_file(h: Any, path: str | Path) -> None:
    """Feed the contents of ``path`` into the hashlib object ``h``."""
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)


def sha256_file(path: str | Path) -> str:
    """The sha256 hex digest of one file's contents."""
    import hashlib

    h = hashlib.sha256()
    hash_file(h, path)
    return h.hexdigest()
