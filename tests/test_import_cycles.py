"""No import circle in ``cell`` or ``hmi_cli``: the modules' import graph, read from their source, is acyclic.

Every ``import`` and ``from … import`` counts wherever it stands — at module level, inside a function, under
``if TYPE_CHECKING`` — since a function-level import only defers a circle to the first call. An edge goes to
the module named (``from pkg import name`` to ``pkg.name`` where that is a module, else to ``pkg``, its
``__init__``); the parent packages a dotted import also runs are not edges, or every package face that
re-exports its own modules would close a circle with them.
"""

from __future__ import annotations

import ast
import itertools
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cell", "hmi_cli")

Edges = dict[str, dict[str, int]]
"""module → {imported module: the line of the first import of it}."""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute module a ``from`` import names (relative imports resolved against ``module``)."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def import_graph(modules: dict[str, Path]) -> Edges:
    """The import edges among ``modules`` (name → source file), read with :mod:`ast`."""
    graph: Edges = defaultdict(dict)
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(name, path.name == "__init__.py", node)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for target in targets:
                if target in modules and target != name:
                    graph[name].setdefault(target, node.lineno)
    return graph


def strongly_connected(graph: Edges) -> list[list[str]]:
    """The strongly connected components of ``graph`` with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, {}))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, {})))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    component.append(m)
                    if m == node:
                        break
                if len(component) > 1:
                    out.append(sorted(component))
    return sorted(out)


def shortest_cycle(graph: Edges, component: list[str]) -> list[str]:
    """A shortest circle through the first module of ``component`` (breadth first, inside the component)."""
    start, members = component[0], set(component)
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for child in sorted(graph.get(node, {})):
                if child not in members:
                    continue
                if child == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if child not in parent:
                    parent[child] = node
                    nxt.append(child)
        frontier = nxt
    return component


def describe(graph: Edges, modules: dict[str, Path], cycle: list[str]) -> str:
    """A circle as its imports, each with the file and line that makes it."""
    hops = [f"{modules[a].relative_to(ROOT)}:{graph[a][b]} imports {b}" for a, b in itertools.pairwise(cycle)]
    return " → ".join(cycle) + "\n    " + "\n    ".join(hops)


def test_the_finder_sees_module_level_function_level_and_relative_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from pkg.a import f\n")
    (pkg / "a.py").write_text("from . import b\n\ndef f() -> None:\n    pass\n")
    (pkg / "b.py").write_text("def g() -> None:\n    from pkg.c import h\n")
    (pkg / "c.py").write_text("import pkg.a\n\ndef h() -> None:\n    pass\n")
    modules = {"pkg": pkg / "__init__.py", **{f"pkg.{m}": pkg / f"{m}.py" for m in "abc"}}
    graph = import_graph(modules)
    assert graph == {"pkg": {"pkg.a": 1}, "pkg.a": {"pkg.b": 1}, "pkg.b": {"pkg.c": 2}, "pkg.c": {"pkg.a": 1}}
    (component,) = strongly_connected(graph)
    assert component == ["pkg.a", "pkg.b", "pkg.c"]
    assert shortest_cycle(graph, component) == ["pkg.a", "pkg.b", "pkg.c", "pkg.a"]


def test_no_module_of_cell_or_hmi_cli_imports_itself_round_a_circle() -> None:
    modules = _modules()
    graph = import_graph(modules)
    assert len(graph) > 50  # the walk found the packages
    circles = [describe(graph, modules, shortest_cycle(graph, c)) for c in strongly_connected(graph)]
    assert circles == [], "import circles:\n" + "\n".join(circles)
