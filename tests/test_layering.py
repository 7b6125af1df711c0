"""Layering of the package, read from the source (ast): who may import whom.

- no import cycle between vcmrig modules, lazy (function-level) imports included: a cycle
  "broken" by a lazy import is still a cycle (``TYPE_CHECKING`` imports do not count);
- the runtime processes do not import the offline tools or the API; the API does not import the
  recorder process (only its store); the Rerun logger does not import the API. The command-line
  entry points (``cli`` modules) are the composition root and may import any process.
(The numerical core's purity is tested in test_core_purity.py.)
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "services" / "vcmrig"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _imports(path: Path, name: str) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    out: set[str] = set()
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for other in child.orelse:
                    visit(other)
                continue
            if isinstance(child, ast.Import):
                out.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    up = package.split(".")[: len(package.split(".")) - child.level + 1]
                    base = ".".join([*up, base] if base else up)
                out.add(base)
                out.update(f"{base}.{a.name}" for a in child.names)
            visit(child)

    visit(tree)
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        deps = {d for d in _imports(path, name) if d in files and d != name}
        graph[name] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    found: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(u: str) -> None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                found.append([*stack[stack.index(v) :], v])
            elif v not in state:
                dfs(v)
        stack.pop()
        state[u] = 2

    for node in sorted(graph):
        if node not in state:
            dfs(node)
    return found


def test_no_import_cycles_lazy_imports_included() -> None:
    assert _cycles(_graph()) == []


def test_layers_import_only_downwards() -> None:
    graph = _graph()
    forbidden = {
        "vcmrig.runtime": ("vcmrig.simulate", "vcmrig.api", "vcmrig.paper", "vcmrig.identify"),
        "vcmrig.api": ("vcmrig.recorder.recorder", "vcmrig.rerun_logger"),
        "vcmrig.rerun_logger": ("vcmrig.api",),
        "vcmrig.recorder": ("vcmrig.api",),
    }
    roots = {"vcmrig.cli", "vcmrig.api.cli", "vcmrig.runtime.cli"}  # entry points wire anything
    bad = [
        (mod, dep)
        for mod, deps in graph.items()
        if mod not in roots
        for layer, banned in forbidden.items()
        if mod == layer or mod.startswith(layer + ".")
        for dep in deps
        if any(dep == b or dep.startswith(b + ".") for b in banned)
    ]
    assert bad == []


def test_the_checker_sees_lazy_imports_and_ignores_type_checking(tmp_path: Path) -> None:
    src = tmp_path / "mod.py"
    src.write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import vcmrig.api\n"
        "def f():\n    from vcmrig import settings\n"
    )
    got = _imports(src, "vcmrig.mod")
    assert "vcmrig.settings" in got and "vcmrig.api" not in got
