"""Named configurations in SQLite: immutable versions ``(name, version)`` with their contents.

One file (``<recorder.data_dir>/<api.configurations_db>``, default ``data/configurations.sqlite``)
written by the API and by ``vcmrig config`` (short ``BEGIN IMMEDIATE`` transactions, so both may
write); the recorder's database keeps the contents each recorded move ran with, by hash.

``configurations``
    ``name``, ``version`` (1, 2, ...: saving an existing name adds the next version), ``hash``
    (sha256 of the canonical JSON), ``contents`` (that JSON), ``created_at`` [Unix s], ``note``,
    ``origin`` (where the contents came from: ``live:<rig>``, ``contents``, ``<ref> + set``).
    A trigger refuses every UPDATE: versions are immutable.

Schema version 1 (``meta.schema_version``); a file of a newer schema is refused.
"""

from __future__ import annotations

import json
import re
import sqlite3
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from vcmrig.configuration.contents import (
    ConfigError,
    canonical_json,
    check_name,
    content_hash,
    normalize,
)

SCHEMA_VERSION: Final = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS configurations (
    name       TEXT NOT NULL,
    version    INTEGER NOT NULL,
    hash       TEXT NOT NULL,
    contents   TEXT NOT NULL,
    created_at REAL NOT NULL,
    note       TEXT NOT NULL DEFAULT '',
    origin     TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (name, version)
);
CREATE INDEX IF NOT EXISTS configurations_hash ON configurations(hash);
CREATE TRIGGER IF NOT EXISTS configurations_immutable BEFORE UPDATE ON configurations
BEGIN
    SELECT RAISE(ABORT, 'configuration versions are immutable');
