"""SQLite storage of recorded moves: schema, the single writer (WAL mode) and read-only readers.

One database file (``<data_dir>/vcmrig.sqlite`` by default) holds

``moves``
    One row per move: request, state (``queued`` | ``running`` | ``done`` | ``aborted`` |
    ``failed``), sample indices of its life cycle, recording status (``pending`` |
    ``recording`` | ``complete`` | ``incomplete`` | ``not_recorded``: terminal, the move never
    ran while a recorder watched, e.g. cleared from the queue), detected gaps, per-stream sample
    counts and metrics (JSON). Every move ends ``done``, ``aborted`` or ``failed`` with a reason.
``samples``
    Every sample of every stream recorded for a move, keyed by ``(move_id, stream, k)``. ``data`` is
    the message as a self-describing msgpack map (field name -> value), so old recordings stay
    readable when message schemas grow.
``events``
    Move life-cycle and rig events (``move_id`` may be NULL for rig-wide events).
``params_history``
    Decimated estimator parameter history outside moves (for ``GET /api/params/history``).
``configs``
    The configurations moves ran with (gains, compensation, default profile, estimator settings
    as read back from the controller and the estimator, :mod:`vcmrig.configuration.contents`),
    once per content hash; ``moves.config_hash`` names the one of each move (NULL: unknown).

Every row names its rig (``rig_id``: moves, events, parameter history), so one recorder records a
fleet. Schema version 2 added ``rig_id`` to ``events`` and ``params_history``; a version-1 file
is migrated when the recorder opens it (old rows get the rig of their move, or the one rig the
file has moves of) and stays readable by readers before that. Schema version 3 added
``moves.config_hash`` and ``configs`` (moves recorded before have no configuration: NULL).

Exactly one process (the recorder) writes; the API and exporters open the file read-only
(``mode=ro`` URI), which WAL mode allows while the writer is active.
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

SCHEMA_VERSION = 3

MOVE_STATES = ("queued", "running", "done", "aborted", "failed")
FINAL_STATES = frozenset({"done", "aborted", "failed"})
RECORDING_STATES = ("pending", "recording", "complete", "incomplete", "not_recorded")
OPEN_STATES = frozenset({"queued", "running"})
OUTCOME_UNKNOWN = "recorder restarted: outcome unknown"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS moves (
    seq               INTEGER PRIMARY KEY AUTOINCREMENT,
    id                TEXT NOT NULL UNIQUE,
    rig_id            TEXT NOT NULL,
    created_at        REAL NOT NULL,
    updated_at        REAL NOT NULL,
    state             TEXT NOT NULL,
    request           TEXT NOT NULL DEFAULT '{}',
    period            REAL,
    k_queued          INTEGER,
    k_start           INTEGER,
    k_end             INTEGER,
    rec_k_first       INTEGER,
    rec_k_last        INTEGER,
    recording         TEXT NOT NULL DEFAULT 'pending',
    incomplete_reason TEXT,
    gaps              TEXT NOT NULL DEFAULT '[]',
    counts            TEXT NOT NULL DEFAULT '{}',
    metrics           TEXT,
    reason            TEXT,
    tags              TEXT NOT NULL DEFAULT '{}',
    config_hash       TEXT
);
CREATE INDEX IF NOT EXISTS moves_state ON moves(state);
CREATE TABLE IF NOT EXISTS samples (
    move_id TEXT NOT NULL,
    stream  TEXT NOT NULL,
    k       INTEGER NOT NULL,
    data    BLOB NOT NULL,
    PRIMARY KEY (move_id, stream, k)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS events (
    id       INTEGER PRIMARY KEY AUTOINCREMENT,
    move_id  TEXT,
    k        INTEGER,
    wall     REAL NOT NULL,
    kind     TEXT NOT NULL,
    data     TEXT NOT NULL DEFAULT '{}',
    rig_id   TEXT
);
CREATE INDEX IF NOT EXISTS events_move ON events(move_id);
CREATE TABLE IF NOT EXISTS params_history (
    rig_id    TEXT NOT NULL DEFAULT '',
    estimator TEXT NOT NULL,
    k         INTEGER NOT NULL,
    wall      REAL NOT NULL,
    data      BLOB NOT NULL,
    PRIMARY KEY (rig_id, estimator, k)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS configs (
    hash       TEXT PRIMARY KEY,
    contents   TEXT NOT NULL,
    first_seen REAL NOT NULL,
    rig_id     TEXT
);
"""
_INDEXES = """
CREATE INDEX IF NOT EXISTS moves_rig ON moves(rig_id, seq);
CREATE INDEX IF NOT EXISTS events_rig ON events(rig_id, id);
CREATE INDEX IF NOT EXISTS moves_config ON moves(config_hash, seq);
"""


