"""The import graph of torchsph, datagen and surrogate has no cycle.

The graph is read from the source with :mod:`ast` (nothing is imported): one node per module, one
edge per import statement, at the top level and inside functions alike (a function-level import is
a loop that is merely deferred). Relative imports are resolved; ``from pkg import name`` is an edge
to the submodule ``pkg.name`` when there is one, else to ``pkg``; importing ``a.b.c`` from outside
the package ``a.b`` is also an edge to ``a.b`` (Python runs its ``__init__`` first). A strongly
connected component of more than one module is a loop; the test prints one cycle of each.
"""
from __future__ import annotations

import ast
from collections import deque
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("torchsph", "datagen", "surrogate")


def modules(root: Path) -> dict:
    """Module name → (path, is_package) of every .py file of :data:`PACKAGES` under ``root``."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            if is_pkg:
                parts = parts[:-1]
            out[".".join(parts)] = (path, is_pkg)
    return out


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:n]) for n in range(1, len(parts))]


def import_graph(root: Path = ROOT) -> dict:
    """Module → {imported module: line of the first import} over the modules of :func:`modules`."""
    mods = modules(root)
    graph = {m: {} for m in mods}
    for mod, (path, is_pkg) in mods.items():
        package = mod if is_pkg else mod.rpartition(".")[0]
        own = set(_ancestors(mod)) | {mod}

        def add(target: str, line: int, implicit_parents: bool = True) -> None:
            if target not in mods or target == mod:
                return
            graph[mod].setdefault(target, line)
            if implicit_parents:
                for parent in _ancestors(target):
                    if parent in mods and parent not in own:
                        graph[mod].setdefault(parent, line)

        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    add(alias.name, node.lineno)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base_parts = package.split(".")
                    base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                    base = ".".join(base_parts + ([node.module] if node.module else []))
                else:
                    base = node.module
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    if sub in mods:
                        add(sub, node.lineno)
                    else:
                        add(base, node.lineno)
    return graph


def strongly_connected(graph: dict) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), each sorted."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        x = stack.pop()
                        on_stack.discard(x)
                        comp.append(x)
                        if x == v:
                            break
                    out.append(sorted(comp))
            elif w not in index:
                index[w] = low[w] = counter
                counter += 1
                stack.append(w)
                on_stack.add(w)
                work.append((w, iter(graph[w])))
            elif w in on_stack:
                low[v] = min(low[v], index[w])
    return out


def a_cycle(graph: dict, comp: list[str], start: str) -> list[str]:
    """One shortest cycle through ``start`` within its component (breadth-first)."""
    members = set(comp)
    prev, queue = {start: None}, deque([start])
    while queue:
        v = queue.popleft()
        for w in graph[v]:
            if w == start:
                path = [v]
                while prev[path[-1]] is not None:
                    path.append(prev[path[-1]])
                return path[::-1] + [start]
            if w in members and w not in prev:
                prev[w] = v
                queue.append(w)
    return [start]  # pragma: no cover - every module of a component lies on a cycle


def describe(graph: dict, comp: list[str], root: Path = ROOT) -> str:
    """The distinct shortest cycles through the modules of a component, each edge with its file and line."""
    mods = modules(root)
    seen, out = set(), []
    for start in comp:
        cycle = a_cycle(graph, comp, start)
        key = frozenset(zip(cycle, cycle[1:]))
        if key in seen:
            continue
        seen.add(key)
        out.append("  cycle: " + " -> ".join(cycle))
        out += [f"    {a} -> {b}   ({mods[a][0].relative_to(root)}:{graph[a][b]})" for a, b in zip(cycle, cycle[1:])]
    return "\n".join(out)


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    assert len(graph) > 50 and sum(map(len, graph.values())) > 100  # the walk found the packages
    loops = [c for c in strongly_connected(graph) if len(c) > 1]
    report = "\n".join(f"import loop of {len(c)} modules: {', '.join(c)}\n{describe(graph, c)}" for c in loops)
    print(report)
    assert not loops, report


def test_the_graph_sees_function_level_and_relative_imports(tmp_path):
    """The reader itself: a loop made only of a function-level relative import is found."""
    pkg = tmp_path / "torchsph"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("def f():\n    from .. import a\n")
    for other in PACKAGES[1:]:
        (tmp_path / other).mkdir()
    graph = import_graph(tmp_path)
    assert graph["torchsph.a"] == {"torchsph.sub.b": 1, "torchsph.sub": 1}
    assert graph["torchsph.sub.b"] == {"torchsph.a": 2}
    assert [c for c in strongly_connected(graph) if len(c) > 1] == [["torchsph.a", "torchsph.sub.b"]]