END;
"""
_REF = re.compile(r"^(?P<name>[^@]+?)(?:@(?P<version>\d+|latest))?$")
HASH_PREFIX_MIN: Final = 6


@dataclass(frozen=True)
class Version:
    """One saved version."""

    name: str
    version: int
    hash: str
    contents: dict[str, Any]
    created_at: float
    note: str
    origin: str

    @property
    def label(self) -> str:
        return f"{self.name}@{self.version}"

    def summary(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "version": self.version,
            "hash": self.hash,
            "created_at": self.created_at,
            "note": self.note,
            "origin": self.origin,
        }


@dataclass(frozen=True)
class Ref:
    """A reference to configuration contents: a saved ``name[@version]`` (``version`` None =
    latest), the live ``current`` stack, or ``hash:<hex>`` (a saved version or a recorded
    move's configuration)."""

    kind: str  # saved | current | hash
    name: str = ""
    version: int | None = None
    hash: str = ""

    @classmethod
    def parse(cls, text: str) -> Ref:
        t = text.strip()
        if t == "current":
            return cls("current")
        if t.startswith("hash:"):
            h = t[5:].lower()
            if len(h) < HASH_PREFIX_MIN or len(h) > 64 or not re.fullmatch(r"[0-9a-f]+", h):
                raise ConfigError(
                    f"invalid reference {text!r}: hash:<hex> needs {HASH_PREFIX_MIN}-64 hex digits"
                )
            return cls("hash", hash=h)
        m = _REF.match(t)
        if m is None:
            raise ConfigError(
                f"invalid reference {text!r}: use NAME, NAME@VERSION, current or hash:HEX"
            )
        name = check_name(m.group("name"))
        v = m.group("version")
        return cls("saved", name=name, version=None if v in (None, "latest") else int(v))

    def __str__(self) -> str:
        if self.kind == "saved":
            return self.name if self.version is None else f"{self.name}@{self.version}"
        return "current" if self.kind == "current" else f"hash:{self.hash}"


def _row(r: sqlite3.Row) -> Version:
    return Version(
        name=str(r["name"]),
        version=int(r["version"]),
        hash=str(r["hash"]),
        contents=json.loads(r["contents"]),
        created_at=float(r["created_at"]),
        note=str(r["note"]),
        origin=str(r["origin"]),
    )


class ConfigStore:
    """The named configurations of one file. ``create=False``: a missing file reads as empty
    (nothing is created by a read)."""

    def __init__(self, path: str | Path, *, create: bool = True, timeout: float = 5.0) -> None:
        self.path = Path(path)
        self._conn: sqlite3.Connection | None = None
        if not create and not self.path.exists():
            return
        try:
            if create:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            conn = sqlite3.connect(str(self.path), timeout=timeout, check_same_thread=False)
            conn.row_factory = sqlite3.Row
            conn.execute("PRAGMA journal_mode=WAL")
            conn.executescript(_SCHEMA)
            row = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
            if row is None:
                conn.execute(
                    "INSERT OR IGNORE INTO meta(key, value) VALUES ('schema_version', ?)",
                    (str(SCHEMA_VERSION),),
                )
            elif int(row[0]) != SCHEMA_VERSION:
                raise ConfigError(
                    f"{self.path}: configuration store schema {row[0]}, this vcmrig reads "
                    f"{SCHEMA_VERSION}",
                    status=500,
                )
            conn.commit()
        except sqlite3.Error as exc:
            raise ConfigError(f"{self.path}: {exc}", status=500) from exc
        self._conn = conn

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> ConfigStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _rows(self, sql: str, args: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        if self._conn is None:
            return []
        return list(self._conn.execute(sql, args).fetchall())

    # ------------------------------------------------------------------ writes
    def save(
        self,
        name: str,
        contents: dict[str, Any],
        *,
        note: str = "",
        origin: str = "",
        period: float | None = None,
    ) -> Version:
        """Store ``contents`` (validated) as the next version of ``name``."""
        check_name(name)
        doc = normalize(contents, period)
        if self._conn is None:
            raise ConfigError(f"{self.path}: the store was opened read-only", status=500)
        h = content_hash(doc)
        now = time.time()
        conn = self._conn
        try:
            conn.execute("BEGIN IMMEDIATE")
            row = conn.execute(
                "SELECT COALESCE(MAX(version), 0) FROM configurations WHERE name = ?", (name,)
            ).fetchone()
            version = int(row[0]) + 1
            conn.execute(
                "INSERT INTO configurations(name, version, hash, contents, created_at, note,"
                " origin) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (name, version, h, canonical_json(doc), now, note, origin),
            )
            conn.commit()
        except sqlite3.Error as exc:
            conn.rollback()
            raise ConfigError(f"{self.path}: {exc}", status=500) from exc
        return Version(name, version, h, doc, now, note, origin)

    # ------------------------------------------------------------------ reads
    def names(self) -> list[dict[str, Any]]:
        """Every name with its latest version (newest first)."""
        rows = self._rows(
            "SELECT c.*, n.versions FROM configurations c JOIN ("
            " SELECT name, MAX(version) AS latest, COUNT(*) AS versions"
            " FROM configurations GROUP BY name) n"
            " ON c.name = n.name AND c.version = n.latest ORDER BY c.created_at DESC"
        )
        return [{**_row(r).summary(), "versions": int(r["versions"])} for r in rows]

    def versions(self, name: str) -> list[Version]:
        rows = self._rows(
            "SELECT * FROM configurations WHERE name = ? ORDER BY version", (check_name(name),)
        )
        return [_row(r) for r in rows]

    def get(self, name: str, version: int | None = None) -> Version:
        """A saved version (``None``: the latest); ConfigError 404 when there is none."""
        check_name(name)
        if version is None:
            rows = self._rows(
                "SELECT * FROM configurations WHERE name = ? ORDER BY version DESC LIMIT 1",
                (name,),
            )
        else:
            rows = self._rows(
                "SELECT * FROM configurations WHERE name = ? AND version = ?", (name, version)
            )
        if rows:
            return _row(rows[0])
        known = self._rows("SELECT MAX(version) FROM configurations WHERE name = ?", (name,))
        latest = known[0][0] if known else None
        if latest is None:
            raise ConfigError(f"no configuration named {name!r}", status=404)
        raise ConfigError(
            f"configuration {name!r} has no version {version} (versions 1..{latest})", status=404
        )

    def by_hash(self, prefix: str) -> list[Version]:
        """Saved versions whose hash starts with ``prefix`` (oldest first)."""
        rows = self._rows(
            "SELECT * FROM configurations WHERE hash GLOB ? ORDER BY created_at",
            (prefix.lower() + "*",),
        )
        return [_row(r) for r in rows]

    def labels(self, hashes: set[str]) -> dict[str, list[str]]:
        """``{hash: ["name@version", ...]}`` of the saved versions with one of ``hashes``."""
        out: dict[str, list[str]] = {}
        items = sorted(h for h in hashes if h)
        for i in range(0, len(items), 500):
            chunk = items[i : i + 500]
            marks = ",".join("?" * len(chunk))
            for r in self._rows(
                f"SELECT name, version, hash FROM configurations WHERE hash IN ({marks})"
                " ORDER BY created_at",
                tuple(chunk),
            ):
                out.setdefault(str(r["hash"]), []).append(f"{r['name']}@{r['version']}")
        return out


@dataclass(frozen=True)
class Resolved:
    """The contents a :class:`Ref` names, with its hash and the saved versions having it."""

    ref: str
    hash: str
    contents: dict[str, Any]
    labels: list[str]
    version: Version | None = None  # the saved version, for a saved reference


def resolve(
    store: ConfigStore,
    ref: Ref,
    *,
    live: Callable[[], dict[str, Any]] | None = None,
    recorded: Callable[[str], list[tuple[str, dict[str, Any]]]] | None = None,
) -> Resolved:
    """What ``ref`` names: a saved version, the live stack (``live()`` reads it back) or a hash
    (prefix) among the saved versions and the configurations recorded moves ran with
    (``recorded(prefix)``). ConfigError 404 when nothing matches, 422 when a prefix is ambiguous."""
    version: Version | None = None
    if ref.kind == "saved":
        version = store.get(ref.name, ref.version)
        doc, h = version.contents, version.hash
    elif ref.kind == "current":
        if live is None:
            raise ConfigError("'current' needs the running stack", status=422)
        doc = live()
        h = content_hash(doc)
    else:
        found: dict[str, dict[str, Any]] = {v.hash: v.contents for v in store.by_hash(ref.hash)}
        for rh, contents in recorded(ref.hash) if recorded is not None else []:
            found.setdefault(rh, contents)
        if not found:
            raise ConfigError(f"no saved or recorded configuration has hash {ref.hash}*", 404)
        if len(found) > 1:
            raise ConfigError(
                f"hash prefix {ref.hash} is ambiguous: {', '.join(sorted(found))}", status=422
            )
        h, doc = next(iter(found.items()))
    labels = store.labels({h}).get(h, [])
    return Resolved(str(ref), h, doc, labels, version)


def store_path(settings: Any) -> Path:
    """``api.configurations_db`` relative to ``recorder.data_dir`` unless absolute."""
    from vcmrig.recorder.store import default_db_path

    return default_db_path(settings.data_dir(), settings.api.configurations_db)