def _columns(conn: sqlite3.Connection, table: str) -> set[str]:
    return {str(r[1]) for r in conn.execute(f"PRAGMA table_info({table})").fetchall()}


def _migrate_v1(conn: sqlite3.Connection) -> None:
    """Schema 1 -> 2: ``rig_id`` in ``events`` (the rig of the event's move) and in
    ``params_history`` (primary key ``(rig_id, estimator, k)``; old rows get the one rig the file
    has moves of, else '')."""
    rigs = [r[0] for r in conn.execute("SELECT DISTINCT rig_id FROM moves").fetchall()]
    only = rigs[0] if len(rigs) == 1 else ""
    if "rig_id" not in _columns(conn, "events"):
        conn.execute("ALTER TABLE events ADD COLUMN rig_id TEXT")
        conn.execute(
            "UPDATE events SET rig_id = COALESCE("
            "(SELECT rig_id FROM moves WHERE moves.id = events.move_id), NULLIF(?, ''))",
            (only,),
        )
    if "rig_id" not in _columns(conn, "params_history"):
        conn.execute("ALTER TABLE params_history RENAME TO params_history_v1")
        conn.executescript(_SCHEMA)  # the new params_history
        conn.execute(
            "INSERT INTO params_history(rig_id, estimator, k, wall, data)"
            " SELECT ?, estimator, k, wall, data FROM params_history_v1",
            (only,),
        )
        conn.execute("DROP TABLE params_history_v1")
    conn.execute("UPDATE meta SET value = '2' WHERE key = 'schema_version'")


def _migrate_v2(conn: sqlite3.Connection) -> None:
    """Schema 2 -> 3: ``moves.config_hash`` (NULL for the moves recorded before: their
    configuration is unknown) and the ``configs`` table (created by the schema script)."""
    if "config_hash" not in _columns(conn, "moves"):
        conn.execute("ALTER TABLE moves ADD COLUMN config_hash TEXT")
    conn.execute("UPDATE meta SET value = '3' WHERE key = 'schema_version'")


#: schema version -> the step to the next one (applied in order up to SCHEMA_VERSION)
_MIGRATIONS = {1: _migrate_v1, 2: _migrate_v2}


_MOVE_COLUMNS = (
    "seq",
    "id",
    "rig_id",
    "created_at",
    "updated_at",
    "state",
    "request",
    "period",
    "k_queued",
    "k_start",
    "k_end",
    "rec_k_first",
    "rec_k_last",
    "recording",
    "incomplete_reason",
    "gaps",
    "counts",
    "metrics",
    "reason",
    "tags",
    "config_hash",
)
_JSON_COLUMNS = frozenset({"request", "gaps", "counts", "metrics", "tags"})
_UPDATABLE = frozenset(_MOVE_COLUMNS) - {"seq", "id", "created_at"}

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder()


class StoreError(RuntimeError):
    """The database cannot be opened or has an unexpected schema."""


