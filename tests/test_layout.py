"""The intended dependency rule, read from the imports of every module (ast): the CLI uses
the learning package, which uses the data package; the data package never imports torch;
inside it the stages depend one way (ingest -> mapping -> dataset -> demos); the pipeline
imports of the simulator only its truth-file module, and the simulator imports nothing of
the dataset, the demonstrations or the learning side."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import REPO

PACKAGES = ("offroad_data", "offroad_irl", "cli")
STAGES = ("ingest", "mapping", "dataset", "demos")  # in the order of the pipeline
TRUTH_FORMAT = "offroad_data.sim.truthfile"


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every module a file imports, at the top or inside a function (absolute names)."""
    tree = ast.parse(path.read_text(), str(path))
    out: set[str] = set()
    package = _module_name(path).rsplit(".", 1)[0] if path.name != "__init__.py" \
        else _module_name(path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the file's package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # `from pkg import module`
    return out


MODULES = {_module_name(p): _imports(p) for pkg in PACKAGES
           for p in sorted((REPO / pkg).rglob("*.py"))}


def _hits(imports: set[str], prefix: str) -> list[str]:
    return sorted(m for m in imports if m == prefix or m.startswith(prefix + "."))


def test_the_rule_sees_every_package_and_stage():
    assert {m.split(".")[0] for m in MODULES} == set(PACKAGES)
    for stage in STAGES:
        assert f"offroad_data.{stage}" in MODULES, stage
    assert TRUTH_FORMAT in MODULES
    # the reader finds what it should: build imports the mapping chain and the truth format
    assert _hits(MODULES["offroad_data.dataset.build"], "offroad_data.mapping")
    assert _hits(MODULES["offroad_data.dataset.build"], TRUTH_FORMAT)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_follows_the_dependency_rule(name):
    imports = MODULES[name]
    if name.startswith("offroad_data"):
        assert not _hits(imports, "torch"), f"{name} imports torch"
        assert not _hits(imports, "offroad_irl"), f"{name} imports the learning package"
        assert not _hits(imports, "cli"), f"{name} imports the CLI"
    if name.startswith("offroad_irl"):
        assert not _hits(imports, "cli"), f"{name} imports the CLI"
    if name.startswith("offroad_data.") and not name.startswith("offroad_data.sim"):
        sim = [m for m in _hits(imports, "offroad_data.sim") if not m.startswith(TRUTH_FORMAT)]
        assert not sim, f"{name} imports the simulator beyond its truth format: {sim}"
    if name.startswith("offroad_data.sim"):
        for other in ("offroad_data.dataset", "offroad_data.demos", "offroad_irl", "cli"):
            assert not _hits(imports, other), f"{name} imports {other}"
    if name == TRUTH_FORMAT:
        assert not _hits(imports, "open3d"), f"{name} imports open3d"
        assert [m for m in _hits(imports, "offroad_data.sim") if m != TRUTH_FORMAT] == []
    parts = name.split(".")
    if len(parts) > 1 and parts[0] == "offroad_data" and parts[1] in STAGES:
        later = STAGES[STAGES.index(parts[1]) + 1:]
        for stage in later:
            assert not _hits(imports, f"offroad_data.{stage}"), \
                f"{name} imports the later stage {stage}"
