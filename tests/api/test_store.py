"""Recorder storage: schema, WAL, read-only readers, gaps, interruption marking, CSV/.rrd export."""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from vcmrig.recorder.export import iter_csv_text, load_move_data, read_csv
from vcmrig.recorder.store import (
    StoreReader,
    StoreWriter,
    decode_sample,
    encode_sample,
    find_gaps,
)


def _fill(w: StoreWriter, move_id: str, ks: list[int], T: float = 1e-3) -> None:
    w.create_move(move_id, rig_id="rig1", request={"target": 0.001}, period=T)
    rows = []
    for k in ks:
        rows.append((move_id, "state", k, encode_sample({"k": k, "y": k * 1e-6 + 0.1})))
        rows.append((move_id, "command", k, encode_sample({"k": k, "u": -k / 7.0})))
        rows.append(
            (move_id, "status", k, encode_sample({"k": k, "r": k * 1e-6, "state": "moving"}))
        )
    rows.append((move_id, "params/default", ks[0] + 3, encode_sample({"k": ks[0] + 3, "m": 0.5})))
    with w.transaction():
        w.insert_samples(rows)
        w.update_move(
            move_id,
            state="done",
            tags={"dense_streams": ["state", "command", "status"]},
            rec_k_first=ks[0],
            rec_k_last=ks[-1],
        )


def test_find_gaps() -> None:
    assert find_gaps("s", [1, 2, 3], 1, 3) == []
    gaps = find_gaps("s", [2, 3, 6, 7], 1, 9)
    assert [(g.k_from, g.k_to, g.count) for g in gaps] == [(1, 1, 1), (4, 5, 2), (8, 9, 2)]
    assert [g.count for g in find_gaps("s", [], 5, 9)] == [5]


def test_writer_is_wal_and_reader_is_read_only(tmp_path: Path) -> None:
    db = tmp_path / "sub" / "rec.sqlite"
    w = StoreWriter(db)
    _fill(w, "m1", list(range(10, 20)))
    mode = sqlite3.connect(db).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"
    r = StoreReader(db)
    move = r.get_move("m1")
    assert move is not None and move.state == "done" and move.request == {"target": 0.001}
    assert r.sample_counts("m1") == {"state": 10, "command": 10, "status": 10, "params/default": 1}
    with pytest.raises(sqlite3.OperationalError):
        r._conn.execute("DELETE FROM moves")
    # The writer keeps writing while the reader is open (WAL).
    w.create_move("m2", rig_id="rig1")
    w._conn.commit()
    assert [m.id for m in r.list_moves()] == ["m2", "m1"]
    r.close()
    w.close()


def test_missing_database_reads_empty(tmp_path: Path) -> None:
    r = StoreReader(tmp_path / "nope.sqlite")
    assert r.missing and r.list_moves() == [] and r.get_move("x") is None
    assert not (tmp_path / "nope.sqlite").exists()


def test_pagination_newest_first(tmp_path: Path) -> None:
    w = StoreWriter(tmp_path / "db.sqlite")
    for i in range(7):
        w.create_move(f"m{i}", rig_id="rig1")
    w._conn.commit()
    r = StoreReader(tmp_path / "db.sqlite")
    page1 = r.list_moves(limit=3)
    assert [m.id for m in page1] == ["m6", "m5", "m4"]
    page2 = r.list_moves(limit=3, before_seq=page1[-1].seq)
    assert [m.id for m in page2] == ["m3", "m2", "m1"]
    assert r.count_moves() == 7