def encode_sample(data: Mapping[str, Any]) -> bytes:
    """Encode one sample (a mapping of builtins) as msgpack."""
    return _encoder.encode(data)


def decode_sample(blob: bytes) -> dict[str, Any]:
    """Decode a stored sample back to a dict."""
    out = _decoder.decode(blob)
    if not isinstance(out, dict):
        raise StoreError("stored sample is not a map")
    return out


def _json_dump(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False, default=_json_default)


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def sanitize_json(value: Any) -> Any:
    """Replace non-finite floats by ``None`` recursively (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): sanitize_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [sanitize_json(v) for v in value]
    return value


@dataclass(frozen=True)
class Gap:
    """``n`` missing samples of one stream between ``k_from`` and ``k_to`` (inclusive)."""

    stream: str
    k_from: int
    k_to: int
    n: int = -1

    @property
    def count(self) -> int:
        return self.n if self.n >= 0 else self.k_to - self.k_from + 1

    def as_dict(self) -> dict[str, Any]:
        return {"stream": self.stream, "k_from": self.k_from, "k_to": self.k_to, "n": self.count}


def find_gaps(
    stream: str, ks: Sequence[int], k_first: int, k_last: int, step: int = 1
) -> list[Gap]:
    """Missing samples of a stream that should have one sample every ``step`` indices.

    ``ks`` must be sorted and unique (the primary key guarantees uniqueness). The window is
    ``[k_first, k_last]``; with ``step > 1`` the phase of the first sample is free (any sample
    within ``step`` of ``k_first``).
    """
    if step < 1:
        raise ValueError("step must be >= 1")
    gaps: list[Gap] = []
    expected = k_first
    for k in ks:
        if k < k_first:
            continue
        if k > k_last:
            break
        if k - expected >= step or (step == 1 and k > expected):
            n = k - expected if step == 1 else max(1, round((k - expected) / step))
            gaps.append(Gap(stream, expected, k - 1, n))
        expected = k + step
    if expected <= k_last:
        gaps.append(Gap(stream, expected, k_last, (k_last - expected) // step + 1))
    return gaps


@dataclass
class MoveRow:
    """A ``moves`` row with JSON columns decoded."""

    seq: int
    id: str
    rig_id: str
    created_at: float
    updated_at: float
    state: str
    request: dict[str, Any]
    period: float | None
    k_queued: int | None
    k_start: int | None
    k_end: int | None
    rec_k_first: int | None
    rec_k_last: int | None
    recording: str
    incomplete_reason: str | None
    gaps: list[dict[str, Any]]
    counts: dict[str, int]
    metrics: dict[str, Any] | None
    reason: str | None
    tags: dict[str, Any] = field(default_factory=dict)
    config_hash: str | None = None  # the configuration it ran with (``configs``); None: unknown

    @classmethod
    def from_sql(cls, row: sqlite3.Row) -> MoveRow:
        values: dict[str, Any] = {}
        present = set(row.keys())  # a file not migrated yet has fewer columns
        for name in _MOVE_COLUMNS:
            if name not in present:
                continue
            value = row[name]
            if name in _JSON_COLUMNS and value is not None:
                value = json.loads(value)
            if name == "request" and isinstance(value, dict):
                value = current_request_keys(value)
            values[name] = value
        return cls(**values)

    def as_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in _MOVE_COLUMNS}


#: request keys of rows recorded before one spelling held across layers (the v1 move request's
#: ``vmax``/``amax``/``jmax``, the profile once stored as ``kind``) -> today's key
_OLD_REQUEST_KEYS = {"vmax": "v_max", "amax": "a_max", "jmax": "j_max", "kind": "profile"}


def current_request_keys(request: Mapping[str, Any]) -> dict[str, Any]:
    """A stored move request with today's keys (``v_max``, ``a_max``, ``j_max``, ``profile``):
    the one read-time mapping of old rows (they are not rewritten; a reader may open a file
    read-only). A row holding both spellings keeps today's value."""
    out: dict[str, Any] = {}
    for key, value in request.items():
        new = _OLD_REQUEST_KEYS.get(key, key)
        if new != key and new in request:
            continue
        out[new] = value
    return out


