"""The README's layout section ("What is where") matches the tree, both ways.

- every path the section names exists: an entry of the tree drawing (``core/``, ``model.py``, or
  ``simulate.py, identify.py, ...`` on one line) under its parent directory, and every file or
  directory its descriptions name (``keys.py`` of ``runtime/``, ``routes/<resource>.py`` as a
  glob, ``config/vcmrig.toml`` from the top of the checkout);
- every top-level module and package of ``services/vcmrig`` and every module of the core (its
  sub-packages' modules included: ``core/control/pid.py``) is named somewhere in the section, so
  a new one cannot be added without saying what it is.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "services" / "vcmrig"

#: a file or directory name as the section writes it: ``core/``, ``model.py``, ``PROTOCOL.md``,
#: ``routes/<resource>.py`` (``<...>`` stands for any name), ``config/scenarios/*.toml``
_NAME = r"[\w.*<>-]+(?:/[\w.*<>-]+)*/?"
_PATHLIKE = re.compile(rf"(?<![\w/.<>*-])({_NAME})")
_SUFFIXES = (".py", ".md", ".toml", ".json5", ".mjs", ".js", ".json")


@dataclass(frozen=True)
class Entry:
    parent: Path  # the directory the tree drawing puts it in
    names: tuple[str, ...]  # the names on its line (several for "a.py, b.py, c.py  text")
    text: str  # its description, continuation lines included


def _section() -> str:
    readme = (ROOT / "README.md").read_text()
    m = re.search(r"^## What is where\n+```\n(.*?)^```", readme, re.S | re.M)
    assert m, "README.md has no '## What is where' section with a tree drawing"
    return m.group(1)


def _is_path(token: str) -> bool:
    token = token.rstrip(",;:.)")
    return token.endswith("/") or token.endswith(_SUFFIXES)


def parse_tree(block: str) -> list[Entry]:
    """Entries of the drawing: two spaces of indent per level; a line indented deeper than one
    level below the entry above it continues that entry's description."""
    entries: list[Entry] = []
    indents: list[int] = []
    stack: list[tuple[int, Path]] = []  # (indent, path) of the open directories
    for line in block.splitlines():
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip(" "))
        if entries and indent > indents[-1] + 2:
            e = entries[-1]
            entries[-1] = Entry(e.parent, e.names, f"{e.text} {line.strip()}")
            continue
        m = re.match(rf"((?:{_NAME})(?:, *{_NAME})*)(?: +(.*))?$", line.strip())
        assert m, f"not a tree entry: {line!r}"
        names = tuple(n.strip() for n in m.group(1).split(","))
        while stack and stack[-1][0] >= indent:
            stack.pop()
        parent = stack[-1][1] if stack else ROOT
        entries.append(Entry(parent, names, m.group(2) or ""))
        indents.append(indent)
        if names[0].endswith("/"):
            stack.append((indent, parent / names[0].rstrip("/")))
    return entries


def _exists(base: Path, name: str) -> bool:
    name = name.rstrip("/")
    pattern = re.sub(r"<[^>]*>", "*", name)
    if "*" in pattern:
        return any(base.glob(pattern))
    return (base / name).exists()


def _missing(entries: list[Entry]) -> list[str]:
    missing = []
    for e in entries:
        parent = e.parent
        for name in e.names:
            if not _exists(parent, name):
                missing.append(f"{(parent / name).relative_to(ROOT)} (a tree entry)")
        here = parent / e.names[0] if e.names[0].endswith("/") else parent
        for raw in _PATHLIKE.findall(e.text):
            token = raw.rstrip(",;:.)")
            if not _is_path(token):
                continue
            first = token.split("/", 1)[0]
            base = ROOT if "/" in token and (ROOT / first).exists() else here
            if not _exists(base, token):
                missing.append(f"{token} (named by the description of {e.names[0]})")
    return missing


def test_every_path_the_layout_names_exists() -> None:
    entries = parse_tree(_section())
    assert len(entries) > 20, "the layout parser read too little of the section"
    assert _missing(entries) == []


def test_every_package_module_is_named_in_the_layout() -> None:
    named = {
        seg
        for token in _PATHLIKE.findall(_section())
        if "/" in token or _is_path(token)
        for seg in token.rstrip(",;:.)").split("/")
    }
    skip = {"__init__.py", "__main__.py", "py.typed", "__pycache__"}
    core = PKG / "core"
    core_packages = [core, *(d for d in core.rglob("*") if d.is_dir() and d.name not in skip)]
    modules = [*PKG.iterdir(), *(p for d in core_packages for p in d.iterdir())]
    unnamed = sorted(
        str(p.relative_to(PKG))
        for p in modules
        if p.name not in skip
        and not p.name.endswith(".egg-info")
        and (p.suffix == ".py" or p.is_dir())
        and p.name not in named
    )
    assert unnamed == [], f"modules the README's 'What is where' does not name: {unnamed}"


def test_the_checker_finds_a_missing_path(tmp_path: Path) -> None:
    block = (
        "services/vcmrig/\n"
        "  core/          pure numerics (tests/test_core_purity.py)\n"
        "    model.py       ZOH maps\n"
        "    nothere.py     gone\n"
        "  runtime/       shells: keys.py, nokey.py,\n"
        "                 rig.py\n"
        "docs/            PROTOCOL.md, NOPE.md\n"
    )
    got = _missing(parse_tree(block))
    assert got == [
        "services/vcmrig/core/nothere.py (a tree entry)",
        "nokey.py (named by the description of runtime/)",
        "NOPE.md (named by the description of docs/)",
    ]


@pytest.mark.parametrize("token", ["routes/<resource>.py", "config/scenarios/*.toml"])
def test_globs_are_matched(token: str) -> None:
    base = PKG / "api" if token.startswith("routes") else ROOT
    assert _exists(base, token)
