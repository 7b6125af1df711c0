"""A recorder database of schema 2 (before configurations), as vcmrig wrote it until schema 3."""

from __future__ import annotations

import sqlite3
from pathlib import Path

V2_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE moves (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, rig_id TEXT NOT NULL,
    created_at REAL NOT NULL, updated_at REAL NOT NULL, state TEXT NOT NULL,
    request TEXT NOT NULL DEFAULT '{}', period REAL, k_queued INTEGER, k_start INTEGER,
    k_end INTEGER, rec_k_first INTEGER, rec_k_last INTEGER,
    recording TEXT NOT NULL DEFAULT 'pending', incomplete_reason TEXT,
    gaps TEXT NOT NULL DEFAULT '[]', counts TEXT NOT NULL DEFAULT '{}', metrics TEXT,
    reason TEXT, tags TEXT NOT NULL DEFAULT '{}');
CREATE INDEX moves_state ON moves(state);
CREATE TABLE samples (move_id TEXT NOT NULL, stream TEXT NOT NULL, k INTEGER NOT NULL,
    data BLOB NOT NULL, PRIMARY KEY (move_id, stream, k)) WITHOUT ROWID;
CREATE TABLE events (id INTEGER PRIMARY KEY AUTOINCREMENT, move_id TEXT, k INTEGER,
    wall REAL NOT NULL, kind TEXT NOT NULL, data TEXT NOT NULL DEFAULT '{}', rig_id TEXT);
CREATE INDEX events_move ON events(move_id);
CREATE TABLE params_history (rig_id TEXT NOT NULL DEFAULT '', estimator TEXT NOT NULL,
    k INTEGER NOT NULL, wall REAL NOT NULL, data BLOB NOT NULL,
    PRIMARY KEY (rig_id, estimator, k)) WITHOUT ROWID;
CREATE INDEX moves_rig ON moves(rig_id, seq);
CREATE INDEX events_rig ON events(rig_id, id);
INSERT INTO meta VALUES ('schema_version', '2');
"""


def write_v2_file(path: Path, rig_id: str, move_id: str = "m1") -> None:
    """A schema-2 file with one finished, recorded move ``move_id`` of ``rig_id``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(path)
    conn.executescript(V2_SCHEMA)
    conn.execute(
        "INSERT INTO moves(id, rig_id, created_at, updated_at, state, request, recording,"
        " metrics) VALUES (?, ?, 1.0, 2.0, 'done', '{\"target\": 0.001}', 'complete',"
        " '{\"rms_error\": 1e-6}')",
        (move_id, rig_id),
    )
    conn.execute(
        "INSERT INTO events(move_id, k, wall, kind, rig_id) VALUES (?, 10, 1.5, 'move_done', ?)",
        (move_id, rig_id),
    )
    conn.commit()
    conn.close()