def _connect(path: Path, *, readonly: bool, timeout: float) -> sqlite3.Connection:
    if readonly:
        uri = f"{path.resolve().as_uri()}?mode=ro"
        conn = sqlite3.connect(uri, uri=True, timeout=timeout, check_same_thread=False)
    else:
        conn = sqlite3.connect(str(path), timeout=timeout, check_same_thread=False)
    conn.row_factory = sqlite3.Row
    return conn


class _Base:
    _conn: sqlite3.Connection
    path: Path
    _rig_cols: dict[str, bool] | None = None
    _col_cache: dict[tuple[str, str], bool] | None = None

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> _Base:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- queries shared by reader and writer ----
    def get_move(self, move_id: str) -> MoveRow | None:
        row = self._conn.execute("SELECT * FROM moves WHERE id = ?", (move_id,)).fetchone()
        return None if row is None else MoveRow.from_sql(row)

    def list_moves(
        self,
        *,
        limit: int = 50,
        before_seq: int | None = None,
        state: str | None = None,
        rig_id: str | None = None,
        config_hash: str | None = None,
    ) -> list[MoveRow]:
        """Newest first (of ``rig_id``; None: every rig); ``before_seq`` pages backwards;
        ``config_hash``: only moves whose configuration hash starts with it."""
        clauses: list[str] = []
        args: list[Any] = []
        if config_hash is not None:
            if not self._has_column("moves", "config_hash"):
                return []  # a schema-2 file not migrated yet: no move has a configuration
            clauses.append("config_hash GLOB ?")
            args.append(config_hash.lower() + "*")
        if rig_id is not None:
            clauses.append("rig_id = ?")
            args.append(rig_id)
        if before_seq is not None:
            clauses.append("seq < ?")
            args.append(before_seq)
        if state is not None:
            clauses.append("state = ?")
            args.append(state)
        where = f"WHERE {' AND '.join(clauses)}" if clauses else ""
        args.append(limit)
        rows = self._conn.execute(
            f"SELECT * FROM moves {where} ORDER BY seq DESC LIMIT ?", args
        ).fetchall()
        return [MoveRow.from_sql(r) for r in rows]

    def count_moves(
        self, state: str | None = None, rig_id: str | None = None, config_hash: str | None = None
    ) -> int:
        sql = (
            "SELECT COUNT(*) FROM moves WHERE (? IS NULL OR state = ?)"
            " AND (? IS NULL OR rig_id = ?)"
        )
        args: list[Any] = [state, state, rig_id, rig_id]
        if config_hash is not None:
            if not self._has_column("moves", "config_hash"):
                return 0
            sql += " AND config_hash GLOB ?"
            args.append(config_hash.lower() + "*")
        return int(self._conn.execute(sql, args).fetchone()[0])

    # ---- configurations the moves ran with (schema 3) ----
    def get_config(self, config_hash: str) -> dict[str, Any] | None:
        """The contents stored for a full hash (None: unknown hash or a schema-2 file)."""
        if not self._has_column("configs", "hash"):
            return None
        row = self._conn.execute(
            "SELECT contents FROM configs WHERE hash = ?", (config_hash,)
        ).fetchone()
        return None if row is None else dict(json.loads(row[0]))

    def find_configs(self, prefix: str) -> list[tuple[str, dict[str, Any]]]:
        """``(hash, contents)`` of the stored configurations whose hash starts with ``prefix``."""
        if not self._has_column("configs", "hash"):
            return []
        rows = self._conn.execute(
            "SELECT hash, contents FROM configs WHERE hash GLOB ? ORDER BY first_seen",
            (prefix.lower() + "*",),
        ).fetchall()
        return [(str(r[0]), dict(json.loads(r[1]))) for r in rows]

    def config_usage(self, rig_id: str | None = None) -> list[dict[str, Any]]:
        """Every configuration recorded moves (of ``rig_id``; None: every rig) ran with: hash,
        number of moves, first and last move time; newest use first."""
        if not self._has_column("moves", "config_hash"):
            return []
        rows = self._conn.execute(
            "SELECT config_hash, COUNT(*), MIN(created_at), MAX(created_at) FROM moves"
            " WHERE config_hash IS NOT NULL AND (? IS NULL OR rig_id = ?)"
            " GROUP BY config_hash ORDER BY MAX(seq) DESC",
            (rig_id, rig_id),
        ).fetchall()
        return [
            {"hash": str(r[0]), "moves": int(r[1]), "first": float(r[2]), "last": float(r[3])}
            for r in rows
        ]

    def rig_ids(self) -> list[str]:
        """The rigs this file has moves of."""
        rows = self._conn.execute("SELECT DISTINCT rig_id FROM moves ORDER BY rig_id")
        return [str(r[0]) for r in rows]

    def _has_column(self, table: str, column: str) -> bool:
        """False on a file of an older schema not migrated yet (readers cannot migrate it)."""
        if self._col_cache is None:
            self._col_cache = {}
        cache = self._col_cache
        if (table, column) not in cache:
            cache[(table, column)] = column in _columns(self._conn, table)
        return cache[(table, column)]

    def _has_rig_column(self, table: str) -> bool:
        """False on a schema-1 file not migrated yet (read-only readers cannot migrate it)."""
        if self._rig_cols is None:
            self._rig_cols = {}
        cache = self._rig_cols
        if table not in cache:
            cache[table] = "rig_id" in _columns(self._conn, table)
        return cache[table]

    def existing_ids(self, ids: Sequence[str]) -> set[str]:
        """Which of ``ids`` have a row."""
        out: set[str] = set()
        items = list(ids)
        for i in range(0, len(items), 500):
            chunk = items[i : i + 500]
            marks = ",".join("?" * len(chunk))
            rows = self._conn.execute(f"SELECT id FROM moves WHERE id IN ({marks})", chunk)
            out.update(r[0] for r in rows)
        return out

    def streams(self, move_id: str) -> list[str]:
        rows = self._conn.execute(
            "SELECT DISTINCT stream FROM samples WHERE move_id = ? ORDER BY stream", (move_id,)
        ).fetchall()
        return [r[0] for r in rows]

    def sample_ks(self, move_id: str, stream: str) -> list[int]:
        rows = self._conn.execute(
            "SELECT k FROM samples WHERE move_id = ? AND stream = ? ORDER BY k", (move_id, stream)
        ).fetchall()
        return [int(r[0]) for r in rows]

    def iter_samples(self, move_id: str, stream: str) -> Iterator[tuple[int, dict[str, Any]]]:
        cur = self._conn.execute(
            "SELECT k, data FROM samples WHERE move_id = ? AND stream = ? ORDER BY k",
            (move_id, stream),
        )
        for k, blob in cur:
            yield int(k), decode_sample(blob)

    def sample_counts(self, move_id: str) -> dict[str, int]:
        rows = self._conn.execute(
            "SELECT stream, COUNT(*) FROM samples WHERE move_id = ? GROUP BY stream", (move_id,)
        ).fetchall()
        return {r[0]: int(r[1]) for r in rows}

    def events(
        self, move_id: str | None = None, limit: int = 1000, rig_id: str | None = None
    ) -> list[dict[str, Any]]:
        if move_id is None and rig_id is not None and self._has_rig_column("events"):
            rows = self._conn.execute(
                "SELECT * FROM events WHERE rig_id = ? ORDER BY id DESC LIMIT ?", (rig_id, limit)
            ).fetchall()
        elif move_id is None:
            rows = self._conn.execute(
                "SELECT * FROM events ORDER BY id DESC LIMIT ?", (limit,)
            ).fetchall()
        else:
            rows = self._conn.execute(
                "SELECT * FROM events WHERE move_id = ? ORDER BY id LIMIT ?", (move_id, limit)
            ).fetchall()
        return [
            {
                "move_id": r["move_id"],
                "k": r["k"],
                "wall": r["wall"],
                "kind": r["kind"],
                "data": json.loads(r["data"]),
            }
            for r in rows
        ]

    def params_history(
        self,
        estimator: str | None = None,
        *,
        k_from: int | None = None,
        limit: int = 1000,
        rig_id: str | None = None,
    ) -> list[tuple[str, int, float, dict[str, Any]]]:
        """Newest ``limit`` rows (returned oldest first) of the parameter history (of
        ``rig_id``; None: every rig)."""
        clauses: list[str] = []
        args: list[Any] = []
        if rig_id is not None and self._has_rig_column("params_history"):
            clauses.append("rig_id = ?")
            args.append(rig_id)
        if estimator is not None:
            clauses.append("estimator = ?")
            args.append(estimator)
        if k_from is not None:
            clauses.append("k >= ?")
            args.append(k_from)
        where = f"WHERE {' AND '.join(clauses)}" if clauses else ""
        args.append(limit)
        rows = self._conn.execute(
            f"SELECT estimator, k, wall, data FROM params_history {where} ORDER BY k DESC LIMIT ?",
            args,
        ).fetchall()
        out = [(r[0], int(r[1]), float(r[2]), decode_sample(r[3])) for r in rows]
        out.reverse()
        return out


