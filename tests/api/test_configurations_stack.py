"""Named configurations against the real stack (rig, controller, estimator, recorder and API as
processes over Zenoh on 127.0.0.1, real SQLite): save, load onto the live controller and
estimator (read back), diff, bad input refused with nothing changed, the CLI, each recorded move
carrying the configuration it ran with, the History filter, and the recorder migrating a
schema-2 database it finds at start-up."""

from __future__ import annotations

import json
import sqlite3
import subprocess
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.api.apistack import Stack
from tests.api.oldschema import write_v2_file
from tests.support.procs import wait_until

pytestmark = pytest.mark.integration

API = "/api/configurations"


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """The stack, started on a data directory holding a schema-2 database with one move."""
    s = Stack(tmp_path_factory.mktemp("config-stack"))
    write_v2_file(s.data / "vcmrig.sqlite", rig_id="rig1", move_id="m1")
    try:
        s.start()
        yield s
    finally:
        s.stop()


@pytest.fixture(autouse=True)
def _operational(stack: Stack) -> None:
    stack.wait_operational()


def _current(c: httpx.Client) -> dict[str, Any]:
    r = c.get(f"{API}/current")
    assert r.status_code == 200, r.text
    return dict(r.json())


def _save(stack: Stack, c: httpx.Client, **body: Any) -> dict[str, Any]:
    r = c.post(API, json=body, headers=stack.auth)
    assert r.status_code == 201, r.text
    return dict(r.json())


def _load(stack: Stack, c: httpx.Client, name: str, **params: Any) -> dict[str, Any]:
    r = c.post(f"{API}/{name}/load", params=params, headers=stack.auth)
    assert r.status_code == 200, r.text
    return dict(r.json())


def _saved(stack: Stack, c: httpx.Client, name: str) -> dict[str, Any]:
    """``name``'s latest version, saved from the live stack if it does not exist yet."""
    r = c.get(f"{API}/{name}/latest")
    if r.status_code == 200:
        return dict(r.json())
    return _save(stack, c, name=name)


def _pair(stack: Stack, c: httpx.Client) -> tuple[dict[str, Any], dict[str, Any]]:
    """``orig`` (the live configuration as the stack started) and ``stiff`` (orig with
    :func:`_stiff_changes`), saved on first use."""
    orig = _saved(stack, c, "orig")
    r = c.get(f"{API}/stiff/latest")
    if r.status_code == 200:
        return orig, dict(r.json())
    base = f"orig@{orig['version']}"
    return orig, _save(stack, c, name="stiff", base=base, changes=_stiff_changes(orig))


def _move_recorded(stack: Stack, c: httpx.Client, target: float) -> dict[str, Any]:
    """A move, finished, recorded and with its configuration hash (the recorder reads the
    configuration back from the controller: give it time on a loaded host)."""
    mid = stack.move(c, target=target, duration=0.05)["id"]
    stack.wait_move(c, mid)
    return dict(
        wait_until(
            lambda: (m := c.get(f"/api/moves/{mid}").json())["config_hash"] and m,
            20,
            f"move {mid} to carry its configuration",
            interval=0.05,
        )
    )


def _stiff_changes(orig: dict[str, Any]) -> dict[str, Any]:
    g = orig["contents"]["gains"]
    comp = orig["contents"]["compensation"]
    lam = orig["contents"]["estimators"]["rls"]["lam"]
    return {
        "gains.kp": round(g["kp"] * 1.1, 3),
        "gains.kd": round(g["kd"] * 1.05, 6),
        "compensation.coulomb": not comp["coulomb"],
        "profile.kind": "quintic",
        "profile.duration": 0.06,
        "estimators.rls.lam": 0.995 if lam != 0.995 else 0.99,
    }


# ---------------------------------------------------------------------------------- migration
def test_the_recorder_migrated_the_schema_2_database_it_found(stack: Stack) -> None:
    conn = sqlite3.connect(stack.data / "vcmrig.sqlite")
    try:
        version = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        cols = {r[1] for r in conn.execute("PRAGMA table_info(moves)")}
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    finally:
        conn.close()
    assert version[0] == "3"
    assert "config_hash" in cols and "configs" in tables
    with stack.client() as c:
        old = c.get("/api/moves/m1").json()
        assert old["state"] == "done" and old["request"]["target"] == 0.001
        assert old["config_hash"] is None and old["config"] is None  # recorded before: unknown
        # new moves are numbered after the old one and carry their configuration
        mv = _move_recorded(stack, c, 0.001)
        assert mv["id"] != "m1" and len(mv["config_hash"]) == 64


