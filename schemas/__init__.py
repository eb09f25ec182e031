"""The toolkit's file schemas, shipped with the package; each is checked on write and on read."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any


@cache
def load(name: str) -> dict[str, Any]:
    """The schema ``schemas/<name>.json``."""
    return json.loads(resources.files("schemas").joinpath(f"{name}.json").read_text())


def check(name: str, doc: dict[str, Any], where: str) -> None:
    """Raise ValueError naming ``where`` when ``doc`` lacks a required key or has another version."""
    schema = load(name)
    if doc.get("format") != schema["format"]:
        raise ValueError(f"{where}: format is {doc.get('format')!r}, expected {schema['format']!r}")
    if doc.get("version") != schema["version"]:
        raise ValueError(
            f"{where}: {schema['format']} version {doc.get('version')!r}; this toolkit reads "
            f"version {schema['version']}"
        )
    for section, keys in schema["required"].items():
        node = doc if section == "." else doc.get(section)
        if not isinstance(node, dict):
            raise ValueError(f"{where}: missing section {section!r}")
        missing = [k for k in keys if k not in node]
        if missing:
            raise ValueError(f"{where}: section {section!r} lacks {', '.join(missing)}")
