"""Imports follow the layers of the README: a module imports its own layer or below,
learners and actors (both layer 3) import nothing of each other, and no import
cycle joins two modules (imports inside functions count)."""

from __future__ import annotations

import ast
import os

from tests.conftest import REPO_ROOT

LAYERS = {
    "envs": 1,
    "beam_jobs": 2,
    "networks": 2,
    "runstore": 2,
    "learners": 3,
    "actors": 3,
    "evaluators": 4,
    "pipeline": 5,
}
APART = {"learners", "actors"}  # same layer, and neither imports the other


def _modules() -> dict[str, str]:
    out = {}
    for top in LAYERS:
        for d, _, files in os.walk(os.path.join(REPO_ROOT, top)):
            for f in files:
                if f.endswith(".py"):
                    path = os.path.join(d, f)
                    name = os.path.relpath(path, REPO_ROOT)[:-3].replace(os.sep, ".")
                    out[name.removesuffix(".__init__")] = path
    return out


def _imports(path: str, modules: dict[str, str]) -> set[str]:
    """Project modules ``path`` imports (the deepest known module of each name)."""
    names = []
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                names.append(sub if sub in modules else node.module)
    found = set()
    for name in names:
        parts = name.split(".")
        while parts and ".".join(parts) not in modules:
            parts.pop()
        if parts:
            found.add(".".join(parts))
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(p, modules) - {m} for m, p in modules.items()}


def _violations(graph: dict[str, set[str]]) -> list[str]:
    wrong = []
    for module, imported in graph.items():
        top = module.split(".")[0]
        for other in imported:
            other_top = other.split(".")[0]
            if LAYERS[other_top] > LAYERS[top] or {top, other_top} == APART:
                wrong.append(f"{module} imports {other}")
    return sorted(wrong)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return cycles


def test_imports_stay_in_their_layer_and_learners_and_actors_apart():
    assert _violations(_graph()) == []


def test_no_import_cycles():
    assert _cycles(_graph()) == []


def test_the_checks_see_a_violation_and_a_cycle(tmp_path, monkeypatch):
    for pkg in ("learners", "actors", "networks"):
        os.makedirs(tmp_path / pkg)
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "learners" / "y.py").write_text("def f():\n    import actors.x\n")
    (tmp_path / "actors" / "x.py").write_text("from learners import y\n")
    (tmp_path / "networks" / "z.py").write_text("import envs.nothing\nimport numpy\n")
    monkeypatch.setattr(f"{__name__}.REPO_ROOT", str(tmp_path))
    graph = _graph()
    assert graph["learners.y"] == {"actors.x"} and graph["networks.z"] == set()
    assert _violations(graph) == ["actors.x imports learners.y", "learners.y imports actors.x"]
    assert _cycles(graph) == [["actors.x", "learners.y"]]
