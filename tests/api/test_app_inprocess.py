"""The ASGI app in-process with a real Zenoh session on 127.0.0.1 (no rig running)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from vcmrig.api.auth import (
    AuthConfigError,
    check_bind,
    dashboard_url,
    is_loopback_host,
    resolve_token,
    token_matches,
)
from vcmrig.api.main import create_app
from vcmrig.settings import load_settings

from tests.support.procs import free_port_block

TOKEN = "inprocess-token-123"


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    static = tmp_path / "web"
    static.mkdir()
    (static / "index.html").write_text("<html><body>vcmrig dashboard</body></html>")
    settings = load_settings(
        environ={},
        zenoh={"port": free_port_block()},
        recorder={"data_dir": str(tmp_path / "data")},
        api={"static_dir": str(static), "query_timeout": 0.3, "max_body_bytes": 2048},
    )
    app = create_app(settings, token=TOKEN)
    with TestClient(app, base_url="http://127.0.0.1:8000", client=("127.0.0.1", 50000)) as c:
        yield c


def test_auth_helpers() -> None:
    assert resolve_token("", {"VCMRIG_API_TOKEN": "from-env-123"}) == ("from-env-123", "env")
    assert resolve_token("from-config", {}) == ("from-config", "config")
    token, source = resolve_token("", {})
    assert source == "generated" and len(token) >= 24
    assert resolve_token("", {})[0] != token
    with pytest.raises(AuthConfigError, match="at least"):
        resolve_token("short", {})
    assert token_matches("abc-token", "Bearer abc-token")
    assert not token_matches("abc-token", "Bearer abc-tokenX")
    assert not token_matches("abc-token", "abc-token")
    assert not token_matches("abc-token", None)
    assert is_loopback_host("127.0.0.5") and is_loopback_host("::1")
    assert not is_loopback_host("192.0.2.1") and not is_loopback_host(None)
    check_bind("127.0.0.1", allow_remote=False)
    with pytest.raises(AuthConfigError, match="allow_remote"):
        check_bind("0.0.0.0", allow_remote=False)
    check_bind("0.0.0.0", allow_remote=True)
    assert dashboard_url("127.0.0.1", 8000, "t0k") == "http://127.0.0.1:8000/?token=t0k"


def test_dashboard_docs_and_api_are_separate(client: TestClient) -> None:
    r = client.get("/")
    assert r.status_code == 200 and "vcmrig dashboard" in r.text
    assert client.get("/docs").status_code == 200
    schema = client.get("/openapi.json").json()
    assert "/api/moves" in schema["paths"] and "/api/moves/{move_id}/data.csv" in schema["paths"]
    assert client.get("/api/health").json()["ok"] is True
    r = client.get("/api/nope")
    assert r.status_code == 404 and r.headers["content-type"].startswith("application/json")


def test_display_units_are_the_configured_choice_and_the_table(client: TestClient) -> None:
    d = client.get("/api/display").json()
    assert d["units"] == "si" and d["systems"] == ["si", "mm"]
    assert d["table"]["error"]["mm"] == {"unit": "µm", "factor": 1e6}
    assert d["table"]["length"]["si"] == {"unit": "m", "factor": 1.0}


def test_write_without_token_is_401_and_without_controller_is_503(client: TestClient) -> None:
    body = {"target": 0.001, "duration": 0.05}
    r = client.post("/api/moves", json=body)
    assert r.status_code == 401 and "bearer token" in r.json()["detail"]
    r = client.post("/api/moves", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 503, r.text
    assert "controller" in r.json()["detail"]
    # validation happens before the controller is asked
    r = client.post(
        "/api/moves", json={"target": 1.0}, headers={"Authorization": f"Bearer {TOKEN}"}
    )
    assert r.status_code == 422 and "travel" in r.json()["detail"]


def test_body_limit_and_empty_history(client: TestClient) -> None:
    r = client.post(
        "/api/moves",
        content=b'{"target": 0.0, "x": "' + b"y" * 4000 + b'"}',
        headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"},
    )
    assert r.status_code == 413 and "2048" in r.json()["detail"]
    # no recorder has written yet: an empty list, not an error
    assert client.get("/api/moves").json() == {"items": [], "next_cursor": None, "total": 0}
    assert client.get("/api/moves/m1").status_code == 404


def test_websocket_hello_and_bad_channel(client: TestClient) -> None:
    with client.websocket_connect(
        "ws://127.0.0.1:8000/ws/telemetry?channels=position&rate_hz=20"
    ) as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["channels"] == ["position"]
        frame = ws.receive_json()
        assert frame["type"] == "telemetry" and frame["k"] == []
        ws.send_json({"rate_hz": 500})
        msg = ws.receive_json()
        while msg["type"] == "telemetry":
            msg = ws.receive_json()
        assert msg["type"] == "error" and "rate_hz" in msg["detail"]


def test_non_loopback_clients_need_the_token_for_reads(tmp_path: Path) -> None:
    settings = load_settings(
        environ={},
        zenoh={"port": free_port_block()},
        recorder={"data_dir": str(tmp_path / "data")},
    )
    app = create_app(settings, token=TOKEN)
    with TestClient(app, base_url="http://127.0.0.1:8000", client=("192.0.2.7", 4000)) as c:
        assert c.get("/api/moves").status_code == 401
        ok = c.get("/api/moves", headers={"Authorization": f"Bearer {TOKEN}"})
        assert ok.status_code == 200


def test_rerun_logger_is_loopback_only_and_blueprint_groups_entities() -> None:
    from vcmrig.rerun_logger import grpc_url
    from vcmrig.rerun_support import classify

    assert grpc_url("127.0.0.1:9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert grpc_url("rerun+http://localhost:9876/proxy") == "rerun+http://localhost:9876/proxy"
    with pytest.raises(ValueError, match="loopback"):
        grpc_url("192.0.2.1:9876")
    base = "/vcmrig/rig1"
    assert classify(f"{base}/controller/status/y") == "tracking"
    assert classify(f"{base}/controller/status/r") == "tracking"
    assert classify(f"{base}/controller/status/error") == "error"
    assert classify(f"{base}/controller/status/u_ff_inertia") == "command"
    assert classify(f"{base}/estimator/params/default/m") == "parameters"
    assert classify(f"{base}/rig/truth/m") == "parameters"


@pytest.mark.parametrize(
    ("method", "path", "body", "field"),
    [
        ("post", "/api/rig/scenario", {"m": 5e-324}, "m"),
        ("post", "/api/rig/scenario", {"m": 1e-12}, "m"),
        ("post", "/api/rig/scenario", {}, "at least one"),
        ("post", "/api/rig/scenario", {"mass": 0.8}, "mass"),
        ("put", "/api/controller/gains", {"kp": 1e300}, "kp"),
        ("put", "/api/controller/gains", {}, "at least one"),
        ("put", "/api/controller/profile", {"duration": 5e-324}, "duration"),
        ("post", "/api/moves", {"target": 0.001, "duration": 5e-324}, "duration"),
        ("post", "/api/moves", {"target": 0.001, "v_max": 5e-324, "a_max": 1.0}, "v_max"),
        ("put", "/api/estimators/default", {"lam": 1e-300}, "lam"),
        ("put", "/api/estimators/default", {"prefilter_tau": 5e-324}, "prefilter_tau"),
    ],
)
def test_degenerate_numbers_are_422_naming_the_field(
    client: TestClient, method: str, path: str, body: dict[str, object], field: str
) -> None:
    r = client.request(method, path, json=body, headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 422, r.text
    assert field in r.text


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"duration": 5e-324, "target": 0}, "duration"),
        ({"duration": 0.05, "target": 1e300}, "target"),
        ({"v_max": 5e-324, "a_max": 1.0, "target": 0.01}, "v_max"),
        ({"duration": 0.05, "target": 0.01, "period": 5e-324}, "period"),
    ],
)
def test_profile_preview_degenerate_query_is_422_not_500(
    client: TestClient, params: dict[str, float], field: str
) -> None:
    r = client.get("/api/profiles/cubic/preview", params=params)
    assert r.status_code == 422, r.text
    assert field in r.text
    ok = client.get("/api/profiles/cubic/preview", params={"duration": 0.001, "target": 0})
    assert ok.status_code == 200, ok.text


def test_fleet_paths_without_rigs(client: TestClient) -> None:
    """The default rig is listed before any process runs; an unknown rig is a 404 naming the
    known ones, on every per-rig path, and changes nothing."""
    r = client.get("/api/rigs")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["default_rig"] == "rig1"
    assert [x["rig_id"] for x in body["rigs"]] == ["rig1"]
    assert body["rigs"][0]["alive"]["controller"] is False
    auth = {"Authorization": f"Bearer {TOKEN}"}
    for method, path in (
        ("GET", "/api/rigs/nope"),
        ("GET", "/api/rigs/nope/moves"),
        ("POST", "/api/rigs/nope/estop"),
        ("POST", "/api/rigs/nope/moves"),
        ("GET", "/api/rigs/bad%20id/controller"),
    ):
        body_json = {"target": 0.001} if path.endswith("/moves") and method == "POST" else None
        r = client.request(method, path, headers=auth, json=body_json)
        assert r.status_code == 404, (path, r.text)
        assert "known rigs are rig1" in r.json()["detail"], r.text
    # the default rig's per-rig paths are today's (same handlers, same answers)
    a = client.get("/api/rigs/rig1/moves").json()
    b = client.get("/api/moves").json()
    assert a == b
    assert client.get("/api/rigs/rig1").json()["rig_id"] == "rig1"
    # writes need the token there too
    assert client.post("/api/rigs/rig1/estop").status_code == 401
    spec = client.get("/openapi.json").json()["paths"]
    assert "/api/rigs/{rig}/moves" in spec and "/api/rigs" in spec and "/api/rigs/estop" in spec


def test_sequences_saved_by_an_earlier_api_are_listed(client: TestClient, tmp_path: Path) -> None:
    """Cycle tests outlive the API: the list reads ``<data_dir>/experiments/*.json`` (newest
    first, other kinds and unreadable files skipped); ``moves=false`` leaves the per-move rows
    out, the sequence itself keeps them."""
    import json

    d = tmp_path / "data" / "experiments"
    d.mkdir(parents=True, exist_ok=True)
    base = {"progress": 1.0, "step": "done", "finished_at": None, "error": None, "request": {}}
    for i, created in enumerate((100.0, 200.0)):
        job = {**base, "id": f"x{i}-seq", "kind": "sequence", "state": "done"}
        job["created_at"] = created
        job["result"] = {"moves": [{"move_id": f"m{i}"}], "statistics": {"passed": True}}
        (d / f"x{i}-seq.json").write_text(json.dumps(job))
    friction = {**base, "id": "x9-fr", "kind": "friction", "state": "done", "created_at": 300.0}
    (d / "x9-fr.json").write_text(json.dumps(friction))
    (d / "x8-bad.json").write_text("{not json")
    items = client.get("/api/sequences", params={"moves": "false"}).json()["items"]
    assert [j["id"] for j in items] == ["x1-seq", "x0-seq"]
    assert items[0]["result"] == {"statistics": {"passed": True}}
    full = client.get("/api/sequences").json()["items"]
    assert full[0]["result"]["moves"] == [{"move_id": "m1"}]
    assert client.get("/api/sequences/x0-seq").json()["result"]["moves"] == [{"move_id": "m0"}]
    assert client.get("/api/sequences", params={"limit": 1}).json()["items"][0]["id"] == "x1-seq"
    assert client.get("/api/sequences", params={"limit": 0}).status_code == 422
