"""Layering of the package, read from the source (ast): who may import whom.

- no import cycle between vcmrig modules, lazy (function-level) imports included: a cycle
  "broken" by a lazy import is still a cycle (``TYPE_CHECKING`` imports do not count);
- the runtime processes do not import the offline tools or the API; the API does not import the
  recorder process (only its store); the Rerun logger does not import the API. The command-line
  entry points (``cli`` modules) are the composition root and may import any process;
- a process module (the body of one OS process: rig, controller, estimator, recorder, API, Rerun
  logger, ...) is imported by the entry points only, never by another module, so no process
  borrows from another process's module (shared code lives in a library module both import);
- the offline simulation tool (``vcmrig.simulate``) is imported by the offline tools only;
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


#: modules that are the body of one OS process (``vcmrig <command>`` runs its ``main``/``serve``)
PROCESS_MODULES = frozenset(
    {
        "vcmrig.runtime.rig",
        "vcmrig.runtime.controller",
        "vcmrig.runtime.estimator",
        "vcmrig.runtime.supervisor",
        "vcmrig.runtime.router",
        "vcmrig.runtime.tap",
        "vcmrig.runtime.conformance",
        "vcmrig.recorder.recorder",
        "vcmrig.rerun_logger",
        "vcmrig.api.main",
    }
)
ENTRY_POINTS = frozenset({"vcmrig.cli", "vcmrig.api.cli", "vcmrig.runtime.cli"})
#: the shell's library modules that define (or wrap) process set-up and sessions
_SHELL_LIBRARY = frozenset(
    {"vcmrig.runtime.timing", "vcmrig.runtime.session", "vcmrig.runtime.ops"}
)


def test_no_import_cycles_lazy_imports_included() -> None:
    assert _cycles(_graph()) == []


def test_layers_import_only_downwards() -> None:
    graph = _graph()
    forbidden = {
        "vcmrig.runtime": ("vcmrig.simulate", "vcmrig.api", "vcmrig.paper", "vcmrig.identify"),
        "vcmrig.api": ("vcmrig.recorder.recorder", "vcmrig.rerun_logger"),
        "vcmrig.rerun_logger": ("vcmrig.api",),
        "vcmrig.recorder": ("vcmrig.api",),
        # the procedures reach a stack through experiments.stack.Stack, never the API's modules
        "vcmrig.experiments": ("vcmrig.api", "vcmrig.recorder", "vcmrig.rerun_logger"),
    }
    roots = ENTRY_POINTS  # entry points wire anything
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


def _process_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted(
        (mod, dep)
        for mod, deps in graph.items()
        if mod not in ENTRY_POINTS
        for dep in deps & PROCESS_MODULES
    )


def test_process_modules_are_imported_by_the_entry_points_only() -> None:
    bad = _process_imports(_graph())
    assert bad == [], f"imports from a process module (move the shared code to a library): {bad}"


def test_the_process_rule_names_what_the_issue_saw() -> None:
    """The rule fails on the leak issue 10 saw (the API's live state importing from the recorder
    process module) and on one process importing another's module; the entry points may."""
    graph = {
        "vcmrig.api.live": {"vcmrig.recorder.recorder", "vcmrig.runtime.messages"},
        "vcmrig.rerun_logger": {"vcmrig.api.main"},
        "vcmrig.api.cli": {"vcmrig.recorder.recorder", "vcmrig.api.main"},
    }
    assert _process_imports(graph) == [
        ("vcmrig.api.live", "vcmrig.recorder.recorder"),
        ("vcmrig.rerun_logger", "vcmrig.api.main"),
    ]


def test_every_process_module_is_listed() -> None:
    """A module that sets a process up (``setup_process``) or opens its own Zenoh session is a
    process module: the list above cannot miss a new one."""
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    found = set()
    for name, path in files.items():
        if name in _SHELL_LIBRARY:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Call):
                fn = node.func
                called = fn.id if isinstance(fn, ast.Name) else getattr(fn, "attr", "")
                if called in ("setup_process", "open_session", "open"):
                    if called == "open" and not (
                        isinstance(fn, ast.Attribute)
                        and isinstance(fn.value, ast.Name)
                        and fn.value.id == "zenoh"
                    ):
                        continue
                    found.add(name)
    unlisted = sorted(found - PROCESS_MODULES - ENTRY_POINTS)
    assert unlisted == [], f"process modules missing from PROCESS_MODULES: {unlisted}"
    assert not PROCESS_MODULES - set(files), sorted(PROCESS_MODULES - set(files))


def test_only_the_offline_tools_import_the_simulate_tool() -> None:
    """``vcmrig simulate`` is an offline tool: the runtime takes a scenario's schedule from
    ``vcmrig.schedule`` and the offer rule from ``vcmrig.core.sim``, never from it."""
    graph = _graph()
    importers = sorted(mod for mod, deps in graph.items() if "vcmrig.simulate" in deps)
    assert importers == ["vcmrig.cli", "vcmrig.paper"]


def test_the_checker_sees_lazy_imports_and_ignores_type_checking(tmp_path: Path) -> None:
    src = tmp_path / "mod.py"
    src.write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import vcmrig.api\n"
        "def f():\n    from vcmrig import settings\n"
    )
    got = _imports(src, "vcmrig.mod")
    assert "vcmrig.settings" in got and "vcmrig.api" not in got
