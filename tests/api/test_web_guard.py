"""Host and Origin checks against the real API process (uvicorn on 127.0.0.1, no rig needed):
DNS rebinding (a foreign Host) is refused, a foreign browser Origin needs the token, for REST and
for the telemetry WebSocket alike."""

from __future__ import annotations

import asyncio
import base64
import json
import os
import socket
from collections.abc import Iterator

import httpx
import pytest
import websockets

from tests.api.apistack import TOKEN, Stack

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    s = Stack(
        tmp_path_factory.mktemp("guard"),
        extra_env={
            "VCMRIG_API__ALLOWED_HOSTS": '["lab-pc"]',
            "VCMRIG_API__ALLOWED_ORIGINS": '["http://ops.example:9000"]',
        },
    )
    try:
        s.start_api().wait_ready()
        yield s
    finally:
        s.stop()


def _get(api: Stack, path: str, **headers: str) -> httpx.Response:
    with httpx.Client(base_url=api.url, timeout=30.0) as c:
        return c.get(path, headers=headers)


@pytest.mark.parametrize(
    ("host", "status"),
    [
        ("127.0.0.1:{port}", 200),
        ("localhost:{port}", 200),
        ("[::1]:{port}", 200),
        ("lab-pc:{port}", 200),  # api.allowed_hosts
        ("evil.example:{port}", 400),  # DNS rebinding: the attacker's name resolving to 127.0.0.1
        ("127.0.0.1.evil.example", 400),
    ],
)
def test_host_header_is_checked(api: Stack, host: str, status: int) -> None:
    r = _get(api, "/api/moves", Host=host.format(port=api.api_port))
    assert r.status_code == status, r.text
    if status == 400:
        assert "allowed_hosts" in r.json()["detail"]


@pytest.mark.parametrize(
    ("origin", "host", "status"),
    [
        (None, None, 200),  # not a browser (curl, scripts)
        ("http://127.0.0.1:5173", None, 200),  # loopback origin
        ("http://localhost:{port}", None, 200),
        ("http://ops.example:9000", None, 200),  # api.allowed_origins
        ("http://lab-pc:{port}", "lab-pc:{port}", 200),  # the API's own origin
        ("http://evil.example", None, 403),
        ("http://lab-pc:{port}", None, 403),  # not the Host it was sent to
        ("null", None, 403),
    ],
)
def test_foreign_origin_needs_the_token(
    api: Stack, origin: str | None, host: str | None, status: int
) -> None:
    headers = {}
    if origin is not None:
        headers["Origin"] = origin.format(port=api.api_port)
    if host is not None:
        headers["Host"] = host.format(port=api.api_port)
    r = _get(api, "/api/profiles", **headers)
    assert r.status_code == status, r.text
    if status == 403:
        assert "foreign" in r.json()["detail"]
        ok = _get(api, "/api/profiles", Authorization=f"Bearer {TOKEN}", **headers)
        assert ok.status_code == 200, ok.text


async def _hello(url: str, origin: str | None) -> dict[str, object]:
    kw = {"origin": origin} if origin else {}
    async with websockets.connect(url, **kw) as ws:  # type: ignore[arg-type]
        return dict(json.loads(await asyncio.wait_for(ws.recv(), 10)))


def test_websocket_from_a_foreign_origin_needs_the_token(api: Stack) -> None:
    ws = api.url.replace("http", "ws") + "/ws/telemetry?channels=status"
    assert asyncio.run(_hello(ws, None))["type"] == "hello"
    assert asyncio.run(_hello(ws, "http://127.0.0.1:8000"))["type"] == "hello"
    with pytest.raises(websockets.InvalidStatus) as err:
        asyncio.run(_hello(ws, "http://evil.example"))
    assert err.value.response.status_code == 403
    with pytest.raises(websockets.InvalidStatus):
        asyncio.run(_hello(f"{ws}&token=wrong-token-123", "http://evil.example"))
    hello = asyncio.run(_hello(f"{ws}&token={TOKEN}", "http://evil.example"))
    assert hello["type"] == "hello"


def _raw_handshake(api: Stack, host: str) -> bytes:
    with socket.create_connection(("127.0.0.1", api.api_port), timeout=10) as sock:
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall(
            (
                f"GET /ws/telemetry HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        return sock.recv(1024)


def test_websocket_with_a_rebinding_host_is_refused(api: Stack) -> None:
    assert _raw_handshake(api, f"127.0.0.1:{api.api_port}").startswith(b"HTTP/1.1 101")
    assert _raw_handshake(api, "evil.example").startswith(b"HTTP/1.1 403")


def test_refusals_are_counted_in_the_rig_status(api: Stack) -> None:
    before = _get(api, "/api/rig").json()["telemetry"]
    assert _get(api, "/api/rig", Host="evil.example").status_code == 400
    assert _get(api, "/api/rig", Origin="http://evil.example").status_code == 403
    after = _get(api, "/api/rig").json()["telemetry"]
    assert after["guard_refused_host"] == before["guard_refused_host"] + 1
    assert after["guard_refused_origin"] == before["guard_refused_origin"] + 1
