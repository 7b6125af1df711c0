"""Configurations without processes: the document's normal form and hash, validation, diff, the
store of immutable versions (real SQLite), references, the recorder's schema-2 -> 3 migration and
how the recorder assigns a move the configuration read back around its start."""

from __future__ import annotations

import dataclasses
import json
import sqlite3
from pathlib import Path
from typing import Any

import pytest
from vcmrig import build
from vcmrig.configuration import contents as c
from vcmrig.configuration.store import ConfigStore, Ref, resolve
from vcmrig.recorder.recorder import MoveRecorder, RecorderConfig, default_metrics
from vcmrig.recorder.store import SCHEMA_VERSION, StoreReader, StoreWriter
from vcmrig.settings import load_settings

from tests.api.oldschema import write_v2_file
from tests.api.test_recorder_core import FakeClock, _run


def _doc() -> dict[str, Any]:
    """The shipped configuration, as the controller and the estimator report it."""
    s = load_settings()
    status = build.build_servo(s).status()
    status.update(adaptive_source="default", default_profile={"kind": "cubic", "duration": 0.05})
    ests = [
        {"name": e.name, "config": dataclasses.asdict(e.cfg)} for e in build.build_estimators(s)
    ]
    return c.from_status(status, {"estimators": ests})


def test_read_back_is_in_normal_form_and_its_hash_is_stable() -> None:
    doc = _doc()
    assert c.normalize(doc, 1e-3) == doc
    h = c.content_hash(doc)
    assert len(h) == 64 and h == c.content_hash(json.loads(json.dumps(doc)))
    # the same meaning, written differently: keys in another order, integers for floats
    other = json.loads(json.dumps(doc))
    other["gains"] = dict(reversed(list(other["gains"].items())))
    other["estimators"]["rls"]["p0"] = int(other["estimators"]["rls"]["p0"])  # 1e6 -> 1000000
    assert c.content_hash(c.normalize(other)) == h
    whole = c.with_changes(doc, {"gains.kp": 3000})
    assert whole["gains"]["kp"] == 3000.0 and isinstance(whole["gains"]["kp"], float)
    assert c.content_hash(c.with_changes(doc, {"gains.kp": 3000.0})) == c.content_hash(whole)
    assert '"kp":3000.0' in c.canonical_json(whole)


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"gains.kp": -1}, "gains.kp"),
        ({"gains.kp": True}, "gains.kp"),
        ({"gains.anti_windup": "magic"}, "anti_windup"),
        ({"compensation.coulomb": 1}, "compensation.coulomb"),
        ({"compensation.source": "ghost"}, "compensation.source"),
        ({"profile.kind": "sine"}, "profile.kind"),
        ({"profile.duration": 1e9}, "profile.duration"),
        ({"estimators.rls.lam": 0.5}, "estimators.rls"),
        ({"estimators.rls.decimation": 1.5}, "estimators.rls.decimation"),
        ({"estimators.rls.method": "kalman"}, "estimators.rls"),
        ({"estimators.rls.prefilter_tau": float("nan")}, "prefilter_tau"),
    ],
)
def test_invalid_fields_are_named(change: dict[str, Any], needle: str) -> None:
    with pytest.raises(c.ConfigError, match=needle.replace(".", r"\.")) as exc:
        c.normalize(c.with_changes(_doc(), change), 1e-3)
    assert exc.value.status == 422


def test_structure_errors_are_named() -> None:
    doc = _doc()
    for bad, needle in (
        ({**doc, "extra": {}}, "unknown section"),
        ({k: v for k, v in doc.items() if k != "profile"}, "missing section"),
        ({**doc, "schema": 2}, "schema"),
        ({**doc, "gains": {**doc["gains"], "kx": 1.0}}, "gains: unknown field"),
        ({**doc, "estimators": {"bad name": doc["estimators"]["rls"]}}, "estimator name"),
        ({**doc, "estimators": {"rls": {"lam": 0.99}}}, "estimators.rls: missing"),
        ([], "an object"),
    ):
        with pytest.raises(c.ConfigError, match=needle):
            c.normalize(bad)
    with pytest.raises(c.ConfigError, match="kaw T"):
        c.normalize(c.with_changes(doc, {"gains.kaw": 5000.0}), 1e-3)


