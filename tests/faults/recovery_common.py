"""Shared steps of the lossless-recording tests: a move with the recorder SIGSTOPped in the
middle, the recorder's status, and the stored samples read back from SQLite."""

from __future__ import annotations

import sqlite3
import time
from typing import Any

from vcmrig.runtime.ops import RigClient
from vcmrig.settings import load_settings

from tests.faults.faultstack import FaultStack
from tests.support.procs import wait_until

STOP_S = 2.5  # the recorder stays stopped this long (the fault's duration)
DENSE = ("state", "command", "status")


def client(stack: FaultStack) -> RigClient:
    return RigClient.connect(load_settings(environ={"VCMRIG_ZENOH__PORT": str(stack.base)}))


def recorder_status(rc: RigClient) -> dict[str, Any]:
    reply = rc.request("recorder", "status")
    assert reply.ok, reply
    return dict(reply.data)


def move_with_stopped_recorder(stack: FaultStack, target: float) -> dict[str, Any]:
    """A 3 s move; 0.5 s into its recording the recorder is stopped for ``STOP_S``."""
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=target, duration=3.0)["id"]
        wait_until(
            lambda: c.get(f"/api/moves/{mid}").json()["recording"]["status"] == "recording",
            30,
            f"{mid} recording",
        )
        time.sleep(0.5)  # into the move (not a synchronisation)
        stack.pause("recorder")
        try:
            time.sleep(STOP_S)  # the fault's duration
        finally:
            stack.resume("recorder")
        move = stack.wait_move(c, mid, timeout=90)
    # the rig runs in lock-step held to 1 kHz (tests/api/apistack.py): the move itself is fine
    assert move["state"] == "done", move
    return move


def stored(stack: FaultStack, move_id: str, stream: str) -> list[tuple[int, bytes]]:
    """``(k, payload)`` of a move's stream, in k order, straight from the database file."""
    uri = f"file:{stack.data / 'vcmrig.sqlite'}?mode=ro"
    with sqlite3.connect(uri, uri=True) as conn:
        rows = conn.execute(
            "SELECT k, data FROM samples WHERE move_id = ? AND stream = ? ORDER BY k",
            (move_id, stream),
        ).fetchall()
    return [(int(k), bytes(d)) for k, d in rows]
