"""The numerical core must stay pure: numpy only; no transport, web framework, clock or I/O.

An allow-list (a new import has to be argued for here, not discovered by a deny-list): a module
anywhere under ``vcmrig/core/`` (sub-packages included) may import

- ``numpy`` and its computational sub-modules listed in :data:`NUMPY`;
- the standard-library modules in :data:`STDLIB`, each of which only computes or declares types;
- ``vcmrig.core`` and its modules (relative imports are resolved first, so ``from .. import x``
  cannot leave the core).

Not allowed, on purpose (among everything else):

- ``warnings``: global, mutable filter state and output to stderr; the core reports soft
  problems in its return values (``PIDDesign.warnings``, ``ModelEstimate.reason``);
- ``random``, ``numpy.random`` as an import: randomness is a ``numpy.random.Generator`` passed in
  by the caller (``np.random.default_rng(seed)`` with an explicit seed is used as an attribute);
- ``time``, ``datetime``, ``os``, ``sys``, ``pathlib``, ``io``, ``logging``, ``threading``,
  ``importlib``, ``pickle``: clock, files, process state, logging, dynamic imports;
- ``scipy`` and every service package (zenoh, fastapi, msgspec, pydantic, rerun) and the rest of
  ``vcmrig``.

The built-ins that do I/O or run code (``open``, ``print``, ``input``, ``exec``, ``eval``,
``compile``, ``__import__``, ``breakpoint``) are not called either.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import vcmrig.core

CORE_DIR = Path(vcmrig.core.__file__).parent
CORE = "vcmrig.core"

#: numpy itself and the sub-modules that only compute (typing: annotations only)
NUMPY = frozenset({"numpy", "numpy.typing", "numpy.linalg", "numpy.fft", "numpy.polynomial"})

#: the standard library the core may use, and why each is pure
STDLIB: dict[str, str] = {
    "__future__": "compiler directives (postponed annotations)",
    "math": "floating-point functions",
    "cmath": "complex floating-point functions",
    "dataclasses": "class declarations (records of parameters and results)",
    "typing": "annotations (Literal, NamedTuple, Protocol, Final)",
    "abc": "abstract base classes (the profile interface)",
    "enum": "enumerations",
    "types": "MappingProxyType: a read-only view of the bounds table",
    "collections": "containers (deque of the move queue, OrderedDict)",
    "collections.abc": "container interfaces for annotations (Sequence, Callable, Mapping)",
    "functools": "pure higher-order helpers (cache, reduce, partial)",
    "itertools": "iteration helpers",
    "operator": "operators as functions",
    "struct": "packs floats into bytes (the simulation's sample columns: half the cost of asarray)",
}

#: built-ins that do I/O or execute code
FORBIDDEN_CALLS = frozenset(
    {"open", "print", "input", "exec", "eval", "compile", "__import__", "breakpoint"}
)

#: imported at run time, these would mean the core pulled a service in (sys.modules check)
SERVICE_PACKAGES = frozenset(
    {"zenoh", "fastapi", "uvicorn", "msgspec", "rerun", "pydantic", "scipy", "sqlite3"}
)


def _module_name(path: Path, root: Path = CORE_DIR, package: str = CORE) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([package, *parts])


def _imports(path: Path, name: str = "") -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved against
    ``name``, the module's dotted name; nested and function-level imports included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".") if package else []
                up = parts[: len(parts) - node.level + 1] if node.level <= len(parts) else []
                base = ".".join([*up, base] if base else up) or "<outside the package>"
            names.add(base)
    return names


def _allowed(name: str) -> bool:
    return name in NUMPY or name in STDLIB or name == CORE or name.startswith(CORE + ".")


def _forbidden_calls(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    return {
        node.func.id
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id in FORBIDDEN_CALLS
    }


def _core_files() -> list[Path]:
    return sorted(CORE_DIR.rglob("*.py"))


def test_the_core_has_sub_packages_and_the_walk_sees_them() -> None:
    files = _core_files()
    assert files, "core package has no modules"
    names = {_module_name(p) for p in files}
    assert {"vcmrig.core.model", "vcmrig.core.control", "vcmrig.core.control.pid"} <= names


def test_core_modules_import_only_the_allow_list() -> None:
    offenders = {}
    for path in _core_files():
        bad = sorted(n for n in _imports(path, _module_name(path)) if not _allowed(n))
        if bad:
            offenders[str(path.relative_to(CORE_DIR))] = bad
    assert offenders == {}, f"core modules import outside the allow-list: {offenders}"


def test_core_modules_call_no_io_or_exec_builtins() -> None:
    offenders = {
        str(p.relative_to(CORE_DIR)): sorted(bad)
        for p in _core_files()
        if (bad := _forbidden_calls(p))
    }
    assert offenders == {}, f"core modules call I/O or exec built-ins: {offenders}"


def test_the_core_does_not_import_zenoh() -> None:
    """The one rule the architecture is built on, spelled out (the allow-list implies it)."""
    importers = sorted(
        str(p.relative_to(CORE_DIR))
        for p in _core_files()
        if any(n == "zenoh" or n.startswith("zenoh.") for n in _imports(p, _module_name(p)))
    )
    assert importers == []
    assert not _allowed("zenoh") and not _allowed("zenoh.session")


def test_importing_core_loads_no_transport_at_runtime() -> None:
    """Import every core module (sub-packages included) in a fresh interpreter and check
    sys.modules afterwards: nothing of the services came in indirectly."""
    mods = sorted(_module_name(p) for p in _core_files())
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        f"bad = sorted(n for n in sys.modules if n.split('.')[0] in {sorted(SERVICE_PACKAGES)!r})\n"
        "bad += sorted(n for n in sys.modules if n.startswith('vcmrig.') and "
        "not (n == 'vcmrig.core' or n.startswith('vcmrig.core.')))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "", f"importing the core pulled in: {out.stdout.strip()}"


def test_purity_check_detects_a_forbidden_import(tmp_path: Path) -> None:
    """The checker itself must be able to fail: services, clock, files, warnings, a relative
    import out of the core, a sub-module of numpy that is not listed, an exec."""
    bad = tmp_path / "bad.py"
    bad.write_text(
        "import zenoh\nfrom fastapi import FastAPI\nimport time\nimport os.path\n"
        "import warnings\nfrom .. import settings\nfrom ..api import main\n"
        "import numpy.random\nfrom vcmrig import runtime\n"
        "def f():\n    import sqlite3\n    exec('1')\n    return open('x')\n"
    )
    got = _imports(bad, "vcmrig.core.bad")
    assert {"zenoh", "fastapi", "time", "os.path", "warnings", "sqlite3"} <= got
    assert {"vcmrig", "vcmrig.api", "numpy.random"} <= got  # the relative imports resolved
    assert not any(_allowed(n) for n in got)
    assert _forbidden_calls(bad) == {"exec", "open"}


def test_purity_check_accepts_the_allowed_imports(tmp_path: Path) -> None:
    good = tmp_path / "good.py"
    good.write_text(
        "from __future__ import annotations\nimport math\nimport numpy as np\n"
        "import numpy.typing as npt\nfrom collections.abc import Sequence\n"
        "from vcmrig.core.model import zoh_theta\nfrom . import pid\nfrom ..bounds import BOUNDS\n"
    )
    got = _imports(good, "vcmrig.core.control.good")
    assert {"vcmrig.core.control", "vcmrig.core.bounds"} <= got
    assert all(_allowed(n) for n in got), sorted(n for n in got if not _allowed(n))


def test_the_allow_list_rejects_everything_the_old_deny_list_named() -> None:
    """The deny-list this test used to be: every name on it is still refused."""
    old_deny = [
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
    ]
    assert [n for n in old_deny if _allowed(n) or _allowed(n + ".sub")] == []
