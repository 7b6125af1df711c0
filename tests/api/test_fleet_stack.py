"""A fleet on loopback: ``vcmrig up --rigs 3 --api`` (a router, three rig/controller sets in
client mode, one recorder and one API). Moves on the three rigs run concurrently through
``POST /api/rigs/{rig}/moves`` and each is recorded under its own rig; an e-stop of one rig
leaves the others running."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import websockets

from tests.api.apistack import Stack
from tests.support.procs import wait_until

pytestmark = pytest.mark.integration

RIGS = ("rig1", "rig2", "rig3")
FINAL = ("done", "aborted", "failed")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("fleet"), mode="lockstep")
    try:
        s.start_fleet(3)
        yield s
    finally:
        s.stop()


def _move(c: httpx.Client, s: Stack, rid: str, target: float) -> dict[str, Any]:
    r = c.post(f"/api/rigs/{rid}/moves", json={"target": target, "duration": 0.1}, headers=s.auth)
    assert r.status_code == 202, (rid, r.text)
    return dict(r.json())


def test_concurrent_moves_are_recorded_under_their_rig(fleet: Stack) -> None:
    targets = {"rig1": 0.002, "rig2": -0.003, "rig3": 0.004}
    with fleet.client() as c:
        ids = {rid: _move(c, fleet, rid, targets[rid])["id"] for rid in RIGS}
        assert len(set(ids.values())) == 3  # ids are unique across the fleet

        def finished(rid: str) -> dict[str, Any] | None:
            r = c.get(f"/api/rigs/{rid}/moves/{ids[rid]}")
            if r.status_code != 200:
                return None
            mv = r.json()
            done = mv["state"] in FINAL and mv["recording"]["status"] in ("complete", "incomplete")
            return mv if done else None

        moves = {rid: wait_until(lambda r=rid: finished(r), 60.0, f"{rid}'s move") for rid in RIGS}
        for rid, mv in moves.items():
            assert mv["state"] == "done", (rid, mv)
            assert mv["rig_id"] == rid
            assert mv["request"]["target"] == pytest.approx(targets[rid])
            assert mv["recording"]["samples"]["state"] > 100  # 0.1 s at 1 kHz, and more
            # recorded under its own rig, listed there only
            listed = c.get(f"/api/rigs/{rid}/moves").json()["items"]
            assert [m["id"] for m in listed] == [ids[rid]], (rid, listed)
            # the rig reached its own target, not another rig's
            status = c.get("/api/rigs").json()["rigs"]
            y = next(r["position"] for r in status if r["rig_id"] == rid)
            assert y == pytest.approx(targets[rid], abs=5e-5), (rid, y)
        rig1 = next(r for r in c.get("/api/rigs").json()["rigs"] if r["rig_id"] == "rig1")
        assert rig1["m_true"] == pytest.approx(0.5) and rig1["b_true"] == pytest.approx(5.0)
        assert rig1["m"] is None and rig1["params_source"] is None  # no estimator in this fleet
        # another rig's move is not found under this rig
        r = c.get(f"/api/rigs/rig2/moves/{ids['rig1']}")
        assert r.status_code == 404 and "rig1" in r.json()["detail"]
        # today's paths are the default rig's (rig1)
        assert [m["id"] for m in c.get("/api/moves").json()["items"]] == [ids["rig1"]]
        assert c.get(f"/api/moves/{ids['rig3']}").json()["rig_id"] == "rig3"


def test_estop_of_one_rig_leaves_the_others_running(fleet: Stack) -> None:
    with fleet.client() as c:
        r = c.post("/api/rigs/rig2/estop", headers=fleet.auth)
        assert r.status_code == 200, r.text

        def states() -> dict[str, dict[str, Any]]:
            return {x["rig_id"]: x for x in c.get("/api/rigs").json()["rigs"]}

        wait_until(lambda: states()["rig2"]["estop"], 20.0, "rig2 e-stopped")
        # the others still move (and their controllers are not in e-stop)
        ids = {rid: _move(c, fleet, rid, 0.001)["id"] for rid in ("rig1", "rig3")}
        for rid, mid in ids.items():
            mv = fleet.wait_move(c, mid, timeout=60.0, recorded=False)
            assert mv["state"] == "done", (rid, mv)
        # the listing's controller state comes from a later status sample than the move's end
        wait_until(
            lambda: all(states()[r]["controller_state"] == "idle" for r in ("rig1", "rig3")),
            20.0,
            "rig1 and rig3 idle",
        )
        st = states()
        assert not st["rig1"]["estop"] and not st["rig3"]["estop"]
        assert st["rig1"]["controller_state"] == st["rig3"]["controller_state"] == "idle"
        assert st["rig2"]["estop"]
        # rig2 refuses a move until it is reset: nothing is queued there
        r = c.post("/api/rigs/rig2/moves", json={"target": 0.001}, headers=fleet.auth)
        assert r.status_code == 409, r.text
        assert c.post("/api/rigs/rig2/reset", headers=fleet.auth).status_code == 200
        wait_until(lambda: not states()["rig2"]["estop"], 20.0, "rig2 reset")


def test_unknown_rig_is_404(fleet: Stack) -> None:
    with fleet.client() as c:
        r = c.post("/api/rigs/rig9/moves", json={"target": 0.001}, headers=fleet.auth)
        assert r.status_code == 404
        assert "rig1, rig2, rig3" in r.json()["detail"]


def test_fleet_table(fleet: Stack) -> None:
    """The supervisor's table names each rig's processes, each in client mode via the router."""
    out = fleet.procs["up"].output()
    for rid in RIGS:
        assert f"{rid}/rig" in out and f"{rid}/controller" in out
    assert "3 rigs through router tcp/127.0.0.1:" in out and "lockstep" in out


async def _ws_positions(url: str, n: int = 3, timeout: float = 20.0) -> list[float]:
    ys: list[float] = []
    async with websockets.connect(url) as ws:
        hello = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        assert hello["type"] == "hello"
        frames = 0
        while frames < n:
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout))
            if msg.get("type") == "telemetry" and msg["position"]["y"]:
                ys.extend(msg["position"]["y"])
                frames += 1
    return ys


def test_websocket_telemetry_per_rig(fleet: Stack) -> None:
    """``/ws/telemetry?rig=<id>`` streams that rig's samples (its position, not another's);
    an unknown rig closes the socket with the reason."""
    base = fleet.url.replace("http", "ws") + "/ws/telemetry?channels=position&rate_hz=20"
    with fleet.client() as c:
        moved = {"rig1": 0.003, "rig2": -0.002}
        for rid, target in moved.items():
            fleet.wait_move(c, _move(c, fleet, rid, target)["id"], timeout=60.0, recorded=False)
    for rid, target in moved.items():
        ys = asyncio.run(_ws_positions(f"{base}&rig={rid}"))
        assert min(ys) == pytest.approx(target, abs=5e-5), rid
        assert max(ys) == pytest.approx(target, abs=5e-5), rid

    async def unknown() -> str:
        async with websockets.connect(f"{base}&rig=rig9") as conn:
            try:
                await asyncio.wait_for(conn.recv(), 10)
            except websockets.ConnectionClosed as exc:
                return str(exc.rcvd.reason if exc.rcvd else "")
        return ""

    assert "no rig 'rig9'" in asyncio.run(unknown())