# ---------------------------------------------------------------------------------- save, show
def test_save_the_live_configuration_and_versions(stack: Stack) -> None:
    with stack.client() as c:
        cur = _current(c)
        ctl = c.get("/api/controller").json()
        assert cur["contents"]["gains"]["kp"] == ctl["gains"]["kp"]
        assert set(cur["contents"]["estimators"]) == {"default", "rls"}
        v1 = _save(stack, c, name="as-started", note="shipped defaults")
        assert (v1["version"], v1["hash"], v1["origin"]) == (1, cur["hash"], "live:rig1")
        assert v1["contents"] == cur["contents"] and v1["note"] == "shipped defaults"
        v2 = _save(stack, c, name="as-started")
        assert v2["version"] == 2 and v2["hash"] == v1["hash"] and v2["same_as"] == ["as-started@1"]
        items = {i["name"]: i for i in c.get(API).json()["items"]}
        assert items["as-started"]["version"] == 2 and items["as-started"]["versions"] == 2
        detail = c.get(f"{API}/as-started").json()
        assert [v["version"] for v in detail["versions"]] == [1, 2]
        assert detail["latest"]["version"] == 2
        assert c.get(f"{API}/as-started/1").json()["contents"] == cur["contents"]
        assert {"as-started@1", "as-started@2"} <= set(_current(c)["saved_as"])
    # versions are immutable, in the file too
    conn = sqlite3.connect(stack.data / "configurations.sqlite")
    try:
        with pytest.raises(sqlite3.DatabaseError, match="immutable"):
            conn.execute("UPDATE configurations SET note = 'x' WHERE name = 'as-started'")
    finally:
        conn.close()


# ---------------------------------------------------------------------------------- load
def test_load_applies_to_the_live_controller_and_estimator(stack: Stack) -> None:
    with stack.client() as c:
        orig, stiff = _pair(stack, c)
        changes = _stiff_changes(orig)
        assert stiff["origin"].startswith(f"orig@{orig['version']} + ")
        r = _load(stack, c, "stiff")
        assert r["matches"] and r["readback_hash"] == stiff["hash"], r
        assert not r["unchanged"]
        assert set(r["applied"]) == {"gains", "profile", "compensation", "estimators.rls"}
        assert {ch["path"] for ch in r["changes"]} == set(changes)
        # read back through the existing routes, not only through the configuration
        ctl = c.get("/api/controller").json()
        assert ctl["gains"]["kp"] == changes["gains.kp"]
        assert ctl["gains"]["kd"] == changes["gains.kd"]
        assert ctl["compensation"]["coulomb"] is changes["compensation.coulomb"]
        assert ctl["default_profile"] == {"kind": "quintic", "duration": 0.06}
        ests = {e["name"]: e for e in c.get("/api/estimators").json()["estimators"]}
        assert ests["rls"]["config"]["lam"] == changes["estimators.rls.lam"]
        cur = _current(c)
        assert cur["hash"] == stiff["hash"] and f"stiff@{stiff['version']}" in cur["saved_as"]
        again = _load(stack, c, "stiff")
        assert again["unchanged"] and again["applied"] == {} and again["matches"]
        back = _load(stack, c, "orig", version=orig["version"])
        assert back["matches"] and _current(c)["hash"] == orig["hash"]
        assert c.get("/api/controller").json()["gains"]["kp"] == orig["contents"]["gains"]["kp"]


def test_diff_two_versions_and_the_live_stack(stack: Stack) -> None:
    with stack.client() as c:
        orig, stiff = _pair(stack, c)
        d = c.get(f"{API}/diff", params={"a": "orig", "b": "stiff"}).json()
        assert not d["equal"] and d["a"]["hash"] == orig["hash"] and d["b"]["hash"] == stiff["hash"]
        flat = {ch["path"]: ch for ch in d["changes"]}
        assert set(flat) == set(_stiff_changes(orig))
        assert flat["gains.kp"]["a"] == orig["contents"]["gains"]["kp"]
        assert flat["gains.kp"]["b"] == stiff["contents"]["gains"]["kp"]
        assert all(ch["side"] == "both" for ch in d["changes"])
        _load(stack, c, "orig")
        same = c.get(f"{API}/diff", params={"a": "current", "b": "orig"}).json()
        assert same["equal"] and same["changes"] == [] and "orig@1" in same["b"]["labels"]
        by_hash = c.get(f"{API}/diff", params={"a": f"hash:{stiff['hash'][:10]}", "b": "stiff"})
        assert by_hash.status_code == 200 and by_hash.json()["equal"]
        assert c.get(f"{API}/diff", params={"a": "nosuch", "b": "orig"}).status_code == 404
        assert c.get(f"{API}/diff", params={"a": "hash:zz", "b": "orig"}).status_code == 422
        assert c.get(f"{API}/diff", params={"a": "orig@0x", "b": "orig"}).status_code == 422


