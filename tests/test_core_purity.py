"""The numerical core must stay pure: numpy only; no transport, web framework, clock or I/O."""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import vcmrig.core

CORE_DIR = Path(vcmrig.core.__file__).parent
FORBIDDEN = {
    "zenoh",
    "fastapi",
    "uvicorn",
    "msgspec",
    "pydantic",
    "rerun",
    "time",
    "os",
    "socket",
    "subprocess",
    "threading",
    "asyncio",
    "random",
    "datetime",
    "sqlite3",
    "pathlib",
    "scipy",
    "vcmrig.runtime",
    "vcmrig.api",
    "vcmrig.settings",
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_core_modules_import_nothing_forbidden() -> None:
    files = sorted(CORE_DIR.glob("*.py"))
    assert files, "core package has no modules"
    offenders = {}
    for path in files:
        bad = {
            name
            for name in _imports(path)
            if any(name == f or name.startswith(f + ".") for f in FORBIDDEN)
        }
        if bad:
            offenders[path.name] = sorted(bad)
    assert offenders == {}, f"core modules import forbidden packages: {offenders}"


def test_importing_core_loads_no_transport_at_runtime() -> None:
    """Import every core module in a fresh interpreter and check sys.modules afterwards."""
    mods = [f"vcmrig.core.{m.name}" for m in pkgutil.iter_modules([str(CORE_DIR)])]
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        "bad = sorted(n for n in sys.modules if n.split('.')[0] in "
        "{'zenoh', 'fastapi', 'uvicorn', 'msgspec', 'rerun', 'pydantic', 'scipy'})\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "", f"importing the core pulled in: {out.stdout.strip()}"


def test_purity_check_detects_a_forbidden_import(tmp_path: Path) -> None:
    """The checker itself must be able to fail."""
    bad = tmp_path / "bad.py"
    bad.write_text("import zenoh\nfrom fastapi import FastAPI\n")
    assert {"zenoh", "fastapi"} <= _imports(bad)