def test_diff_names_every_changed_leaf_and_one_sided_estimators() -> None:
    a = _doc()
    b = c.with_changes(a, {"gains.kp": 3000.0, "estimators.rls.lam": 0.99})
    del b["estimators"]["rive_paper"]
    changes = c.diff(a, b)
    paths = [ch["path"] for ch in changes]
    assert paths[0] == "gains.kp"  # sections in document order, estimators last
    flat = {ch["path"]: ch for ch in changes}
    assert flat["gains.kp"] == {"path": "gains.kp", "a": 2577.3, "b": 3000.0, "side": "both"}
    assert flat["estimators.rls.lam"]["b"] == 0.99
    only_a = [ch for ch in changes if ch["side"] == "a"]
    assert only_a and all(ch["path"].startswith("estimators.rive_paper.") for ch in only_a)
    assert c.diff(a, a) == []


def test_names_and_references() -> None:
    for good in ("baseline", "a.b-c_1", "X" * 64):
        assert c.check_name(good) == good
    for bad in ("", "a b", "-x", "a@b", "hash:x", "x" * 65, "current", "Diff"):
        with pytest.raises(c.ConfigError):
            c.check_name(bad)
    assert Ref.parse("base") == Ref("saved", name="base")
    assert Ref.parse("base@3") == Ref("saved", name="base", version=3)
    assert Ref.parse("base@latest") == Ref("saved", name="base")
    assert Ref.parse("current").kind == "current"
    assert Ref.parse("hash:ABCDEF12") == Ref("hash", hash="abcdef12")
    for bad in ("hash:abc", "hash:xyzxyz", "base@x", "base@", "@1"):
        with pytest.raises(c.ConfigError):
            Ref.parse(bad)


def test_store_versions_are_numbered_immutable_and_shared(tmp_path: Path) -> None:
    path = tmp_path / "cfg.sqlite"
    with ConfigStore(tmp_path / "missing.sqlite", create=False) as empty:
        assert empty.names() == [] and not (tmp_path / "missing.sqlite").exists()
    doc = _doc()
    with ConfigStore(path) as a, ConfigStore(path) as b:  # two writers (API and CLI)
        v1 = a.save("base", doc, note="first", origin="live:rig1")
        v2 = b.save("base", c.with_changes(doc, {"gains.kp": 3000.0}))
        v3 = a.save("base", doc)
        assert [v.version for v in (v1, v2, v3)] == [1, 2, 3]
        assert v1.hash == v3.hash != v2.hash == c.content_hash(v2.contents)
        assert b.get("base").version == 3 and b.get("base", 1).note == "first"
        assert [i["versions"] for i in b.names()] == [3]
        assert b.labels({v1.hash}) == {v1.hash: ["base@1", "base@3"]}
        with pytest.raises(c.ConfigError, match="no version 9") as exc:
            b.get("base", 9)
        assert exc.value.status == 404
        with pytest.raises(c.ConfigError, match="no configuration named") as exc:
            b.get("other")
        with pytest.raises(c.ConfigError, match=r"gains\.kp"):
            a.save("bad", c.with_changes(doc, {"gains.kp": -1.0}))
        assert [i["name"] for i in a.names()] == ["base"]
        r = resolve(a, Ref.parse(f"hash:{v2.hash[:8]}"))
        assert r.hash == v2.hash and r.labels == ["base@2"]
        rec = resolve(a, Ref.parse("hash:abcdef"), recorded=lambda p: [("abcdef" + "0" * 58, doc)])
        assert rec.contents == doc and rec.labels == []
        with pytest.raises(c.ConfigError, match="needs the running stack"):
            resolve(a, Ref.parse("current"))
    conn = sqlite3.connect(path)
    with pytest.raises(sqlite3.DatabaseError, match="immutable"):
        conn.execute("UPDATE configurations SET contents = '{}'")
    conn.close()