# ---------------------------------------------------------------------------------- refusals
BAD_SAVES: list[tuple[dict[str, Any], int, str]] = [
    ({"name": "bad name!"}, 422, "name"),
    ({"name": "current"}, 422, "reserved"),
    ({"name": "x1", "changes": {"gains.kp": -1}}, 422, "gains.kp"),
    ({"name": "x1", "changes": {"gains.kp": "3000"}}, 422, "gains.kp"),
    ({"name": "x1", "changes": {"gains.nope": 1}}, 422, "gains.nope"),
    ({"name": "x1", "changes": {"estimators.rls.lam": 1.5}}, 422, "lam"),
    ({"name": "x1", "changes": {"estimators.ghost.lam": 0.99}}, 422, "estimators.ghost.lam"),
    ({"name": "x1", "changes": {"profile.kind": "sine"}}, 422, "profile.kind"),
    ({"name": "x1", "changes": {"profile.duration": 0}}, 422, "profile.duration"),
    ({"name": "x1", "changes": {"compensation.source": "ghost"}}, 422, "source"),
    ({"name": "x1", "changes": {"gains.kaw": 5000.0}}, 422, "kaw"),
    ({"name": "x1", "contents": {"schema": 1}}, 422, "missing"),
    ({"name": "x1", "contents": {"schema": 2}}, 422, "missing"),
    ({"name": "x1", "contents": {}, "base": "orig"}, 422, "either"),
    ({"name": "x1", "base": "nosuch"}, 404, "nosuch"),
    ({"name": "x1", "base": "hash:zz"}, 422, "hash"),
    ({"name": "x1", "speed": 1}, 422, "speed"),
]


@pytest.mark.parametrize(
    ("body", "status", "needle"), BAD_SAVES, ids=[json.dumps(b) for b, _, _ in BAD_SAVES]
)
def test_bad_saves_are_refused_and_save_nothing(
    stack: Stack, body: dict[str, Any], status: int, needle: str
) -> None:
    with stack.client() as c:
        _saved(stack, c, "orig")
        before = c.get(API).json()["items"]
        r = c.post(API, json=body, headers=stack.auth)
        assert r.status_code == status, r.text
        assert needle in r.text, r.text
        assert c.get(API).json()["items"] == before
        assert c.post(API, json={"name": "x1"}).status_code == 401  # no token
        assert c.get(API).json()["items"] == before


def test_a_load_that_cannot_apply_is_refused_and_changes_nothing(stack: Stack) -> None:
    with stack.client() as c:
        orig, _stiff = _pair(stack, c)
        _load(stack, c, "orig")
        doc = orig["contents"]
        kp = doc["gains"]["kp"]
        # valid documents the running stack cannot take: an estimator it does not run (with a
        # gains change that must not be sent either), another anti-windup scheme
        ghost = json.loads(json.dumps(doc))
        ghost["estimators"]["ghost"] = ghost["estimators"]["rls"]
        ghost["gains"]["kp"] = kp * 1.2
        other_aw = "clamp" if doc["gains"]["anti_windup"] != "clamp" else "none"
        aw = json.loads(json.dumps(doc))
        aw["gains"]["anti_windup"] = other_aw
        _save(stack, c, name="ghost", contents=ghost)
        _save(stack, c, name="other-aw", contents=aw)
        cases = [("ghost", 409, "ghost"), ("other-aw", 409, "anti_windup"), ("nosuch", 404, "")]
        for name, status, needle in cases:
            r = c.post(f"{API}/{name}/load", headers=stack.auth)
            assert r.status_code == status and needle in r.text, r.text
            assert _current(c)["hash"] == orig["hash"], name
        r = c.post(f"{API}/orig/load", params={"version": 999}, headers=stack.auth)
        assert r.status_code == 404 and "999" in r.text
        assert c.post(f"{API}/orig/load").status_code == 401
        # not while a move runs: it would change the loop mid-move
        mid = stack.move(c, target=0.002, duration=3.0)["id"]
        try:
            wait_until(
                lambda: c.get(f"/api/moves/{mid}").json()["state"] == "running", 10, "the move"
            )
            r = c.post(f"{API}/stiff/load", headers=stack.auth)
            assert r.status_code == 409 and "between moves" in r.text, r.text
            assert c.get("/api/controller").json()["gains"]["kp"] == kp
        finally:
            c.post("/api/moves/abort", headers=stack.auth)
        assert _current(c)["hash"] == orig["hash"]