def test_interrupted_recordings_marked_incomplete(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    w = StoreWriter(db)
    w.create_move("a", rig_id="rig1", state="running")
    w.update_move("a", recording="recording")
    w.create_move("b", rig_id="rig1", state="done")
    w.update_move("b", recording="complete")
    w._conn.commit()
    w.close()  # the recorder "dies"
    w2 = StoreWriter(db)
    assert w2.mark_interrupted("recorder restarted") == ["a"]
    r = StoreReader(db)
    a, b = r.get_move("a"), r.get_move("b")
    assert a is not None and a.recording == "incomplete"
    assert a.incomplete_reason == "recorder restarted"
    assert b is not None and b.recording == "complete"
    assert [e["kind"] for e in r.events("a")] == ["recording_interrupted"]


def test_sample_roundtrip_lossless() -> None:
    sample = {"k": 12, "y": 0.1 + 1e-17, "theta": [1.0, -2.5e-300, 3.0], "ok": True, "s": "x"}
    assert decode_sample(encode_sample(sample)) == sample


def test_csv_export_roundtrip(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    w = StoreWriter(db)
    ks = [*range(100, 110), *range(112, 120)]  # a 2-sample gap at 110..111
    _fill(w, "m1", ks)
    r = StoreReader(db)
    data = load_move_data(r, "m1")
    assert data is not None and data.dense == ["state", "command", "status"]
    text = "".join(iter_csv_text(data, chunk_rows=4))
    header, rows = read_csv(text)
    assert header[:2] == ["k", "t"]
    assert {"state.y", "command.u", "status.r", "status.state", "params/default.m"} <= set(header)
    col = {name: i for i, name in enumerate(header)}
    assert [int(row[0]) for row in rows] == ks
    for row in rows:
        k = int(row[0])
        assert row[col["t"]] == k * 1e-3
        assert row[col["state.y"]] == k * 1e-6 + 0.1  # exact: repr round trip
        assert row[col["command.u"]] == -k / 7.0
        if k == 103:
            assert row[col["params/default.m"]] == 0.5
        else:
            assert math.isnan(row[col["params/default.m"]])


def test_rrd_export_readable(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader
    from vcmrig.recorder.export import move_rrd
    from vcmrig.rerun_support import rrd_stats

    db = tmp_path / "db.sqlite"
    w = StoreWriter(db)
    _fill(w, "m1", list(range(50)))
    data = load_move_data(StoreReader(db), "m1")
    assert data is not None
    path = move_rrd(data, tmp_path / "m1.rrd", entity_root="vcmrig/rig1")
    stats = rrd_stats(path)
    assert "num_rows" in stats
    chunks = RrdReader(path).stream().to_chunks()
    by_entity = {c.entity_path: c for c in chunks}
    y = by_entity["/vcmrig/rig1/state/y"]
    assert y.num_rows == 50
    batch = y.to_record_batch()
    values = np.concatenate(
        [np.asarray(v, dtype=float) for v in batch.column(batch.schema.names[-1]).to_pylist()]
    )
    assert values.shape == (50,)


def test_old_request_keys_read_as_today_s_spelling(tmp_path: Path) -> None:
    """Rows recorded before the one spelling (v1 move requests: ``vmax``/``amax``/``jmax``, the
    profile as ``kind``) read with today's keys (``MoveRow.from_sql``: every reader, the API
    and the exports), and the file itself is left as it was (readers open it read-only)."""
    db = tmp_path / "db.sqlite"
    w = StoreWriter(db)
    old = {"target": 0.01, "kind": "trapezoid", "vmax": 0.2, "amax": 20.0, "jmax": 900.0}
    w.create_move("old", rig_id="rig1", request=old)
    both = {"target": 0.0, "v_max": 0.3, "vmax": 0.1, "a_max": 5.0}
    w.create_move("both", rig_id="rig1", request=both)
    w.create_move("new", rig_id="rig1", request={"target": 0.0, "profile": "cubic"})
    w._conn.commit()
    w.close()
    with StoreReader(db) as r:
        row = r.get_move("old")
        assert row is not None
        assert row.request == {
            "target": 0.01, "profile": "trapezoid", "v_max": 0.2, "a_max": 20.0, "j_max": 900.0,
        }  # fmt: skip
        assert [m.request for m in r.list_moves() if m.id == "both"] == [
            {"target": 0.0, "v_max": 0.3, "a_max": 5.0}  # today's key wins over the old one
        ]
        assert r.get_move("new").request == {"target": 0.0, "profile": "cubic"}  # type: ignore[union-attr]
    stored = sqlite3.connect(db).execute("SELECT request FROM moves WHERE id='old'").fetchone()[0]
    assert '"vmax"' in stored  # not rewritten
