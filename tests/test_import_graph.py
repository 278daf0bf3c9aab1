"""The project's import graph: no cycles among its modules (function-level imports included), and the bank
(``membank``) never imports the runtime (``pipeline``).

Every ``import`` / ``from … import`` statement anywhere in a file counts, wherever it sits (module level, a
function body, an ``if TYPE_CHECKING:`` block): a cycle hidden behind a function-level import is still a
cycle between the two modules' responsibilities.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("membank", "pipeline")

# Import cycles that run through files another change is editing, each as the sorted modules of its strongly
# connected component; that change removes them and empties this set. Any other cycle fails the test.
KNOWN_CYCLES: set[tuple[str, ...]] = set()


def project_modules() -> dict[str, Path]:
    """Dotted module name → file, for every module of the project's packages."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules that module ``name`` (at ``path``) imports, by any statement anywhere in it."""
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(node, name, is_package)
            # `from pkg import name` imports the submodule pkg.name when there is one, else a name of pkg
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for target in targets:
            module = _nearest_module(target, modules)
            if module is not None and module != name:
                found.add(module)
    return found


def _absolute(node: ast.ImportFrom, name: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    package = name.split(".") if is_package else name.split(".")[:-1]
    base = package[: len(package) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def _nearest_module(target: str, modules: dict[str, Path]) -> str | None:
    """``a.b.c`` → the longest prefix that is a project module (``import a.b.c`` of a name ``c`` in ``a.b``)."""
    parts = target.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


@functools.cache
def import_graph() -> dict[str, set[str]]:
    modules = project_modules()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> dict[tuple[str, ...], list[str]]:
    """Each strongly connected component of more than one module (Tarjan), as its sorted modules → one
    shortest cycle through it."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(component)

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return {tuple(sorted(component)): _shortest_cycle(graph, component) for component in components}


def _shortest_cycle(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """The shortest path from a component's first module back to itself, by breadth-first search."""
    start = min(component)
    parents: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for nxt in sorted(graph[node] & component):
                if nxt == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parents[path[-1]])
                    return [start, *reversed(path[:-1]), start]
                if nxt not in parents:
                    parents[nxt] = node
                    following.append(nxt)
        frontier = following
    raise AssertionError(f"no cycle in component {sorted(component)}")


def test_no_import_cycles() -> None:
    unknown = {members: cycle for members, cycle in cycles(import_graph()).items() if members not in KNOWN_CYCLES}
    assert not unknown, "import cycles:\n" + "\n".join(
        f"{' -> '.join(cycle)}  (component: {', '.join(members)})" for members, cycle in unknown.items())


def test_known_cycles_still_exist() -> None:
    """An entry of KNOWN_CYCLES that no longer occurs must be removed, so the set only shrinks."""
    gone = KNOWN_CYCLES - set(cycles(import_graph()))
    assert not gone, f"cycles gone, remove from KNOWN_CYCLES: {sorted(gone)}"


def test_membank_never_imports_pipeline() -> None:
    graph = import_graph()
    leaks = sorted(f"{m} -> {t}" for m, targets in graph.items() if m.startswith("membank")
                   for t in targets if t.split(".")[0] == "pipeline")
    assert not leaks, "membank imports pipeline:\n" + "\n".join(leaks)


def test_graph_sees_function_level_and_relative_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from . import b\n")
    (pkg / "b.py").write_text("from pkg.a import f\n")
    modules = {"pkg": pkg / "__init__.py", "pkg.a": pkg / "a.py", "pkg.b": pkg / "b.py"}
    graph = {name: imports_of(name, path, modules) for name, path in modules.items()}
    assert graph == {"pkg": set(), "pkg.a": {"pkg.b"}, "pkg.b": {"pkg.a"}}
    assert cycles(graph) == {("pkg.a", "pkg.b"): ["pkg.a", "pkg.b", "pkg.a"]}