def test_schema_2_file_is_readable_then_migrated(tmp_path: Path) -> None:
    db = tmp_path / "v2.sqlite"
    write_v2_file(db, rig_id="rig1", move_id="m1")
    with StoreReader(db) as r:  # not migrated yet: no configuration anywhere, nothing fails
        assert [m.id for m in r.list_moves()] == ["m1"]
        old = r.get_move("m1")
        assert old is not None and old.config_hash is None
        assert r.list_moves(config_hash="abcdef") == [] and r.count_moves(config_hash="ab") == 0
        assert r.get_config("0" * 64) is None and r.config_usage() == []
        assert r.find_configs("a") == []
    StoreWriter(db).close()  # the recorder migrates it
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT value FROM meta").fetchone()[0] == str(SCHEMA_VERSION) == "3"
    assert "moves_config" in {r[1] for r in conn.execute("PRAGMA index_list(moves)")}
    conn.close()
    with StoreReader(db) as r:
        old = r.get_move("m1")
        assert old is not None and old.state == "done" and old.config_hash is None
        assert old.metrics == {"rms_error": 1e-6}
    StoreWriter(db).close()  # opening a current file again changes nothing


def _recorder(tmp_path: Path) -> tuple[StoreWriter, MoveRecorder]:
    w = StoreWriter(tmp_path / "rec.sqlite")
    cfg = RecorderConfig(rig_id="rig1", T=1e-3, pre_n=5, post_n=8)
    return w, MoveRecorder(w, cfg, metrics_fn=default_metrics, clock=FakeClock())


def _snapshot(rec: MoveRecorder, gen: int, doc: dict[str, Any]) -> str:
    h = c.content_hash(doc)
    rec.on_config(gen, h, c.canonical_json(doc))
    return h


def _move(rec: MoveRecorder, mid: int, k0: int, during: Any = None) -> None:
    plan = {k: (mid, "moving") for k in range(k0, k0 + 20)}
    plan |= {k: (mid, "idle") for k in range(k0 + 20, k0 + 40)}
    for k in range(k0 - 10, k0 + 40):
        _run(rec, range(k, k + 1), plan, {})
        if during is not None and k == k0 + 5:
            during()


def test_the_recorder_gives_each_move_the_configuration_read_back_around_its_start(
    tmp_path: Path,
) -> None:
    w, rec = _recorder(tmp_path)
    a = _doc()
    b = c.with_changes(a, {"gains.kp": 3000.0})
    rec.on_config_dirty(1)
    ha = _snapshot(rec, 1, a)
    _move(rec, 1, 20)  # read-back up to date: the move gets it at its start
    rec.on_config_dirty(2)  # a change announced, its read-back not there yet
    _move(rec, 2, 100)
    with StoreReader(w.path) as r:
        assert r.get_move("1").config_hash == ha  # type: ignore[union-attr]
        assert r.get_move("2").config_hash is None  # type: ignore[union-attr]
    rec.on_config_dirty(3)
    _snapshot(rec, 2, b)  # older than the newest announcement: still waiting
    with StoreReader(w.path) as r:
        assert r.get_move("2").config_hash is None  # type: ignore[union-attr]
    hb = _snapshot(rec, 3, b)
    rec.on_config(2, ha, c.canonical_json(a))  # a stale read-back arriving late is ignored
    _move(rec, 3, 200, during=lambda: rec.on_config_dirty(4))  # changed during the move
    _snapshot(rec, 4, b)
    rec.on_config_dirty(5)
    rec.on_config(5, "", "")  # the configuration could not be read: moves get none
    _move(rec, 4, 300)
    rec.shutdown()
    with StoreReader(w.path) as r:
        m2, m3, m4 = (r.get_move(str(i)) for i in (2, 3, 4))
        assert m2 is not None and m2.config_hash == hb
        assert m3 is not None and m3.config_hash == hb
        assert m3.tags.get("config_changed_during_move") is True
        assert m4 is not None and m4.config_hash is None
        assert r.get_config(ha) == a and r.get_config(hb) == b  # contents once per hash
        usage = {u["hash"]: u["moves"] for u in r.config_usage("rig1")}
        assert usage == {ha: 1, hb: 2}
        assert [m.id for m in r.list_moves(config_hash=hb[:8])] == ["3", "2"]
    w.close()
