"""Lossless recording across a stalled recorder (real processes, real Zenoh on 127.0.0.1, real
SQLite): the recorder is SIGSTOPped for 2 s in the middle of a move while its publishers drop
what its full buffers cannot take; after SIGCONT it asks the rig's, controller's and estimator's
history for the holes and the recording ends ``complete`` with every sample, byte for byte what
the controller published. Malformed history requests are refused with the reason.

The stack runs with small Zenoh buffers (tests/faults/faultstack.small_buffer_zenoh): this
host's default ones hold seconds of telemetry, so a short stall would drop nothing.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.ops import RigClient

from tests.faults.faultstack import FaultStack, small_buffer_zenoh
from tests.faults.recovery_common import (
    DENSE,
    STOP_S,
    client,
    move_with_stopped_recorder,
    recorder_status,
    stored,
)
from tests.support.procs import wait_until

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FaultStack]:
    tmp = tmp_path_factory.mktemp("recovery")
    s = FaultStack(tmp, extra_env={"VCMRIG_ZENOH__CONFIG_DIR": str(small_buffer_zenoh(tmp))})
    try:
        s.start()
        yield s
    finally:
        s.stop()


def _history(rc: RigClient, key: str, req: bytes) -> m.HistoryReply:
    replies = list(rc.session.get(key, payload=req, timeout=15.0))
    oks = [r.ok for r in replies if r.ok is not None]
    assert len(oks) == 1, replies
    return m.CODEC.decode(oks[0].payload.to_bytes(), m.HistoryReply)


def _published(
    rc: RigClient, trace: str, epoch: int, k_first: int, k_last: int
) -> dict[int, bytes]:
    """Every row of ``rig/trace`` or ``controller/trace`` for k_first..k_last, from its
    publisher's history, encoded as the recorder stores it."""
    keys = Keys("rig1")
    key = keys.rig_trace if trace == "rig" else keys.controller_trace
    cls: type[m.RigTrace] | type[m.ControllerTrace] = (
        m.RigTrace if trace == "rig" else m.ControllerTrace
    )
    out: dict[int, bytes] = {}
    for lo in range(k_first, k_last + 1, m.HISTORY_MAX_SPAN):
        hi = min(k_last, lo + m.HISTORY_MAX_SPAN - 1)
        req = m.CODEC.encode(m.HistoryRequest(epoch=epoch, k_from=lo, k_to=hi))
        reply = _history(rc, keys.history(key), req)
        assert reply.ok and reply.oldest_k <= lo, reply.reason
        for item in reply.items:
            for row in m.CODEC.decode(item, cls).rows:
                out[row.k] = m.CODEC.encode(row)
    return out


def test_recorder_stopped_mid_move_records_every_sample(stack: FaultStack) -> None:
    rc = client(stack)
    try:
        before = recorder_status(rc)
        move = move_with_stopped_recorder(stack, target=0.004)
        # the move's window is complete once its own holes are filled; holes in samples after it
        # (the stopped recorder's buffers overflowed later) may still be in recovery. The status
        # is a snapshot the recorder thread refreshes between inbox batches, so it can predate
        # the closing the API already shows: wait for a snapshot that has the move recorded and
        # nothing pending (one taken before the stall had no holes yet, hence nothing pending)
        recorded = before["counters"]["moves_recorded"]

        def settled() -> dict[str, Any] | None:
            st = recorder_status(rc)
            done = st["counters"]["moves_recorded"] > recorded and st["samples_pending"] == 0
            return st if done else None

        after = wait_until(settled, 30, "the recorder's recovery to settle")
        rec = move["recording"]
        print(f"SIGSTOP recorder {STOP_S} s: {rec['status']}, recovery {after['streams']}")
        # the publishers dropped what the stopped recorder could not take, the history had it
        assert after["samples_recovered"] > before["samples_recovered"], after
        assert rec["status"] == "complete" and rec["gaps"] == [], rec
        k_first, k_last = rec["k_first"], rec["k_last"]
        window = list(range(k_first, k_last + 1))
        for stream in DENSE:
            assert [k for k, _ in stored(stack, move["id"], stream)] == window, stream
        # byte for byte what the rig and the controller published (their history holds it)
        epoch = m.CODEC.decode(stored(stack, move["id"], "state")[0][1], m.RigState).epoch
        for stream, trace in (("state", "rig"), ("status", "controller")):
            published = _published(rc, trace, epoch, k_first, k_last)
            assert stored(stack, move["id"], stream) == [(k, published[k]) for k in window]
    finally:
        rc.close()
    stack.wait_operational()


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (b"\xc1", "malformed request: history-request"),
        (b"", "missing required field `epoch`"),
        (msgspec.msgpack.encode({"v": 1, "epoch": 1, "k_from": 9, "k_to": 3}), "k_to (3)"),
        (msgspec.msgpack.encode({"v": 1, "epoch": 1, "k_from": 0, "k_to": 10**6}), "spans"),
        (msgspec.msgpack.encode({"v": 1, "epoch": 1, "k_from": 0, "k_to": 1, "x": 1}), "`x`"),
        (msgspec.msgpack.encode({"v": 2, "epoch": 1, "k_from": 0, "k_to": 1}), "`$.v`"),
    ],
)
def test_malformed_history_requests_are_refused(
    stack: FaultStack, payload: bytes, why: str
) -> None:
    keys = Keys("rig1")
    rc = client(stack)
    try:
        for stream in (keys.rig_trace, keys.controller_trace, keys.truth, keys.params("default")):
            reply = _history(rc, keys.history(stream), payload)
            assert not reply.ok and reply.items == [], (stream, reply)
            assert reply.reason.startswith("malformed request:") and why in reply.reason, reply
        # nothing else changed: a good request is still answered
        st = rc.request("rig", "status").data
        good = m.CODEC.encode(
            m.HistoryRequest(epoch=st["epoch"], k_from=max(0, st["k"] - 99), k_to=st["k"])
        )
        ok = _history(rc, keys.history(keys.rig_trace), good)
        assert ok.ok and ok.items and ok.oldest_k <= max(0, st["k"] - 99) <= ok.newest_k, ok
    finally:
        rc.close()
