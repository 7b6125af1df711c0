"""Fault injection against the real stack (rig, controller, estimator, recorder, API as separate
processes on 127.0.0.1): SIGKILL of a process in the middle of a move, garbage on every key.

For each fault the promise is checked, not a timing: the rig stays operational (no fault latched
by an auxiliary process dying), the move ends with a terminal state and a reason, its recording
is closed (never left ``running``/``recording``), and the stack is operational again after the
process is restarted. (Watchdog and e-stop latency are measured elsewhere.)
"""

from __future__ import annotations

import subprocess
import time
from typing import Any

import httpx
import pytest
import zenoh
from apistack import wait_until
from faultstack import FaultStack
from vcmrig.recorder.store import OUTCOME_UNKNOWN, StoreReader
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.ops import RigClient
from vcmrig.settings import load_settings

pytestmark = pytest.mark.integration

CLOSED = ("complete", "incomplete", "not_recorded")
FAULT_S = 1.5  # how long a SIGSTOPped process stays stopped [s]


def _get(c: httpx.Client, mid: str) -> dict[str, Any]:
    return dict(c.get(f"/api/moves/{mid}").json())


def _wait_recording(stack: FaultStack, c: httpx.Client, mid: str) -> None:
    wait_until(lambda: _get(c, mid)["recording"]["status"] == "recording", 20, f"{mid} recording")


def _row(stack: FaultStack, mid: str) -> Any:
    with StoreReader(stack.data / "vcmrig.sqlite") as r:
        return r.get_move(mid)


def _state(stack: FaultStack, mid: str) -> str | None:
    row = _row(stack, mid)
    return None if row is None else str(row.state)


def _open_rows(stack: FaultStack) -> int:
    with StoreReader(stack.data / "vcmrig.sqlite") as r:
        return r.count_moves("running") + r.count_moves("queued")


def _rig_ok(c: httpx.Client) -> dict[str, Any]:
    rig = dict(c.get("/api/rig").json())
    assert not rig["faults"] and not rig["estop"] and rig["state"] == "running", rig
    return rig


def _next_move_works(stack: FaultStack, c: httpx.Client) -> None:
    stack.wait_operational()
    nxt = stack.wait_move(c, stack.move(c, target=0.0, duration=0.1)["id"], timeout=30)
    assert nxt["state"] == "done" and nxt["recording"]["status"] in CLOSED, nxt


def test_sigkill_estimator_mid_move_the_rig_stays_operational(stack: FaultStack) -> None:
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=0.006, duration=1.0)["id"]
        _wait_recording(stack, c, mid)
        stack.kill("estimator")
        move = stack.wait_move(c, mid, timeout=30)
        assert move["state"] == "done", move
        rec = move["recording"]
        n = rec["k_last"] - rec["k_first"] + 1
        assert rec["samples"]["state"] == rec["samples"]["status"] == n, rec
        _rig_ok(c)
        wait_until(
            lambda: not c.get("/api/rig").json()["processes"]["estimator"]["alive"],
            10,
            "the estimator's liveliness to go",
        )
        stack.restart("estimator")
        _next_move_works(stack, c)


def test_sigkill_recorder_the_move_ends_unseen_and_is_closed_after_restart(
    stack: FaultStack,
) -> None:
    """The move finishes while no recorder runs: the restarted recorder gives the row a terminal
    state and reason (it used to stay `running` for good); the API, which saw the move end,
    shows `done`."""
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=0.004, duration=0.6)["id"]
        _wait_recording(stack, c, mid)
        stack.kill("recorder")
        assert stack.wait_move(c, mid, timeout=30, recorded=False)["state"] == "done"
        assert _row(stack, mid).state == "running"  # what the dead recorder left
        stack.restart("recorder")
        row = _row(stack, mid)
        assert (row.state, row.reason) == ("failed", OUTCOME_UNKNOWN), row
        assert row.recording == "incomplete" and "restarted" in (row.incomplete_reason or "")
        assert _open_rows(stack) == 0
        shown = _get(c, mid)
        assert shown["state"] == "done" and shown["recording"]["status"] == "incomplete", shown
        _rig_ok(c)
        _next_move_works(stack, c)


def test_sigkill_api_mid_move_the_move_completes_and_is_recorded(stack: FaultStack) -> None:
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=-0.004, duration=0.8)["id"]
        _wait_recording(stack, c, mid)
    stack.kill("api")
    wait_until(lambda: _state(stack, mid) == "done", 30, "the move recorded done")
    stack.restart("api")
    with stack.client() as c:
        move = stack.wait_move(c, mid, timeout=30)
        assert move["state"] == "done" and move["recording"]["status"] in CLOSED, move
        # the restarted API knows the rig's state from its first rig/status (10 Hz)
        wait_until(lambda: c.get("/api/rig").json()["state"] is not None, 10, "rig/status")
        _rig_ok(c)
        _next_move_works(stack, c)


@pytest.mark.parametrize("role", ["estimator", "recorder", "api"])
def test_sigstop_of_an_auxiliary_process_does_not_stall_the_loop(
    stack: FaultStack, role: str
) -> None:
    """A stopped subscriber (SIGSTOP: its sockets stay open, its buffers fill) must not
    back-pressure the rig: the move running meanwhile ends done, no fault is latched, and the
    process catches up after SIGCONT."""
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=0.005, duration=1.0)["id"]
        _wait_recording(stack, c, mid)
        stack.pause(role)
        try:
            time.sleep(FAULT_S)  # the fault lasts this long (not a synchronisation)
        finally:
            stack.resume(role)
        move = stack.wait_move(c, mid, timeout=60)
        assert move["state"] == "done", move
        rec = move["recording"]
        assert rec["status"] in CLOSED
        print(f"SIGSTOP {role} {FAULT_S} s: recording {rec['status']}, gaps {rec['gaps']}")
        _rig_ok(c)
        _next_move_works(stack, c)


