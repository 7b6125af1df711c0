"""The operator API against the real stack: rig, controller, estimator, recorder, API processes."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import os
import signal
import socket
import sqlite3
import subprocess
import time
from pathlib import Path
from typing import Any

import httpx
import hypothesis
import pytest
import schemathesis
import websockets
from hypothesis import HealthCheck, Phase
from vcmrig.recorder.export import read_csv
from vcmrig.recorder.store import StoreReader, decode_sample

from tests.api.apistack import TOKEN, Stack
from tests.support.experiments import assert_frf_matches_truth, assert_friction_matches_truth
from tests.support.procs import Proc, wait_until

pytestmark = pytest.mark.integration


@pytest.fixture(autouse=True)
def _operational(stack: Stack) -> None:
    """Each test starts on an idle, fault-free stack (a failed test must not cascade)."""
    stack.wait_operational()


def _db(stack: Stack) -> Path:
    return stack.data / "vcmrig.sqlite"


def _moves_total(c: httpx.Client) -> int:
    return int(c.get("/api/moves").json()["total"])


# ---------------------------------------------------------------------------------- moves
def test_move_end_to_end_with_metrics_and_complete_recording(stack: Stack) -> None:
    with stack.client() as c:
        # one move: the recorder recovers any samples a host stall made it miss (lossless
        # recording), so the recording is complete
        target = 0.004
        acc = stack.move(c, target=target, profile="quintic", duration=0.05)
        assert acc["state"] in ("queued", "running")
        assert acc["links"]["data_csv"] == f"/api/moves/{acc['id']}/data.csv"
        seen_running = False

        def finished(mid: str = acc["id"]) -> dict[str, Any] | None:
            nonlocal seen_running
            last = c.get(f"/api/moves/{mid}").json()
            seen_running |= last["state"] == "running"
            if last["state"] in ("done", "aborted", "failed") and last["recording"]["status"] in (
                "complete",
                "incomplete",
            ):
                return dict(last)
            return None

        move = wait_until(finished, 20, "the move to be done and recorded", interval=0.005)
        assert move["state"] == "done", move
        assert move["recording"]["status"] == "complete", move["recording"]
    assert move["request"]["target"] == target and move["request"]["profile"] == "quintic"
    metrics = move["metrics"]
    for key in ("rms_error", "max_error", "settling_time", "overshoot", "final_error"):
        assert key in metrics and metrics[key] is not None, key
    assert metrics["settled"] is True
    assert abs(metrics["final_error"]) < 2e-5
    rec = move["recording"]
    assert rec["complete"] and rec["gaps"] == []
    n = rec["k_last"] - rec["k_first"] + 1
    T = move["period"]
    # window = pre-trigger + move + settle + post-settle, every sample of the dense streams
    assert rec["k_first"] == move["k_start"] - round(0.02 / T)
    assert rec["k_last"] == move["k_end"] + round(0.05 / T)
    for stream in ("state", "command", "status"):
        assert rec["samples"][stream] == n, stream
    assert seen_running or move["k_end"] - move["k_start"] < 100


def test_moves_list_is_newest_first_and_paginated(stack: Stack) -> None:
    with stack.client() as c:
        ids = [stack.move(c, target=t, duration=0.03)["id"] for t in (0.001, 0.002, 0.003)]
        for mid in ids:
            stack.wait_move(c, mid)
        page = c.get("/api/moves", params={"limit": 2}).json()
        assert [m["id"] for m in page["items"][:2]] == [ids[2], ids[1]]
        assert page["next_cursor"] is not None
        page2 = c.get("/api/moves", params={"limit": 2, "cursor": page["next_cursor"]}).json()
        assert page2["items"][0]["id"] == ids[0]


BAD_BODIES: list[tuple[str, Any, str]] = [
    ("out of travel", {"target": 0.5, "duration": 0.05}, "travel"),
    ("unknown profile", {"target": 0.001, "profile": "sine", "duration": 0.05}, "profile"),
    ("negative duration", {"target": 0.001, "duration": -0.05}, "duration"),
    ("zero duration", {"target": 0.001, "duration": 0}, "duration"),
    ("string target", {"target": "0.001", "duration": 0.05}, "target"),
    ("bool target", {"target": True}, "target"),
    ("missing target", {"duration": 0.05}, "target"),
    ("unknown field", {"target": 0.001, "speed": 3}, "speed"),
    ("both duration and limits", {"target": 0.001, "duration": 0.05, "v_max": 0.1}, "either"),
    ("half the limits", {"target": 0.001, "v_max": 0.1}, "a_max"),
    (
        "jerk on cubic",
        {"target": 0.001, "profile": "cubic", "v_max": 0.1, "a_max": 1, "j_max": 5},
        "j_max",
    ),
    (
        "scurve without jerk",
        {"target": 0.001, "profile": "scurve", "v_max": 0.1, "a_max": 1},
        "j_max",
    ),
    ("not an object", [1, 2], "object"),
]


@pytest.mark.parametrize(("name", "body", "word"), BAD_BODIES, ids=[b[0] for b in BAD_BODIES])
def test_invalid_moves_are_422_with_reason_and_nothing_moves(
    stack: Stack, name: str, body: Any, word: str
) -> None:
    with stack.client() as c:
        before = _moves_total(c)
        k0 = c.get("/api/rig").json()["loop"].get("k", 0)
        r = c.post("/api/moves", json=body, headers=stack.auth)
        assert r.status_code == 422, (name, r.text)
        text = json.dumps(r.json()).lower()
        assert word.lower() in text, (name, r.text)
        assert "detail" in r.json()
        time.sleep(0)  # no wait needed: a refused request never reaches the controller
        st = c.get("/api/rig").json()
        assert st["controller_state"] == "idle", name
        assert st["loop"].get("k", 0) >= k0
        assert _moves_total(c) == before


@pytest.mark.parametrize(
    "raw", [b'{"target": NaN, "duration": 0.05}', b'{"target": Infinity}', b"{", b""]
)
def test_non_finite_and_malformed_json_are_422(stack: Stack, raw: bytes) -> None:
    with stack.client() as c:
        r = c.post(
            "/api/moves",
            content=raw,
            headers={**stack.auth, "Content-Type": "application/json"},
        )
        assert r.status_code == 422, r.text
        assert r.json()["message"]


def test_oversize_body_is_413(stack: Stack) -> None:
    with stack.client() as c:
        body = b'{"target": 0.001, "pad": "' + b"x" * 70_000 + b'"}'
        r = c.post(
            "/api/moves", content=body, headers={**stack.auth, "Content-Type": "application/json"}
        )
        assert r.status_code == 413
        assert "too large" in r.json()["detail"]


def test_writes_need_the_token(stack: Stack) -> None:
    with stack.client() as c:
        before = _moves_total(c)
        for headers in ({}, {"Authorization": "Bearer wrong-token-xyz"}, {"Authorization": TOKEN}):
            r = c.post("/api/moves", json={"target": 0.001, "duration": 0.05}, headers=headers)
            assert r.status_code == 401, r.text
            assert r.headers["www-authenticate"] == "Bearer"
            assert "token" in r.json()["detail"]
        for path in ("/api/rig/estop", "/api/rig/reset", "/api/moves/abort"):
            assert c.post(path).status_code == 401
        assert c.put("/api/controller/gains", json={"kp": 1.0}).status_code == 401
        assert _moves_total(c) == before
        assert c.get("/api/rig").json()["controller_state"] == "idle"
        # reads are open on loopback
        assert c.get("/api/moves").status_code == 200


def test_busy_rig_queues_and_abort(stack: Stack) -> None:
    with stack.client() as c:
        # long enough that the abort lands while it runs (an abort naming a move that has ended
        # is refused: tests/runtime test_abort_with_a_move_id_leaves_the_next_move_alone)
        a = stack.move(c, target=0.01, profile="cubic", duration=1.0)
        b = stack.move(c, target=0.0, profile="cubic", duration=0.05)
        assert b["queued_position"] >= 1 and b["state"] == "queued"
        wait_until(
            lambda: c.get(f"/api/moves/{a['id']}").json()["state"] == "running", 10, "running"
        )
        r = c.post(f"/api/moves/{a['id']}/abort", headers=stack.auth)
        assert r.status_code == 200, r.text
        ma = stack.wait_move(c, a["id"])
        mb = c.get(f"/api/moves/{b['id']}").json()
        assert ma["state"] == "aborted"
        assert mb["state"] == "aborted"  # cleared from the queue
        stack.wait_operational()
        m = stack.wait_move(c, stack.move(c, target=0.0, duration=0.3)["id"])
        assert m["state"] == "done"


def test_a_queued_move_reports_the_controllers_plan(stack: Stack) -> None:
    """The servo starts a queued move where the queue ahead of it ends: the 202 reply gives
    that start and the duration planned from it (the API used to plan from the current
    position), and the move's life (queued, running, done) comes from the controller's events."""
    from vcmrig.core.profiles import make_profile

    with stack.client() as c:
        stack.wait_operational()
        a = stack.move(c, target=0.004, profile="cubic", duration=0.4)
        b = stack.move(c, target=-0.002, profile="trapezoid", v_max=0.05, a_max=2.0)
        assert b["state"] == "queued" and b["queued_position"] == 1, b
        assert a["duration"] == pytest.approx(0.4)
        assert b["start"] == pytest.approx(0.004, abs=1e-12), b  # a's target, not where it is
        plan = make_profile("trapezoid", b["start"], b["target"], None, 0.05, 2.0, None)
        assert b["duration"] == pytest.approx(plan.duration, rel=1e-12), b
        moved = stack.wait_move(c, b["id"], timeout=30)
        assert moved["state"] == "done", moved
        assert moved["request"]["start"] == pytest.approx(b["start"], abs=1e-12)
        assert moved["request"]["duration"] == pytest.approx(b["duration"], rel=1e-12)
        assert moved["request"]["profile"] == "trapezoid"
        events = c.get(f"/api/moves/{b['id']}").json()
        assert events["k_start"] is not None and events["k_end"] is not None


# ---------------------------------------------------------------------------------- export
def test_csv_export_round_trip_matches_the_database(stack: Stack) -> None:
    with stack.client() as c:
        mid = stack.move(c, target=0.002, profile="trapezoid", duration=0.04)["id"]
        move = stack.wait_move(c, mid)
        r = c.get(f"/api/moves/{mid}/data.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert r.headers["x-recording-status"] == "complete"
    header, rows = read_csv(r.text)
    col = {h: i for i, h in enumerate(header)}
    rec = move["recording"]
    assert len(rows) == rec["k_last"] - rec["k_first"] + 1
    reader = StoreReader(_db(stack))
    state = dict(reader.iter_samples(mid, "state"))
    status = dict(reader.iter_samples(mid, "status"))
    command = dict(reader.iter_samples(mid, "command"))
    for row in rows:
        k = int(row[col["k"]])
        assert row[col["state.y"]] == state[k]["y"]
        assert row[col["state.u"]] == state[k]["u"]
        assert row[col["command.u"]] == command[k]["u"]
        assert row[col["status.r"]] == status[k]["r"]
        assert row[col["status.error"]] == status[k]["error"]
        assert row[col["t"]] == k * move["period"]
    # stored blobs are the wire payloads: decode to the same map
    raw = (
        sqlite3.connect(_db(stack))
        .execute("SELECT data FROM samples WHERE move_id=? AND stream='state' LIMIT 1", (mid,))
        .fetchone()[0]
    )
    assert decode_sample(raw)["k"] in state


def test_rrd_export_is_readable_by_rerun(stack: Stack, tmp_path: Path) -> None:
    from rerun.chunk import RrdReader
    from vcmrig.rerun_support import rrd_stats

    with stack.client() as c:
        mid = stack.move(c, target=0.0, duration=0.05)["id"]
        move = stack.wait_move(c, mid)
        r = c.get(f"/api/moves/{mid}/data.rrd")
    assert r.status_code == 200
    path = tmp_path / "m.rrd"
    path.write_bytes(r.content)
    assert "num_rows" in rrd_stats(path)
    chunks = {ch.entity_path: ch for ch in RrdReader(path).stream().to_chunks()}
    y = chunks["/vcmrig/rig1/state/y"]
    n = move["recording"]["k_last"] - move["recording"]["k_first"] + 1
    assert y.num_rows == n
    assert "/vcmrig/rig1/status/error" in chunks


def test_unknown_move_is_404(stack: Stack) -> None:
    with stack.client() as c:
        for path in ("/api/moves/nope", "/api/moves/nope/data.csv", "/api/moves/nope/data.rrd"):
            r = c.get(path)
            assert r.status_code == 404 and "nope" in r.json()["detail"]


# ---------------------------------------------------------------------------------- reads
def test_profiles_controller_params_rig(stack: Stack) -> None:
    with stack.client() as c:
        kinds = c.get("/api/profiles").json()
        assert [k["kind"] for k in kinds] == ["cubic", "quintic", "trapezoid", "scurve"]
        pv = c.get(
            "/api/profiles/scurve/preview",
            params={"target": 0.01, "v_max": 0.2, "a_max": 5, "j_max": 500},
        ).json()
        assert pv["p"][0] == 0.0 and math.isclose(pv["p"][-1], 0.01)
        assert max(abs(v) for v in pv["v"]) <= 0.2 + 1e-12
        bad = c.get("/api/profiles/cubic/preview", params={"target": 0.01, "duration": -1})
        assert bad.status_code == 422
        ctl = c.get("/api/controller").json()
        assert ctl["gains"]["kp"] > 0 and ctl["compensation"]["inertia"] in (True, False)
        wait_until(lambda: c.get("/api/params").json()["estimators"], 10, "parameters")
        params = c.get("/api/params").json()
        assert params["truth"]["m"] == pytest.approx(0.5)
        hist = c.get("/api/params/history", params={"estimator": "default"}).json()
        assert len(hist["k"]) > 0 and len(hist["m"]) == len(hist["k"])
        proposed = c.get("/api/controller/proposed-gains", params={"nominal": True}).json()
        assert proposed["gains"]["kp"] > 0
        rig = c.get("/api/rig").json()
        assert rig["processes"]["recorder"]["alive"] and rig["mode"] == stack.mode
        assert rig["late_command_rate"] is not None
        assert rig["loop"]["ticks_10s"] > 0 and rig["late_command_rate_10s"] is not None


def test_gains_and_compensation_round_trip(stack: Stack) -> None:
    with stack.client() as c:
        before = c.get("/api/controller").json()
        kp = before["gains"]["kp"]
        r = c.put("/api/controller/gains", json={"kp": kp * 1.01}, headers=stack.auth)
        assert r.status_code == 200, r.text
        assert c.get("/api/controller").json()["gains"]["kp"] == pytest.approx(kp * 1.01)
        assert (
            c.put("/api/controller/gains", json={"kp": kp}, headers=stack.auth).status_code == 200
        )
        assert (
            c.put("/api/controller/gains", json={"kp": -1}, headers=stack.auth).status_code == 422
        )
        r = c.put("/api/controller/compensation", json={"coulomb": False}, headers=stack.auth)
        assert r.status_code == 200
        assert c.get("/api/controller").json()["compensation"]["coulomb"] is False
        c.put("/api/controller/compensation", json={"coulomb": True}, headers=stack.auth)


def test_compensation_source_switches_between_estimators(stack: Stack) -> None:
    with stack.client() as c:
        before = c.get("/api/controller").json()["compensation"]["source"]
        assert before == "default"
        for bad, code in (("nope", 409), ("a b", 422), ("", 422), (3, 422)):
            r = c.put("/api/controller/compensation", json={"source": bad}, headers=stack.auth)
            assert r.status_code == code, r.text
            assert c.get("/api/controller").json()["compensation"]["source"] == before
        assert (
            "nope"
            in c.put(
                "/api/controller/compensation", json={"source": "nope"}, headers=stack.auth
            ).json()["detail"]
        )
        r = c.put("/api/controller/compensation", json={"source": "rls"}, headers=stack.auth)
        assert r.status_code == 200, r.text
        assert r.json()["data"]["source"] == "rls"
        try:
            # the guard takes its next accepted set from the new source (moves excite the loop)
            for target in (0.002, -0.002, 0.0):
                stack.wait_move(c, stack.move(c, target=target, duration=0.1)["id"], recorded=False)
            last: dict[str, Any] = {}

            def using_rls() -> bool:
                last.update(c.get("/api/controller").json())
                return bool(last["params_in_use"]["source"] == "rls")

            try:
                wait_until(using_rls, 15, "feedforward parameters from rls", interval=0.1)
            except AssertionError as exc:
                raise AssertionError(f"{exc}; controller: {json.dumps(last)[:2000]}") from None
        finally:
            c.put("/api/controller/compensation", json={"source": before}, headers=stack.auth)
        assert c.get("/api/controller").json()["compensation"]["source"] == before


def test_estimator_reconfigure_and_reset(stack: Stack) -> None:
    with stack.client() as c:
        ests = c.get("/api/estimators").json()["estimators"]
        assert {"default", "rls"} <= {e["name"] for e in ests}
        r = c.post("/api/estimators/rls/reset", headers=stack.auth)
        assert r.status_code == 200, r.text
        r = c.put("/api/estimators/nosuch", json={"lam": 0.99}, headers=stack.auth)
        assert r.status_code == 404 and "nosuch" in r.json()["detail"]  # code "unknown"
        r = c.put("/api/estimators/rls", json={"lam": 1.5}, headers=stack.auth)
        assert r.status_code == 422


# ---------------------------------------------------------------------------------- websocket
async def _frames(url: str, n: int, timeout: float = 10.0) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    async with websockets.connect(url) as ws:
        hello = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        assert hello["type"] == "hello"
        while len(out) < n:
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout))
            if msg.get("type") == "telemetry":
                out.append(msg)
    return out


def test_websocket_frames_channels_and_rate(stack: Stack) -> None:
    ws = stack.url.replace("http", "ws") + "/ws/telemetry"
    t0 = time.monotonic()
    frames = asyncio.run(_frames(f"{ws}?channels=position,error,params&rate_hz=20", 20))
    elapsed = time.monotonic() - t0
    assert 0.6 < elapsed < 10.0  # ~20 frames at 20 Hz: ~1 s (more on a loaded machine)
    f = frames[-1]
    assert set(f) >= {"k", "t", "position", "error", "params", "seq", "dropped"}
    assert "command" not in f and "truth" not in f
    ks = [k for fr in frames for k in fr["k"]]
    # batched: every sample (lock-step speed depends on the machine's load), in order
    assert ks == list(range(ks[0], ks[0] + len(ks))) and len(ks) > 40
    assert len(f["position"]["y"]) == len(f["k"])
    dec = asyncio.run(_frames(f"{ws}?channels=position&rate_hz=25&decimate=10", 5))
    steps = {b - a for fr in dec for a, b in zip(fr["k"], fr["k"][1:], strict=False)}
    assert steps <= {10}


def test_websocket_bad_parameters_close_with_reason(stack: Stack) -> None:
    ws = stack.url.replace("http", "ws") + "/ws/telemetry?channels=bogus"

    async def run() -> str:
        async with websockets.connect(ws) as conn:
            try:
                await asyncio.wait_for(conn.recv(), 5)
            except websockets.ConnectionClosed as exc:
                return str(exc.rcvd.reason if exc.rcvd else "")
        return ""

    assert "bogus" in asyncio.run(run())


def _stalled_ws_client(stack: Stack, path: str) -> socket.socket:
    """A WebSocket client that completes the handshake and then never reads (tiny buffer)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    sock.connect(("127.0.0.1", stack.api_port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    assert b"101" in sock.recv(1024)
    return sock


def test_slow_websocket_client_does_not_slow_others(stack: Stack) -> None:
    path = "/ws/telemetry?rate_hz=50"
    ws = stack.url.replace("http", "ws") + path
    t0 = time.monotonic()
    asyncio.run(_frames(ws, 50))
    baseline = time.monotonic() - t0  # ~1 s at 50 Hz on an idle machine
    slow = [_stalled_ws_client(stack, path) for _ in range(3)]
    try:
        t0 = time.monotonic()
        frames = asyncio.run(_frames(ws, 50))
        elapsed = time.monotonic() - t0
        assert len(frames) == 50 and elapsed < 1.5 * baseline + 0.5, (elapsed, baseline)
        assert frames[-1]["dropped"] == 0  # the healthy client loses nothing
        ks = [k for f in frames for k in f["k"]]
        assert ks == list(range(ks[0], ks[0] + len(ks)))  # and gets every sample
        with stack.client() as c:
            assert c.get("/api/rig").json()["telemetry"]["ws_clients"] >= 3
    finally:
        for sock in slow:
            sock.close()
    # (that the stalled clients' frames are dropped and counted is tested on the hub itself in
    # test_hub.py: filling the kernel socket buffers takes tens of seconds)


# ---------------------------------------------------------------------------------- experiments
def test_friction_characterisation_recovers_coulomb_and_b(stack: Stack) -> None:
    body = {"velocities": [0.02, 0.05, 0.1, 0.2], "distance": 0.04, "breakaway": True}
    with stack.client() as c:
        r = c.post("/api/experiments/friction", json=body, headers=stack.auth)
        assert r.status_code == 202, r.text
        jid = r.json()["id"]
        progress = []

        def done() -> dict[str, Any] | None:
            j = c.get(f"/api/experiments/{jid}").json()
            progress.append(j["progress"])
            return dict(j) if j["state"] in ("done", "failed", "cancelled") else None

        job = wait_until(done, 120, "the friction experiment", interval=0.2)
    assert job["state"] == "done", job["error"]
    res = job["result"]
    assert_friction_matches_truth(res)
    assert len(res["fig2"]["velocity"]) == len(res["points"]) == 8
    assert progress == sorted(progress)
    ctl = stack.client().get("/api/controller").json()
    assert ctl["compensation"]["inertia"] is True  # restored


def _experiment_job(
    c: httpx.Client, stack: Stack, kind: str, body: dict[str, Any], timeout: float
) -> dict[str, Any]:
    """Submit an experiment of ``kind`` (202) and wait (``timeout`` s) for it to end; the final
    job."""
    r = c.post(f"/api/experiments/{kind}", json=body, headers=stack.auth)
    assert r.status_code == 202, r.text
    return _wait_job(c, f"/api/experiments/{r.json()['id']}", timeout)


def _ab_job(c: httpx.Client, stack: Stack, body: dict[str, Any]) -> dict[str, Any]:
    return _experiment_job(c, stack, "ab", body, 60)


def test_ab_experiment_returns_both_metric_sets(stack: Stack) -> None:
    body = {
        "compare": "compensation",
        "moves": [{"target": 0.002, "duration": 0.1}, {"target": 0.0, "duration": 0.1}],
    }
    with stack.client() as c:
        job = _ab_job(c, stack, body)
    assert job["state"] == "done", job["error"]
    a, b = job["result"]["variants"]["A"], job["result"]["variants"]["B"]
    assert len(a["moves"]) == len(b["moves"]) == 2
    # feedforward compensation reduces the tracking error clearly
    assert b["mean"]["rms_error"] < 0.7 * a["mean"]["rms_error"]


def test_ab_experiment_refuses_a_sequence_pid_only_would_fault_on(stack: Stack) -> None:
    """A sequence PID only would trip the following-error limit with (here +-20 mm in 30 ms
    against the test stack's 5 mm limit; with the shipped 1 mm limit the old form defaults
    +-5 mm in 50 ms, tests/test_ab_precheck.py): 422 naming the prediction, nothing runs, no
    fault. The new form defaults (+-5 mm in 100 ms) run to completion."""
    old = {"compare": "compensation", "moves": [{"target": 0.005}, {"target": -0.005}]}
    with stack.client() as c:
        before = len(c.get("/api/experiments").json()["items"])
        r = c.post(
            "/api/experiments/ab",
            json={
                "compare": "compensation",
                "moves": [{"target": t, "duration": 0.03} for t in (0.02, -0.02)],
            },
            headers=stack.auth,
        )
        assert r.status_code == 422, r.text
        assert "variant A" in r.text and "following-error limit" in r.text
        assert len(c.get("/api/experiments").json()["items"]) == before
        assert c.get("/api/controller").json()["state"] != "fault"
        new = {**old, "moves": [{**mv, "duration": 0.1} for mv in old["moves"]]}
        job = _ab_job(c, stack, new)
        assert job["state"] == "done", job["error"]
        pre = job["result"]["precheck"]
        assert pre["checked"] and pre["predicted_max_error"]["A"] < 0.8 * pre["limit"]
        measured = job["result"]["variants"]["A"]["mean"]["max_error"]
        assert measured < 1e-3  # survived on the rig too
        assert measured == pytest.approx(pre["predicted_max_error"]["A"], rel=0.5)


def test_ab_experiment_estimator_vs_estimator(stack: Stack) -> None:
    moves = [{"target": 0.002, "duration": 0.1}, {"target": 0.0, "duration": 0.1}]
    with stack.client() as c:
        for bad in ({"estimator_a": "nope"}, {"estimator_a": "rls", "estimator_b": "rls"}):
            r = c.post(
                "/api/experiments/ab",
                json={"compare": "estimator", "moves": moves, **bad},
                headers=stack.auth,
            )
            assert r.status_code == 422, r.text
        body = {"compare": "estimator", "estimator_a": "rls", "estimator_b": "default"}
        job = _ab_job(c, stack, {**body, "moves": moves})
        assert job["state"] == "done", job["error"]
        res = job["result"]
        assert res["compare"] == "estimator"
        assert res["variants"]["A"]["compensation"]["source"] == "rls"
        assert res["variants"]["B"]["compensation"]["source"] == "default"
        for v in res["variants"].values():
            assert len(v["moves"]) == 2 and v["mean"]["rms_error"] > 0
        # the source in use before the run is restored
        assert c.get("/api/controller").json()["compensation"]["source"] == "default"


def test_ab_experiment_continuous_vs_discrete_feedforward(stack: Stack) -> None:
    """compare=feedforward: the exact discrete-model inverse runs on the live controller (a
    broken inverse, e.g. a sign error, would give errors of millimetres); flags restored."""
    moves = [{"target": 0.004, "duration": 0.05}, {"target": 0.0, "duration": 0.05}]
    with stack.client() as c:
        job = _ab_job(c, stack, {"compare": "feedforward", "moves": moves})
        assert job["state"] == "done", job["error"]
        res = job["result"]
        a, b = res["variants"]["A"], res["variants"]["B"]
        assert a["compensation"]["discrete"] is False and b["compensation"]["discrete"] is True
        assert len(b["moves"]) == 2
        # the bound is the docstring's: a broken inverse gives millimetres; a live run disturbed
        # by a few held commands (the API suites' rig sleeps between ticks) gives tens of um
        assert b["mean"]["max_error"] < 3.0 * a["mean"]["max_error"] + 0.2e-3
        comp = c.get("/api/controller").json()["compensation"]
        assert comp["discrete"] is False and comp["integrator_release"] is False


def _wait_job(c: httpx.Client, path: str, timeout: float = 90) -> dict[str, Any]:
    return dict(
        wait_until(
            lambda: (j := c.get(path).json())["state"] in ("done", "failed", "cancelled") and j,
            timeout,
            path,
            interval=0.1,
        )
    )


def test_sequence_runs_steps_with_dwells_and_repeats_one_recording_per_move(stack: Stack) -> None:
    body = {
        "steps": [
            {"target": 0.002, "duration": 0.05, "dwell": 0.05},
            {"target": -0.001, "profile": "quintic", "duration": 0.08},
        ],
        "repeats": 2,
    }
    with stack.client() as c:
        r = c.post("/api/sequences", json=body, headers=stack.auth)
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        job = _wait_job(c, f"/api/sequences/{sid}")
        assert job["state"] == "done", job["error"]
        res = job["result"]
        assert res["sequence_id"] == sid and res["summary"]["moves"] == 4
        assert [(m["step"], m["repeat"]) for m in res["moves"]] == [(0, 0), (1, 0), (0, 1), (1, 1)]
        ids = [m["move_id"] for m in res["moves"]]
        assert len(set(ids)) == 4
        for mid in ids:
            stack.wait_move(c, mid)  # recorded, complete
        assert res["moves"][1]["target"] == pytest.approx(-0.001)
        assert all(m["max_error"] < 1e-3 for m in res["moves"])
        listed = c.get("/api/sequences").json()["items"]
        assert sid in [j["id"] for j in listed]
        # cycle statistics over the repeats, no limits given: no verdict
        stats = res["statistics"]
        assert res["passed"] is None and stats["units"]["settling_time"] == "s"
        rms = stats["overall"]["rms_error"]
        assert rms["n"] == 4 and rms["n_nan"] == 0 and rms["worst"] >= rms["p95"] >= rms["best"]
        assert rms["worst"] == pytest.approx(max(m["rms_error"] for m in res["moves"]))
        assert [st["max_error"]["n"] for st in stats["per_step"]] == [2, 2]
        assert sum(rms["hist"]["counts"]) == 4


def test_sequence_cli_runs_a_cycle_test_through_the_api(stack: Stack) -> None:
    """``vcmrig sequence``: exit 0 when the limits hold, 1 when not, 2 when refused."""
    base = [*stack.py, "sequence", "--api", stack.url, "--token", TOKEN]
    steps = ["--step", "0.002:0.05:0.02", "--step", "0.0:0.05"]

    def run(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*base, *extra], env=stack.env, capture_output=True, text=True, timeout=180,
            check=False,
        )  # fmt: skip

    ok = run(*steps, "--repeats", "2", "--limit", "max_error=0.005")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "4 moves" in ok.stdout and "PASSED" in ok.stdout and "4/4" in ok.stdout, ok.stdout
    bad = run(*steps, "--limit", "rms_error=1e-12", "--json")
    assert bad.returncode == 1, bad.stdout + bad.stderr
    out = json.loads(bad.stdout.strip().splitlines()[-1])
    assert out["result"]["passed"] is False and out["state"] == "done"
    refused = run("--step", "0.5")  # outside the soft limit: 422, nothing runs
    assert refused.returncode == 2 and "422" in refused.stderr, refused.stderr


def test_cycle_test_limits_give_a_verdict_and_bad_limits_are_refused(stack: Stack) -> None:
    steps = [{"target": 0.002, "duration": 0.05}, {"target": 0.0, "duration": 0.05}]
    with stack.client() as c:
        for bad in ({"max_error": -1.0}, {"nope": 1.0}, {"settling_time": "fast"}):
            r = c.post("/api/sequences", json={"steps": steps, "limits": bad}, headers=stack.auth)
            assert r.status_code == 422, (bad, r.text)
        limits = {"max_error": 0.005, "rms_error": 1e-12}  # generous, and impossible
        r = c.post(
            "/api/sequences", json={"steps": steps, "repeats": 2, "limits": limits},
            headers=stack.auth,
        )  # fmt: skip
        assert r.status_code == 202, r.text
        job = _wait_job(c, f"/api/sequences/{r.json()['id']}")
    assert job["state"] == "done", job["error"]
    res = job["result"]
    overall = res["statistics"]["overall"]
    assert overall["max_error"]["passed"] is True and overall["max_error"]["n_pass"] == 4
    assert overall["rms_error"]["passed"] is False and overall["rms_error"]["n_pass"] == 0
    assert overall["settling_time"]["passed"] is None  # no limit given
    assert res["passed"] is False and res["statistics"]["limits"] == limits


def test_sequence_from_a_scenario_and_bad_requests(stack: Stack) -> None:
    with stack.client() as c:
        for bad in (
            {},
            {"steps": [{"target": 0.0}], "scenario": "default"},
            {"scenario": "no_such_scenario"},
            {"scenario": "../etc"},
            {"steps": [{"target": 0.5}]},
            {"steps": [{"target": 0.0, "dwell": -1}]},
        ):
            r = c.post("/api/sequences", json=bad, headers=stack.auth)
            assert r.status_code == 422, (bad, r.text)
        r = c.post("/api/sequences", json={"scenario": "default", "repeats": 1}, headers=stack.auth)
        assert r.status_code == 202, r.text
        job = _wait_job(c, f"/api/sequences/{r.json()['id']}")
        assert job["state"] == "done", job["error"]
        assert job["result"]["summary"]["moves"] == 3  # the default scenario's three moves


def test_sequence_abort_stops_the_running_move(stack: Stack) -> None:
    body = {"steps": [{"target": 0.01, "duration": 2.0}, {"target": 0.0}], "repeats": 3}
    with stack.client() as c:
        wait_until(
            lambda: c.get("/api/controller").json()["state"] == "idle", 10, "no earlier move"
        )
        before = {m["id"] for m in c.get("/api/moves", params={"limit": 5}).json()["items"]}
        sid = c.post("/api/sequences", json=body, headers=stack.auth).json()["id"]

        def first_move_running() -> bool:
            items = c.get("/api/moves", params={"limit": 5}).json()["items"]
            new = [m for m in items if m["id"] not in before]
            return bool(new) and c.get("/api/controller").json()["state"] == "moving"

        # the sequence's own move (a newer id than any before it), not an earlier test's
        wait_until(first_move_running, 30, "the sequence's first move")
        r = c.post(f"/api/sequences/{sid}/abort", headers=stack.auth)
        assert r.status_code == 200, r.text
        job = _wait_job(c, f"/api/sequences/{sid}")
        assert job["state"] == "cancelled"
        assert len(job["result"]["moves"]) == 0  # the aborted move is not a finished one
        wait_until(
            lambda: c.get("/api/controller").json()["state"] == "idle", 10, "controller idle"
        )
        newest = c.get("/api/moves", params={"limit": 1}).json()["items"][0]
        wait_until(
            lambda: c.get(f"/api/moves/{newest['id']}").json()["state"] != "running",
            10,
            "the aborted move's end",
        )
        assert c.get(f"/api/moves/{newest['id']}").json()["state"] == "aborted"


def _frf_job(c: httpx.Client, stack: Stack, body: dict[str, Any]) -> dict[str, Any]:
    return _experiment_job(c, stack, "frf", body, 90)


def test_frf_bad_excitation_is_422_and_nothing_runs(stack: Stack) -> None:
    with stack.client() as c:
        before = len(c.get("/api/experiments").json()["items"])
        bad = (
            {"f_hi": 900.0},
            {"f_lo": 0.1},
            {"kind": "chirp"},
            {"amplitude": -1.0},
            {"periods": 90},
        )
        for exc in bad:
            r = c.post("/api/experiments/frf", json={"excitation": exc}, headers=stack.auth)
            assert r.status_code == 422, r.text
        assert len(c.get("/api/experiments").json()["items"]) == before


def test_frf_simulation_job_matches_the_model(stack: Stack) -> None:
    """source=simulation: the API process runs the excitation on the in-process loop."""
    body = {"source": "simulation", "excitation": {"amplitude": 40e-6, "periods": 4}}
    with stack.client() as c:
        job = _frf_job(c, stack, body)
    assert job["state"] == "done", job["error"]
    res = job["result"]
    assert res["source"] == "simulation" and len(res["measured"]["f"]) == 50
    pm_pred = res["predicted_metrics"]["phase_margin_deg"]
    assert abs(res["measured_metrics"]["phase_margin_deg"] - pm_pred) < 3.0


def test_frf_live_job_on_the_stack(stack: Stack) -> None:
    """The excitation runs as a move on the live controller; the plant FRF from the status
    samples agrees with the emulator's true G(z) above 10 Hz (Coulomb friction bends the
    lowest lines), and the compensation flags are restored."""
    body = {"excitation": {"amplitude": 40e-6, "periods": 4}}
    with stack.client() as c:
        job = _frf_job(c, stack, body)
        assert job["state"] == "done", job["error"]
        res = job["result"]
        assert res["source"] == "live" and res["move_id"]
        assert_frf_matches_truth(res)
        assert c.get("/api/controller").json()["compensation"]["inertia"] is True
        assert c.get(f"/api/moves/{res['move_id']}").status_code == 200


# ---------------------------------------------------------------------------------- rerun logger
def test_rerun_logger_writes_batched_live_rrd(stack: Stack, tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    out = tmp_path / "live.rrd"
    logger = Proc(
        "rerun",
        [*stack.py, "rerun-logger", "--address", "", "--save", str(out)],
        stack.env,
        "READY rerun-logger",
    )
    try:
        logger.wait_ready()
        with stack.client() as c:
            stack.wait_move(c, stack.move(c, target=0.003, duration=0.05)["id"], recorded=False)
            rig = c.get("/api/rig").json()
            assert rig["processes"]["rerun-logger"]["alive"]
    finally:
        assert logger.stop(signal.SIGTERM) == 0, logger.output()
    chunks = RrdReader(out).stream().to_chunks()
    paths = {ch.entity_path for ch in chunks}
    assert "/vcmrig/rig1/controller/status/error" in paths
    err = [ch for ch in chunks if ch.entity_path == "/vcmrig/rig1/controller/status/error"]
    assert len(err) >= 1 and sum(ch.num_rows for ch in err) > 50


def test_rerun_logger_save_only_without_a_viewer(stack: Stack, tmp_path: Path) -> None:
    """`--save` with the configured viewer address not listening (regression: it said READY,
    wrote ~2 samples/s per field and hung in flush() on SIGTERM): the file gets every sample
    and SIGTERM ends it promptly."""
    from rerun.chunk import RrdReader

    out = tmp_path / "save-only.rrd"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        nobody = s.getsockname()[1]  # closed again: nothing listens there
    env = {**stack.env, "VCMRIG_RERUN__ADDRESS": f"127.0.0.1:{nobody}"}
    logger = Proc(
        "rerun", [*stack.py, "rerun-logger", "--save", str(out)], env, "READY rerun-logger"
    )
    try:
        logger.wait_ready()
        assert "viewer=none" in logger.ready_line, logger.ready_line
        t0 = time.monotonic()
        with stack.client() as c:
            stack.wait_move(c, stack.move(c, target=0.002, duration=0.05)["id"], recorded=False)
        wait_until(lambda: time.monotonic() - t0 > 2.0, 10, "two seconds of logging")
        elapsed = time.monotonic() - t0
    finally:
        t_stop = time.monotonic()
        rc = logger.stop(signal.SIGTERM, timeout=20.0)
        stop_s = time.monotonic() - t_stop
    assert rc == 0, logger.output()
    assert stop_s < 10.0, f"SIGTERM took {stop_s:.1f} s"
    chunks = RrdReader(out).stream().to_chunks()
    err = [ch for ch in chunks if ch.entity_path == "/vcmrig/rig1/controller/status/error"]
    rows = sum(ch.num_rows for ch in err)
    # 1 kHz status: at least a third of the samples of the logged span (loaded CI machines)
    assert rows > 0.33 * 1000 * elapsed, (rows, elapsed)


# ---------------------------------------------------------------------------------- restarts
def test_recordings_survive_an_api_restart(stack: Stack) -> None:
    with stack.client() as c:
        mid = stack.move(c, target=0.001, duration=0.05)["id"]
        before = stack.wait_move(c, mid)
    assert stack.procs["api"].stop() == 0
    stack.start_api().wait_ready()
    with stack.client() as c:
        after = c.get(f"/api/moves/{mid}").json()
        assert after["recording"] == before["recording"]
        assert after["metrics"] == before["metrics"]
        assert c.get(f"/api/moves/{mid}/data.csv").status_code == 200
        # the controller names every move (<rig>-<boot>-m<n>, its one allocator): the API
        # passes no id, and a restarted API never reuses one
        stored = {x["id"] for x in c.get("/api/moves?limit=200").json()["items"]}
        nxt = stack.move(c, target=0.0, duration=0.05)["id"]
        prefix = c.get("/api/controller").json()["status"]["move_id_prefix"]
        assert prefix.startswith("rig1-") and mid.startswith(prefix), (prefix, mid)
        assert nxt not in stored and nxt.startswith(prefix), (nxt, stored)
        stack.wait_move(c, nxt)


def test_move_in_progress_when_recorder_dies_is_marked_incomplete(stack: Stack) -> None:
    with stack.client() as c:
        mid = stack.move(c, target=0.008, duration=6.0)["id"]  # long: killed mid-move
        wait_until(
            lambda: c.get(f"/api/moves/{mid}").json()["recording"]["status"] == "recording",
            10,
            "the recording to start",
        )
        stack.procs["recorder"].stop(signal.SIGKILL)
        stack.start_recorder().wait_ready()
        move = stack.wait_move(c, mid, timeout=60)
        assert move["recording"]["status"] == "incomplete", move["recording"]
        assert "restart" in move["recording"]["incomplete_reason"]
        assert move["recording"]["samples"]["state"] > 0
        stack.wait_operational()
        # the restarted recorder records the next move completely
        nxt = stack.wait_move(c, stack.move(c, target=0.0, duration=0.05)["id"])
        assert nxt["recording"]["status"] == "complete", nxt["recording"]


# ---------------------------------------------------------------------------------- fuzzing
MAX_EXAMPLES = 12


def test_zz_schemathesis_no_server_errors_anywhere(stack: Stack) -> None:
    """Last in this module: fuzzed writes (e-stop, scenario, gains) change the rig."""
    fuzz_stack = stack
    schema = schemathesis.openapi.from_url(
        f"{fuzz_stack.url}/openapi.json", timeout=60, wait_for_schema=60
    )
    headers = {"Authorization": f"Bearer {TOKEN}"}
    failures: list[str] = []
    n_cases = 0
    statuses: dict[str, set[int]] = {}

    def fuzz(op: Any) -> None:
        @hypothesis.settings(
            max_examples=MAX_EXAMPLES,
            deadline=None,
            derandomize=True,
            database=None,
            phases=[Phase.explicit, Phase.generate],
            suppress_health_check=list(HealthCheck),
        )
        @hypothesis.given(case=op.as_strategy())
        def run(case: schemathesis.Case) -> None:
            nonlocal n_cases
            n_cases += 1
            response = case.call(base_url=fuzz_stack.url, headers=headers, timeout=30)
            statuses.setdefault(f"{case.method} {op.path}", set()).add(response.status_code)
            # 503 is the documented "a rig process is not answering" (a loaded machine can make
            # a lock-step controller answer late); anything else >= 500 is a bug
            unavailable = response.status_code == 503 and "not answering" in response.text
            if response.status_code >= 500 and not unavailable:
                failures.append(
                    f"{case.method} {case.formatted_path} -> {response.status_code}: "
                    f"{response.text[:300]} ({case.as_curl_command()})"
                )

        run()

    for result in schema.get_all_operations():
        op = result.ok()
        try:
            fuzz(op)
        except AssertionError as exc:
            failures.append(f"{op.label}: {exc}")
    assert n_cases > 50
    # the fuzzer got through validation and auth to real work, not only 4xx
    assert any(c < 300 for c in statuses.get("POST /api/moves", set())), statuses
    assert any(c < 300 for c in statuses.get("GET /api/profiles/{kind}/preview", set())), statuses
    assert not failures, "\n".join(failures[:10])
    # no request can kill a process: every one is still there (the 5e-324 kg scenario request
    # used to end the rig process with a ZeroDivisionError)
    for name, proc in fuzz_stack.procs.items():
        assert proc.alive(), f"{name} died during fuzzing:\n{proc.output()[-3000:]}"
    with fuzz_stack.client() as c:
        alive = c.get("/api/rig").json()["processes"]
    assert all(alive[r]["alive"] for r in ("rig", "controller", "estimator", "recorder")), alive
