"""The code's structure as numbers: packages, imports between them, cycles, longest functions.

Run from the repository root: ``python tools/structure.py [--top N]``. Every import
counts, the lazy ones inside functions included, so a cycle that ``import`` at call time
hides still shows. It reads the code with :mod:`ast` and runs none of it.
"""

from __future__ import annotations

import argparse
import ast
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

PACKAGES = ("locbench", "baselines")


def module_name(path: Path, root: Path) -> str:
    """``locbench/report/tables.py`` -> ``locbench.report.tables`` (a package: its name)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(tree: ast.AST, name: str, is_package: bool, known: set[str]) -> set[str]:
    """The project modules that one module imports anywhere in its body."""
    found: set[str] = set()
    package = name if is_package else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one member (the cycles)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in graph.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            members = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                members.append(member)
                if member == node:
                    break
            if len(members) > 1:
                cycles.append(sorted(members))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return cycles


def package_imports_only(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Module imports without the edge from a module to its own package's ``__init__``.

    ``from locbench import store`` names the package first; that edge is how Python
    reaches a submodule, not a dependency on the package's own code.
    """
    return {
        name: {t for t in targets if not name.startswith(t + ".")}
        for name, targets in graph.items()
    }


@dataclass(frozen=True)
class Structure:
    """What :func:`measure` finds: module imports, their cycles, every function's length."""

    modules: int
    graph: dict[str, set[str]]  # module -> the project modules it imports
    rooms: dict[str, set[str]]  # top-level module or subpackage -> the rooms it imports
    cycles: list[list[str]]
    functions: list[tuple[int, str]]  # (lines, "path:line name"), longest first


def measure(root: Path) -> Structure:
    """Read every module of :data:`PACKAGES` under ``root`` (nothing is imported or run)."""
    files = [p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))]
    names = {module_name(p, root): p for p in files}
    graph: dict[str, set[str]] = {}
    functions: list[tuple[int, str]] = []
    for name, path in names.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        graph[name] = imported_modules(tree, name, path.name == "__init__.py", set(names))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                functions.append((length, f"{path.relative_to(root)}:{node.lineno} {node.name}"))
    graph = package_imports_only(graph)
    rooms: dict[str, set[str]] = defaultdict(set)
    for name, targets in graph.items():
        room = ".".join(name.split(".")[:2])
        rooms[room] |= {".".join(t.split(".")[:2]) for t in targets} - {room}
    return Structure(
        len(names), graph, dict(rooms), strongly_connected(graph), sorted(functions, reverse=True)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--top", type=int, default=10, help="longest functions to list")
    args = parser.parse_args()
    found = measure(Path.cwd())
    arrows = sum(len(t) for t in found.graph.values())
    print(f"{found.modules} modules, {arrows} import arrows between them")
    room_arrows = sum(len(t) for t in found.rooms.values())
    rooms = len(found.rooms)
    print(f"{rooms} rooms (top-level modules and subpackages), {room_arrows} arrows between them")
    print(f"import cycles (lazy imports included): {len(found.cycles)}")
    for cycle in found.cycles:
        print("  " + " <-> ".join(cycle))
    print(f"the {args.top} longest functions (lines, decorators excluded):")
    for length, where in found.functions[: args.top]:
        print(f"  {length:4d}  {where}")


if __name__ == "__main__":
    main()
