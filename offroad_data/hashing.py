"""File digests: the bytes of a file fed into a hash a megabyte at a time (bags are large)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def hash_file(h: Any, path: str | Path) -> None:
    """Feed the contents of ``path`` into the hashlib object ``h``."""
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