# ---------------------------------------------------------------------------------- recorded moves
def test_each_move_carries_the_configuration_the_controller_had(stack: Stack) -> None:
    with stack.client() as c:
        orig, stiff = _pair(stack, c)
        _load(stack, c, "orig")
        m_orig = _move_recorded(stack, c, 0.002)
        assert m_orig["config_hash"] == orig["hash"]
        assert m_orig["config"] == orig["contents"]
        assert f"orig@{orig['version']}" in m_orig["config_labels"]
        _load(stack, c, "stiff")
        m_stiff = _move_recorded(stack, c, 0.0)
        assert m_stiff["config_hash"] == stiff["hash"] and m_stiff["config"] == stiff["contents"]
        # changed through the controller's own route, not a configuration: what it actually had
        kp = round(orig["contents"]["gains"]["kp"] * 1.03, 3)
        _load(stack, c, "orig")
        assert (
            c.put("/api/controller/gains", json={"kp": kp}, headers=stack.auth).status_code == 200
        )
        try:
            m_direct = _move_recorded(stack, c, 0.002)
            live = _current(c)
        finally:
            _load(stack, c, "orig")
        assert m_direct["config_hash"] == live["hash"] not in (orig["hash"], stiff["hash"])
        assert m_direct["config"]["gains"]["kp"] == kp and m_direct["config_labels"] == []
        # History: filter by configuration, and the configurations moves ran with
        listed = c.get("/api/moves", params={"config": "stiff", "limit": 500}).json()
        assert [m["id"] for m in listed["items"]] == [m_stiff["id"]] and listed["total"] == 1
        assert listed["items"][0]["config_labels"] == [f"stiff@{stiff['version']}"]
        prefix = c.get("/api/moves", params={"config_hash": stiff["hash"][:10]}).json()
        assert [m["id"] for m in prefix["items"]] == [m_stiff["id"]]
        ids = {m["id"] for m in c.get("/api/moves", params={"config": "orig"}).json()["items"]}
        assert m_orig["id"] in ids and m_stiff["id"] not in ids and m_direct["id"] not in ids
        rec = {i["hash"]: i for i in c.get(f"{API}/recorded").json()["items"]}
        assert {orig["hash"], stiff["hash"], live["hash"]} <= set(rec)
        assert f"orig@{orig['version']}" in rec[orig["hash"]]["labels"]
        assert rec[stiff["hash"]]["moves"] == 1
        for params, status in (
            ({"config": "nosuch"}, 404),
            ({"config_hash": "xyz"}, 422),
            ({"config": "orig", "config_hash": orig["hash"]}, 422),
        ):
            assert c.get("/api/moves", params=params).status_code == status, params


# ---------------------------------------------------------------------------------- CLI
def _cli(stack: Stack, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*stack.py, "config", *args],
        env=stack.env,
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_cli_save_list_show_diff_load(stack: Stack) -> None:
    with stack.client() as c:
        orig = _saved(stack, c, "orig")
        _load(stack, c, "orig")
    kp = round(orig["contents"]["gains"]["kp"] * 1.02, 3)
    r = _cli(stack, "save", "cli-a", "--set", f"gains.kp={kp}", "--note", "from the CLI")
    assert r.returncode == 0 and "saved cli-a@1" in r.stdout, r.stdout + r.stderr
    names = {i["name"] for i in json.loads(_cli(stack, "list", "--json").stdout)}
    assert {"orig", "cli-a"} <= names
    shown = json.loads(_cli(stack, "show", "cli-a", "--json").stdout)
    assert shown["contents"]["gains"]["kp"] == kp and shown["note"] == "from the CLI"
    d = json.loads(_cli(stack, "diff", "orig", "cli-a", "--json").stdout)
    assert [ch["path"] for ch in d["changes"]] == ["gains.kp"]
    r = _cli(stack, "load", "cli-a", "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    out = json.loads(r.stdout)
    assert out["matches"] and out["applied"] == {"gains": {"kp": kp}}
    with stack.client() as c:
        assert c.get("/api/controller").json()["gains"]["kp"] == kp
        api_view = c.get(f"{API}/cli-a").json()["latest"]
        assert api_view["hash"] == shown["hash"]  # the API and the CLI share the store
    r = _cli(stack, "load", "orig")
    assert r.returncode == 0 and "matches" in r.stdout, r.stdout + r.stderr
    for args, needle in (
        (("save", "bad name!"), "invalid configuration name"),
        (("save", "cli-b", "--set", "gains.kp=-1"), "gains.kp"),
        (("save", "cli-b", "--set", "nope"), "FIELD=VALUE"),
        (("load", "nosuch"), "nosuch"),
        (("diff", "orig", "cli-a@7"), "no version 7"),
    ):
        r = _cli(stack, *args)
        assert r.returncode == 2 and needle in r.stderr, (args, r.stdout, r.stderr)
    assert "cli-b" not in {i["name"] for i in json.loads(_cli(stack, "list", "--json").stdout)}
    with stack.client() as c:
        assert c.get("/api/controller").json()["gains"]["kp"] == orig["contents"]["gains"]["kp"]
