"""One recorder, one database, several rigs (no processes): moves keyed by rig and never mixed,
parameter history per rig, and schema-1 files migrated (and readable before that)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from vcmrig.recorder.recorder import MoveRecorder, RecorderConfig, default_metrics
from vcmrig.recorder.store import SCHEMA_VERSION, StoreReader, StoreWriter, encode_sample
from vcmrig.runtime.keys import ANY_RIG, Keys, rig_of

from tests.api.test_recorder_core import FakeClock, _ev, _run

_V1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE moves (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, rig_id TEXT NOT NULL,
    created_at REAL NOT NULL, updated_at REAL NOT NULL, state TEXT NOT NULL,
    request TEXT NOT NULL DEFAULT '{}', period REAL, k_queued INTEGER, k_start INTEGER,
    k_end INTEGER, rec_k_first INTEGER, rec_k_last INTEGER,
    recording TEXT NOT NULL DEFAULT 'pending', incomplete_reason TEXT,
    gaps TEXT NOT NULL DEFAULT '[]', counts TEXT NOT NULL DEFAULT '{}', metrics TEXT,
    reason TEXT, tags TEXT NOT NULL DEFAULT '{}');
CREATE TABLE samples (move_id TEXT NOT NULL, stream TEXT NOT NULL, k INTEGER NOT NULL,
    data BLOB NOT NULL, PRIMARY KEY (move_id, stream, k)) WITHOUT ROWID;
CREATE TABLE events (id INTEGER PRIMARY KEY AUTOINCREMENT, move_id TEXT, k INTEGER,
    wall REAL NOT NULL, kind TEXT NOT NULL, data TEXT NOT NULL DEFAULT '{}');
CREATE TABLE params_history (estimator TEXT NOT NULL, k INTEGER NOT NULL, wall REAL NOT NULL,
    data BLOB NOT NULL, PRIMARY KEY (estimator, k)) WITHOUT ROWID;
INSERT INTO meta VALUES ('schema_version', '1');
INSERT INTO moves(id, rig_id, created_at, updated_at, state, recording)
    VALUES ('m1', 'bench', 1.0, 2.0, 'done', 'complete');
INSERT INTO events(move_id, k, wall, kind) VALUES ('m1', 10, 1.5, 'move_done');
INSERT INTO events(move_id, k, wall, kind) VALUES (NULL, 11, 1.6, 'estop');
"""


def _v1_file(path: Path) -> None:
    conn = sqlite3.connect(path)
    conn.executescript(_V1)
    conn.execute(
        "INSERT INTO params_history VALUES ('default', 40, 1.7, ?)",
        (encode_sample({"k": 40, "m": 0.5}),),
    )
    conn.commit()
    conn.close()


def test_schema_1_file_is_readable_then_migrated(tmp_path: Path) -> None:
    db = tmp_path / "old.sqlite"
    _v1_file(db)
    with StoreReader(db) as r:  # before any recorder opened it: read-only, not migrated
        assert [mv.id for mv in r.list_moves(rig_id="bench")] == ["m1"]
        assert len(r.params_history("default", rig_id="bench")) == 1
        assert len(r.events(rig_id="bench")) == 2  # no rig column yet: every event
    w = StoreWriter(db)  # the recorder migrates it
    w.close()
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT value FROM meta").fetchone()[0] == str(SCHEMA_VERSION)
    conn.close()
    with StoreReader(db) as r:
        assert r.get_move("m1") is not None
        rows = r.params_history("default", rig_id="bench")
        assert [(name, k) for name, k, _, _ in rows] == [("default", 40)]
        assert r.params_history("default", rig_id="other") == []
        kinds = sorted(e["kind"] for e in r.events(rig_id="bench"))
        assert kinds == ["estop", "move_done"]  # the file's one rig owns its rig-wide events
        assert r.rig_ids() == ["bench"]


def _cfg(rig: str) -> RecorderConfig:
    return RecorderConfig(rig_id=rig, T=1e-3, pre_n=5, post_n=8, params_history_every=1)


def test_two_rigs_moves_are_recorded_apart(tmp_path: Path) -> None:
    """Two rigs' controllers at the same count (``m1``): their ids name the rig and the boot
    (the controller's allocator), so one database keeps both as given, each with its own rig's
    samples, events and parameter history."""
    db = tmp_path / "fleet.sqlite"
    w = StoreWriter(db)
    clock = FakeClock()
    a = MoveRecorder(w, _cfg("rigA"), metrics_fn=default_metrics, clock=clock)
    b = MoveRecorder(w, _cfg("rigB"), metrics_fn=default_metrics, clock=clock)
    ida, idb = "rigA-0123456789-m1", "rigB-0123456789-m1"
    for rec, mid, target in ((a, ida, 6e-5), (b, idb, -6e-5)):
        rec.on_event(_ev("move_queued", 10, move_id=mid, profile="cubic", target=target))
        rec.on_event(_ev("move_started", 20, move_id=mid, profile="cubic", target=target))
    plans = {}
    for rec, mid in ((a, ida), (b, idb)):
        plan = {k: (mid, "moving") for k in range(20, 50)}
        plan |= {k: (mid, "settling") for k in range(50, 60)}
        plans[id(rec)] = plan | {k: (mid, "idle") for k in range(60, 100)}
    # interleaved, sample by sample, as one recorder thread sees a fleet
    for k in range(100):
        _run(a, range(k, k + 1), plans[id(a)], {})
        _run(b, range(k, k + 1), plans[id(b)], {})
    a.on_event(_ev("move_done", 60, move_id=ida, settled=True))
    b.on_event(_ev("move_done", 60, move_id=idb, settled=True))
    a.shutdown()
    b.shutdown()  # flushes the parameter history still pending
    with StoreReader(db) as r:
        ma = r.list_moves(rig_id="rigA")
        mb = r.list_moves(rig_id="rigB")
        assert [m.id for m in ma] == [ida] and [m.id for m in mb] == [idb]
        for rows, target in ((ma, 6e-5), (mb, -6e-5)):
            mv = rows[0]
            assert mv.state == "done" and mv.recording == "complete", mv
            assert mv.request["target"] == target
            assert mv.counts["state"] == 68 - 15 + 1  # one rig's samples, not two
        assert r.count_moves(rig_id="rigA") == 1 and r.count_moves() == 2
        assert {e["move_id"] for e in r.events(rig_id="rigB")} == {idb}
        pa = r.params_history("default", rig_id="rigA")
        pb = r.params_history("default", rig_id="rigB")
        assert len(pa) == len(pb) == 10  # both rigs publish k = 0, 10, ...: kept apart
    w.close()


def test_any_rig_keys_and_rig_of() -> None:
    assert Keys(ANY_RIG).rig_trace == "vcmrig/*/rig/trace"
    assert rig_of("vcmrig/rig7/controller/trace") == "rig7"
    assert rig_of("vcmrig/*/rig/trace") is None
    assert rig_of("other/rig7/x") is None
    try:
        Keys(ANY_RIG).request("controller", "estop")
    except ValueError as exc:
        assert "one rig" in str(exc)
    else:
        raise AssertionError("a wildcard request must be refused")
