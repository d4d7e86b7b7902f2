"""The package's import graph, read with ``ast`` (every import, also those inside functions):
no cycles, and each layer imports only the layers below it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "rocketland"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1]) if parts[-1] == "__init__" else ".".join(parts)


MODULES = {module_name(p): p for p in PACKAGE.rglob("*.py")}


def _owner(name: str) -> str | None:
    """The package module a dotted name lives in (``rocketland.envs.config.X`` -> its module)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(modules: dict[str, Path] = MODULES) -> dict[str, set[str]]:
    graph = {}
    for name, path in modules.items():
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets |= {_owner(a.name) for a in node.names if a.name.startswith("rocketland")}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("rocketland"):
                for alias in node.names:
                    full = f"{node.module}.{alias.name}"
                    targets.add(full if full in MODULES else _owner(node.module))
        graph[name] = {t for t in targets if t and t != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), plus self-loops."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_planted_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_package_has_no_import_cycle():
    assert cycles(import_graph()) == []


# modules under every layer: small utilities that import no other package module
FOUNDATION = {"rocketland.fields", "rocketland.io"}
LOWER_LAYERS = {  # a layer and the package layers it may import (the foundation besides)
    "rocketland.physics": {"rocketland.physics"},
    "rocketland.envs": {"rocketland.physics", "rocketland.envs"},
    "rocketland.agents": {"rocketland.agents", "rocketland.io"},
    "rocketland.guidance": {"rocketland.guidance", "rocketland.physics", "rocketland.envs"},
}


def upward_imports(graph: dict[str, set[str]], layer: str) -> set[tuple[str, str]]:
    """(module, target) pairs where a module of ``layer`` imports a package module outside its
    allowed layers (the package ``__init__`` itself, ``rocketland``, and the foundation are
    allowed)."""
    allowed = LOWER_LAYERS[layer] | FOUNDATION
    return {(m, t) for m, targets in graph.items() if m == layer or m.startswith(layer + ".")
            for t in targets
            if t != "rocketland" and not any(t == a or t.startswith(a + ".") for a in allowed)}


def test_the_layer_check_finds_a_planted_upward_import():
    graph = {"rocketland.envs.task": {"rocketland.physics.dynamics", "rocketland.evaluation"},
             "rocketland.envs.config": {"rocketland", "rocketland.envs.task"}}
    assert upward_imports(graph, "rocketland.envs") == {("rocketland.envs.task", "rocketland.evaluation")}


def test_the_foundation_imports_no_package_module():
    graph = import_graph()
    assert {m: graph[m] for m in FOUNDATION if graph[m]} == {}


@pytest.mark.parametrize("layer", sorted(LOWER_LAYERS))
def test_a_layer_imports_only_the_layers_below_it(layer):
    wrong = upward_imports(import_graph(), layer)
    assert not wrong, wrong


def test_the_agents_know_nothing_of_teachers_or_guidance():
    """A behaviour-cloning term takes labelled states; where the labels come from (the guidance
    baseline, a teacher) is the imitation layer's business."""
    import re

    words = re.compile(r"teacher|guidance|gfold|imitation", re.IGNORECASE)
    hits = [f"{p.name}:{n}" for p in (PACKAGE / "agents").rglob("*.py")
            for n, line in enumerate(p.read_text().splitlines(), 1) if words.search(line)]
    assert not hits, hits
