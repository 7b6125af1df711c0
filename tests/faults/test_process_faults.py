"""Fault injection against the real stack (rig, controller, estimator, recorder, API as separate
processes on 127.0.0.1): SIGKILL of a process in the middle of a move, garbage on every key.

For each fault the promise is checked, not a timing: the rig stays operational (no fault latched
by an auxiliary process dying), the move ends with a terminal state and a reason, its recording
is closed (never left ``running``/``recording``), and the stack is operational again after the
process is restarted. (Watchdog and e-stop latency are measured elsewhere.)

The suite runs the rig in lock-step held to 1 kHz (see tests/api/apistack.py): what is checked here
is what the other processes do, not the loop's timing. Faults whose promise is about real time
(a stalled subscriber must not stall the loop, a cut link trips the watchdog) are in
test_realtime_faults.py, on the real-time rig.
"""

from __future__ import annotations

import msgspec
import pytest
import zenoh
from vcmrig.recorder.store import OUTCOME_UNKNOWN
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.ops import RigClient
from vcmrig.settings import load_settings

from tests.faults.faultstack import (
    CLOSED,
    FaultStack,
    get_move,
    move_row,
    move_state,
    next_move_works,
    open_rows,
    rig_ok,
    wait_recording,
)
from tests.support.procs import wait_until

pytestmark = pytest.mark.integration


def test_sigkill_estimator_mid_move_the_rig_stays_operational(stack: FaultStack) -> None:
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=0.006, duration=1.0)["id"]
        wait_recording(stack, c, mid)
        stack.kill("estimator")
        move = stack.wait_move(c, mid, timeout=30)
        assert move["state"] == "done", move
        rec = move["recording"]
        n = rec["k_last"] - rec["k_first"] + 1
        assert rec["samples"]["state"] == rec["samples"]["status"] == n, rec
        rig_ok(c)
        wait_until(
            lambda: not c.get("/api/rig").json()["processes"]["estimator"]["alive"],
            10,
            "the estimator's liveliness to go",
        )
        stack.restart("estimator")
        next_move_works(stack, c)


def test_sigkill_recorder_the_move_ends_unseen_and_is_closed_after_restart(
    stack: FaultStack,
) -> None:
    """The move finishes while no recorder runs: the restarted recorder gives the row a terminal
    state and reason (it used to stay `running` for good); the API, which saw the move end,
    shows `done`."""
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=0.004, duration=0.6)["id"]
        wait_recording(stack, c, mid)
        stack.kill("recorder")
        assert stack.wait_move(c, mid, timeout=30, recorded=False)["state"] == "done"
        assert move_row(stack, mid).state == "running"  # what the dead recorder left
        stack.restart("recorder")
        row = move_row(stack, mid)
        assert (row.state, row.reason) == ("failed", OUTCOME_UNKNOWN), row
        assert row.recording == "incomplete" and "restarted" in (row.incomplete_reason or "")
        assert open_rows(stack) == 0
        shown = get_move(c, mid)
        assert shown["state"] == "done" and shown["recording"]["status"] == "incomplete", shown
        rig_ok(c)
        next_move_works(stack, c)


def test_sigkill_api_mid_move_the_move_completes_and_is_recorded(stack: FaultStack) -> None:
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=-0.004, duration=0.8)["id"]
        wait_recording(stack, c, mid)
    stack.kill("api")
    wait_until(lambda: move_state(stack, mid) == "done", 30, "the move recorded done")
    stack.restart("api")
    with stack.client() as c:
        move = stack.wait_move(c, mid, timeout=30)
        assert move["state"] == "done" and move["recording"]["status"] in CLOSED, move
        # the restarted API knows the rig's state from its first rig/status (10 Hz)
        wait_until(lambda: c.get("/api/rig").json()["state"] is not None, 10, "rig/status")
        rig_ok(c)
        next_move_works(stack, c)


def test_garbage_on_every_key_is_counted_and_dropped(stack: FaultStack) -> None:
    stack.wait_operational()
    keys = Keys("rig1")
    settings = load_settings(environ={"VCMRIG_ZENOH__PORT": str(stack.base)})
    bad = [b"", b"\xc1", b"not msgpack", m.CODEC.encode(m.Empty()), b"\x92\x01\x02"]
    # an event whose fields have the wrong types (a queue-cleared list that is a number)
    forged = {"v": 2, "kind": "move_aborted", "source": "x", "move_id": 7, "cleared": 3}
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
            client.session.put(keys.events, msgspec.msgpack.encode(forged))
        finally:
            client.close()
        # the API decodes the two trace blocks, params, truth, rig status and events (the
        # per-sample rig/state and controller/status are not its): each bad payload is counted
        wait_until(
            lambda: c.get("/api/rig").json()["telemetry"]["malformed"] >= before + 6 * len(bad),
            10,
            "the API to count the malformed payloads",
        )
        rig = rig_ok(c)
        roles = ("rig", "controller", "estimator", "recorder", "api")
        assert all(rig["processes"][r]["alive"] for r in roles), rig["processes"]
        next_move_works(stack, c)


def test_controller_lost_mid_move_closes_it_with_the_reason(stack: FaultStack) -> None:
    """Last: kills the controller. The recorder watches its liveliness and closes the move it
    was running as failed, "controller lost" (it used to wait for a restarted controller)."""
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=0.006, duration=2.0)["id"]
        wait_recording(stack, c, mid)
        stack.kill("controller")
        wait_until(lambda: move_state(stack, mid) != "running", 20, "the recorder to close it")
        row = move_row(stack, mid)
        assert (row.state, row.reason) == ("failed", "controller lost"), row
        wait_until(lambda: move_row(stack, mid).recording in CLOSED, 20, "the recording closed")
        assert move_row(stack, mid).recording == "incomplete"
        assert row.k_end is not None and row.counts.get("status", 0) > 0
        shown = get_move(c, mid)
        assert shown["state"] == "failed" and shown["reason"] == "controller lost", shown
        stack.restart("controller")
        nxt = next_move_works(stack, c)
        # the restarted controller numbers its moves under a new boot id: a new row, the lost
        # move's row untouched (no id is reused, none renamed)
        boot = mid.rsplit("-", 1)[0]
        assert nxt["id"] != mid and not nxt["id"].startswith(boot + "-"), (mid, nxt["id"])
        assert nxt["id"].startswith("rig1-"), nxt["id"]
        assert (move_row(stack, mid).state, move_row(stack, mid).reason) == (
            "failed",
            "controller lost",
        )
