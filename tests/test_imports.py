"""The house's floors: every import between our packages runs down (or sideways within a floor
where allowed), and no module of ours imports itself through others. Imports inside functions
count too: a lazy import is still an arrow."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).parents[1]
#: what each package may import of ours (docs/architecture.md)
ALLOWED = {
    "stl": set(),
    "infra": set(),
    "control": {"stl"},
    "specs": {"stl", "control"},
    "oracle": {"stl", "control", "specs", "infra"},
    "neural": {"stl", "control", "specs", "infra"},
    "study": {"stl", "control", "specs", "infra", "oracle", "neural"},
}


def _module(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The modules of ours ``path`` imports (``from a.b import c`` gives ``a.b`` and ``a.b.c`` where that
    is a module of ours)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return {m for m in out if m.split(".")[0] in ALLOWED}


def _graph() -> dict[str, set[str]]:
    files = [p for pkg in ALLOWED for p in (REPO / pkg).rglob("*.py")]
    modules = {_module(p): p for p in files}
    graph = {}
    for name, path in modules.items():
        deps = set()
        for m in _imports(path):
            while m and m not in modules:  # an attribute of a module: the module
                m = m.rpartition(".")[0]
            if m and m != name and not name.startswith(m + "."):  # a package's own __init__ is not an arrow
                deps.add(m)
        graph[name] = deps
    return graph


def test_every_arrow_runs_down_the_floors() -> None:
    wrong = sorted(f"{a} -> {b}" for a, deps in _graph().items() for b in deps
                   if b.split(".")[0] != a.split(".")[0] and b.split(".")[0] not in ALLOWED[a.split(".")[0]])
    assert not wrong, "imports that run up or sideways:\n" + "\n".join(wrong)


def test_no_module_imports_itself_through_others() -> None:
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(path[path.index(nxt):] + [nxt]) if nxt in path else f"{node} -> {nxt}")
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, "import circles:\n" + "\n".join(cycles)


def test_the_graph_sees_the_packages() -> None:  # the walk itself: a known arrow and a known module
    graph = _graph()
    assert "stl.syntax" in graph["stl.printer"] and "control.systems" in graph["control.problem"]
    assert not any(d.split(".")[0] != "stl" for d in graph["stl.exact"])