def test_garbage_on_every_key_is_counted_and_dropped(stack: FaultStack) -> None:
    stack.wait_operational()
    keys = Keys("rig1")
    settings = load_settings(environ={"VCMRIG_ZENOH__PORT": str(stack.base)})
    bad = [b"", b"\xc1", b"not msgpack", m.CODEC.encode(m.Empty()), b"\x92\x01\x02"]
    # an event whose fields have the wrong types (a queue-cleared list that is a number)
    forged = m.Event(kind="move_aborted", source="x", data={"move_id": 7, "cleared": 3})
    targets = [
        keys.state,
        keys.command,
        keys.controller_status,
        keys.rig_trace,
        keys.controller_trace,
        keys.params("default"),
        keys.truth,
        keys.rig_status,
        keys.events,
    ]
    with stack.client() as c:
        before = c.get("/api/rig").json()["telemetry"]["malformed"]
        client = RigClient.connect(settings)
        try:
            for key in targets:
                for payload in bad:
                    client.session.put(key, payload, encoding=zenoh.Encoding("application/msgpack"))
            client.session.put(keys.events, m.CODEC.encode(forged))
        finally:
            client.close()
        # the API decodes the two trace blocks, params, truth, rig status and events (the
        # per-sample rig/state and controller/status are not its): each bad payload is counted
        wait_until(
            lambda: c.get("/api/rig").json()["telemetry"]["malformed"] >= before + 6 * len(bad),
            10,
            "the API to count the malformed payloads",
        )
        rig = _rig_ok(c)
        roles = ("rig", "controller", "estimator", "recorder", "api")
        assert all(rig["processes"][r]["alive"] for r in roles), rig["processes"]
        _next_move_works(stack, c)


def test_link_cut_between_rig_and_controller_goes_safe_and_recovers(stack: FaultStack) -> None:
    """The TCP link between rig and controller dropped mid-move (``ss -K``): the rig's output
    is 0 within the watchdog of the last command it got, and stays 0; the move ends with a
    reason; Zenoh re-links by itself and after a reset the next move runs."""
    stack.wait_operational()
    settings = load_settings(environ={"VCMRIG_ZENOH__PORT": str(stack.base)})
    watchdog = int(stack.env["VCMRIG_RUNTIME__WATCHDOG_MS"])  # samples at 1 kHz
    client = RigClient.connect(settings)
    states: list[m.RigState] = []
    sub = client.session.declare_subscriber(
        Keys(settings.rig.id).state,
        lambda s: states.append(m.CODEC.decode(s.payload.to_bytes(), m.RigState)),
    )
    try:
        with stack.client() as c:
            mid = stack.move(c, target=0.006, duration=2.0)["id"]
            _wait_recording(stack, c, mid)
            k_cut = states[-1].k
            try:
                killed = stack.cut_link("rig", "controller")
            except (OSError, subprocess.CalledProcessError) as exc:
                pytest.skip(f"cannot drop TCP connections here: {exc}")
            if killed == 0:
                pytest.skip("ss -K destroyed no socket (kernel without INET_DIAG_DESTROY?)")
            wait_until(lambda: any(s.flags & m.FLAG_SAFE for s in states[-50:]), 10, "safe")
            after = [s for s in list(states) if s.k > k_cut]
            i = next(i for i, s in enumerate(after) if s.flags & m.FLAG_SAFE)
            safe = after[i]
            # every sample from the safe one on has u = 0 (until the reset below)
            assert all(s.u == 0.0 for s in after[i:]), [s for s in after[i:] if s.u][:3]
            # and the rig went safe within the watchdog of the last command that reached it
            last_ck = max(s.ck for s in after[: i + 1])
            assert safe.k - 1 - last_ck <= watchdog + 1, (safe, last_ck)
            move = stack.wait_move(c, mid, timeout=30, recorded=False)
            assert move["state"] in ("aborted", "failed") and move["reason"], move
            wait_until(lambda: _state(stack, mid) not in (None, "running"), 20, "recorded end")
            assert _row(stack, mid).reason, _row(stack, mid)
            # the link is back (Zenoh re-dials its connect endpoints): reset, then move again
            _next_move_works(stack, c)
            _rig_ok(c)
    finally:
        sub.undeclare()
        client.close()


def test_controller_lost_mid_move_closes_it_with_the_reason(stack: FaultStack) -> None:
    """Last: kills the controller. The recorder watches its liveliness and closes the move it
    was running as failed, "controller lost" (it used to wait for a restarted controller)."""
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=0.006, duration=2.0)["id"]
        _wait_recording(stack, c, mid)
        stack.kill("controller")
        wait_until(lambda: _state(stack, mid) != "running", 20, "the recorder to close it")
        row = _row(stack, mid)
        assert (row.state, row.reason) == ("failed", "controller lost"), row
        wait_until(lambda: _row(stack, mid).recording in CLOSED, 20, "the recording closed")
        assert _row(stack, mid).recording == "incomplete"
        assert row.k_end is not None and row.counts.get("status", 0) > 0
        shown = _get(c, mid)
        assert shown["state"] == "failed" and shown["reason"] == "controller lost", shown
        stack.restart("controller")
        _next_move_works(stack, c)
