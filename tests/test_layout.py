"""The intended dependency rule, read from the imports of every module (ast): the CLI uses
the learning package, which uses the data package; the data package never imports torch;
inside it the stages depend one way (ingest -> mapping -> dataset -> demos); the pipeline
imports nothing of the simulator (the truth files' format and reader are
``offroad_data.groundtruth``, which the simulator's writer imports too), and the simulator
imports nothing of the dataset, the demonstrations or the learning side. No modules import
each other in a circle, through any chain and whatever the import's place (the top of the
file, inside a function, under ``TYPE_CHECKING``)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import REPO

PACKAGES = ("offroad_data", "offroad_irl", "cli")
STAGES = ("ingest", "mapping", "dataset", "demos")  # in the order of the pipeline
TRUTH_FORMAT = "offroad_data.groundtruth"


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
        sim = _hits(imports, "offroad_data.sim")
        assert not sim, f"{name} imports the simulator: {sim}"
    if name.startswith("offroad_data.sim"):
        for other in ("offroad_data.dataset", "offroad_data.demos", "offroad_irl", "cli"):
            assert not _hits(imports, other), f"{name} imports {other}"
    if name == TRUTH_FORMAT:
        assert not _hits(imports, "open3d"), f"{name} imports open3d"
        assert _hits(imports, "offroad_data.sim") == []
    parts = name.split(".")
    if len(parts) > 1 and parts[0] == "offroad_data" and parts[1] in STAGES:
        later = STAGES[STAGES.index(parts[1]) + 1:]
        for stage in later:
            assert not _hits(imports, f"offroad_data.{stage}"), \
                f"{name} imports the later stage {stage}"


def _graph() -> dict[str, set[str]]:
    """module -> the modules of the packages it imports (a name imported from a module counts
    as that module)."""
    def module_of(name: str) -> str | None:
        parts = name.split(".")
        for k in range(len(parts), 0, -1):
            if ".".join(parts[:k]) in MODULES:
                return ".".join(parts[:k])
        return None

    return {m: {t for i in imps if (t := module_of(i)) is not None and t != m}
            for m, imps in MODULES.items()}


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, without
    recursion): each is a set of modules that import each other in a circle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, edges = work[-1]
            nxt = next(edges, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph.get(nxt, ())))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    comp.append(m)
                    if m == node:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_the_circle_finder_finds_circles():
    # a -> b -> c -> a is one circle, d -> e -> d another; f hangs off both; g is alone
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "f"}, "d": {"e", "f"}, "e": {"d"}, "f": set(),
             "g": {"g"}}
    assert sorted(_circles(graph)) == [["a", "b", "c"], ["d", "e"]]
    assert _circles({"a": {"b"}, "b": set()}) == []
    # the graph holds the imports made inside functions and under TYPE_CHECKING too
    assert "offroad_irl.train" in _graph()["cli.irl"]  # a function-level import


def test_no_modules_import_each_other_in_a_circle():
    assert _circles(_graph()) == []


def test_every_dataset_writer_goes_through_the_one_output():
    """Where a dataset is written (a folder or a URI) is decided in ``dataset.output`` alone:
    no other module branches on the kind of store, locks or stages a dataset folder itself,
    or names the folder check it replaced."""
    own = {"offroad_data.dataset.output", "offroad_data.dataset.remote"}
    writers = [m for m in MODULES if m.startswith(("offroad_data.dataset.",
                                                   "offroad_data.demos."))]
    assert "offroad_data.dataset.build" in writers and "offroad_data.demos.split" in writers
    for name in writers:
        if name in own:
            continue
        imports = MODULES[name]
        assert "offroad_data.dataset.remote.RemoteStore" not in imports, name
        assert not {"offroad_data.atomic.locked", "offroad_data.atomic.staged"} & imports, name
        assert not any(m.endswith(".check_output") for m in imports), name