class StoreWriter(_Base):
    """The recorder's connection: creates the schema, WAL mode, batched writes."""

    def __init__(self, path: str | Path, *, timeout: float = 10.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._conn = _connect(self.path, readonly=False, timeout=timeout)
            mode = self._conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StoreError(f"{self.path}: cannot enable WAL mode (got {mode!r})")
            self._conn.execute("PRAGMA synchronous=NORMAL")
            self._conn.execute("PRAGMA foreign_keys=ON")
            self._conn.executescript(_SCHEMA)
            row = self._conn.execute(
                "SELECT value FROM meta WHERE key = 'schema_version'"
            ).fetchone()
            if row is None:
                self._conn.execute(
                    "INSERT INTO meta(key, value) VALUES ('schema_version', ?)",
                    (str(SCHEMA_VERSION),),
                )
            elif int(row[0]) in _MIGRATIONS:
                for version in range(int(row[0]), SCHEMA_VERSION):
                    _MIGRATIONS[version](self._conn)
            elif int(row[0]) != SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: schema version {row[0]}, this vcmrig expects {SCHEMA_VERSION}"
                )
            self._conn.executescript(_INDEXES)
            self._conn.commit()
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: {exc}") from exc

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One commit for a batch of writes (rolled back on error)."""
        try:
            yield self._conn
        except BaseException:
            self._conn.rollback()
            raise
        self._conn.commit()

    def create_move(
        self,
        move_id: str,
        *,
        rig_id: str,
        state: str = "queued",
        request: Mapping[str, Any] | None = None,
        period: float | None = None,
        k_queued: int | None = None,
        wall: float | None = None,
    ) -> bool:
        """Insert a move row if absent. Returns True when it was created."""
        if state not in MOVE_STATES:
            raise ValueError(f"unknown move state {state!r}")
        now = time.time() if wall is None else wall
        cur = self._conn.execute(
            "INSERT OR IGNORE INTO moves(id, rig_id, created_at, updated_at, state, request,"
            " period, k_queued) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (
                move_id,
                rig_id,
                now,
                now,
                state,
                _json_dump(sanitize_json(dict(request or {}))),
                period,
                k_queued,
            ),
        )
        return cur.rowcount == 1

    def update_move(self, move_id: str, **fields: Any) -> None:
        """Update columns of a move (JSON columns take Python objects)."""
        bad = set(fields) - _UPDATABLE
        if bad:
            raise ValueError(f"cannot update move columns {sorted(bad)}")
        if "state" in fields and fields["state"] not in MOVE_STATES:
            raise ValueError(f"unknown move state {fields['state']!r}")
        if "recording" in fields and fields["recording"] not in RECORDING_STATES:
            raise ValueError(f"unknown recording state {fields['recording']!r}")
        fields.setdefault("updated_at", time.time())
        names = sorted(fields)
        values = [
            _json_dump(sanitize_json(fields[n])) if n in _JSON_COLUMNS else fields[n] for n in names
        ]
        sets = ", ".join(f"{n} = ?" for n in names)
        self._conn.execute(f"UPDATE moves SET {sets} WHERE id = ?", [*values, move_id])

    def insert_samples(self, rows: Iterable[tuple[str, str, int, bytes]]) -> int:
        """Insert ``(move_id, stream, k, data)`` rows; duplicates of a key are ignored."""
        before = self._conn.total_changes
        self._conn.executemany(
            "INSERT OR IGNORE INTO samples(move_id, stream, k, data) VALUES (?, ?, ?, ?)", rows
        )
        return self._conn.total_changes - before

    def delete_samples_after(self, move_id: str, k_last: int) -> int:
        """Drop a move's samples with ``k > k_last`` (outside its window)."""
        cur = self._conn.execute(
            "DELETE FROM samples WHERE move_id = ? AND k > ?", (move_id, k_last)
        )
        return cur.rowcount

    def add_event(
        self,
        kind: str,
        data: Mapping[str, Any] | None = None,
        *,
        move_id: str | None = None,
        k: int | None = None,
        wall: float | None = None,
        rig_id: str | None = None,
    ) -> None:
        self._conn.execute(
            "INSERT INTO events(move_id, k, wall, kind, data, rig_id) VALUES (?, ?, ?, ?, ?, ?)",
            (
                move_id,
                k,
                time.time() if wall is None else wall,
                kind,
                _json_dump(sanitize_json(dict(data or {}))),
                rig_id,
            ),
        )

    def put_config(self, config_hash: str, contents_json: str, rig_id: str | None = None) -> bool:
        """Store a configuration's canonical JSON under its hash once; True if it was new."""
        cur = self._conn.execute(
            "INSERT OR IGNORE INTO configs(hash, contents, first_seen, rig_id) VALUES (?, ?, ?, ?)",
            (config_hash, contents_json, time.time(), rig_id),
        )
        return cur.rowcount == 1

    def add_params(self, rows: Iterable[tuple[str, int, float, bytes]], rig_id: str = "") -> None:
        """Insert ``(estimator, k, wall, data)`` parameter-history rows of ``rig_id``."""
        self._conn.executemany(
            "INSERT OR REPLACE INTO params_history(rig_id, estimator, k, wall, data)"
            " VALUES (?, ?, ?, ?, ?)",
            [(rig_id, *row) for row in rows],
        )

    def mark_interrupted(self, reason: str, rig_id: str | None = None) -> list[str]:
        """Mark every move (of ``rig_id``; None: any rig) whose recording was still open as
        incomplete (recorder restart).

        Returns the ids concerned. Their samples stay; the gaps up to the last stored sample are
        computed as for a normal close.
        """
        rows = self._conn.execute(
            "SELECT id FROM moves WHERE (recording = 'recording'"
            " OR (recording = 'pending' AND state = 'running')) AND (? IS NULL OR rig_id = ?)",
            (rig_id, rig_id),
        ).fetchall()
        ids = [r[0] for r in rows]
        for move_id in ids:
            self.update_move(move_id, recording="incomplete", incomplete_reason=reason)
            self.add_event(
                "recording_interrupted", {"reason": reason}, move_id=move_id, rig_id=rig_id
            )
        self._conn.commit()
        return ids

    def close_open_moves(self, reason: str, rig_id: str | None = None) -> list[str]:
        """Give every move still ``queued``/``running`` a terminal state (``failed``, ``reason``)
        and a terminal recording status (a never-started recording becomes ``not_recorded``, an
        open one ``incomplete``). Used at recorder start-up (the previous recorder died, so nobody
        saw how these moves ended) and when the controller is lost. Returns the ids concerned."""
        rows = self._conn.execute(
            "SELECT id, state, recording FROM moves WHERE state IN ('queued', 'running')"
            " AND (? IS NULL OR rig_id = ?)",
            (rig_id, rig_id),
        ).fetchall()
        ids = []
        for move_id, state, recording in rows:
            fields: dict[str, Any] = {"state": "failed", "reason": reason}
            if recording == "pending":
                fields["recording"] = "not_recorded"
                fields["incomplete_reason"] = f"never recorded: {reason}"
            elif recording == "recording":
                fields["recording"] = "incomplete"
                fields["incomplete_reason"] = reason
            self.update_move(move_id, **fields)
            self.add_event("move_closed", {"reason": reason, "was": state}, move_id=move_id)
            ids.append(move_id)
        self._conn.commit()
        return ids

    def open_move_ids(self, rig_id: str | None = None) -> list[str]:
        """Ids of the moves still ``queued`` or ``running`` (of ``rig_id``; None: any rig)."""
        rows = self._conn.execute(
            "SELECT id FROM moves WHERE state IN ('queued', 'running')"
            " AND (? IS NULL OR rig_id = ?)",
            (rig_id, rig_id),
        ).fetchall()
        return [r[0] for r in rows]

    def reopen_move(self, move_id: str, state: str) -> bool:
        """Undo :meth:`close_open_moves` for a move the controller still runs or queues."""
        row = self.get_move(move_id)
        if row is None or row.reason != OUTCOME_UNKNOWN or state not in OPEN_STATES:
            return False
        fields: dict[str, Any] = {"state": state, "reason": None}
        if row.recording == "not_recorded":
            fields["recording"] = "pending"
            fields["incomplete_reason"] = None
        self.update_move(move_id, **fields)
        self._conn.commit()
        return True

    def finalize_counts(
        self,
        move_id: str,
        per_k_streams: Sequence[str],
        k_first: int,
        k_last: int,
    ) -> tuple[dict[str, int], list[Gap]]:
        """Count samples per stream and find gaps of the per-``k`` streams in the window."""
        counts = self.sample_counts(move_id)
        gaps: list[Gap] = []
        for stream in per_k_streams:
            gaps.extend(find_gaps(stream, self.sample_ks(move_id, stream), k_first, k_last))
        return counts, gaps


class StoreReader(_Base):
    """Read-only access for the API and exporters. A missing database reads as empty."""

    def __init__(self, path: str | Path, *, timeout: float = 5.0) -> None:
        self.path = Path(path)
        if not self.path.exists():
            # An in-memory database with the schema: every query answers "nothing recorded yet".
            self._conn = sqlite3.connect(":memory:", check_same_thread=False)
            self._conn.row_factory = sqlite3.Row
            self._conn.executescript(_SCHEMA)
            self.missing = True
            return
        self.missing = False
        try:
            self._conn = _connect(self.path, readonly=True, timeout=timeout)
            self._conn.execute("PRAGMA query_only=ON")
            self._conn.execute("SELECT 1 FROM moves LIMIT 1").fetchall()
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: {exc}") from exc


def default_db_path(data_dir: Path, db_file: str) -> Path:
    """``db_file`` relative to ``data_dir`` unless absolute."""
    p = Path(db_file).expanduser()
    return p if p.is_absolute() else data_dir / p
