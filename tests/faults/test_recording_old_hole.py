"""A hole older than the publishers' history is recorded honestly: with a cache of 0.1 s
(``runtime.history_s``) the 2 s SIGSTOP of the recorder mid-move loses samples no cache still
holds; the recording ends ``incomplete`` with those gaps, every stored sample plus every gap
sample covers the window exactly, and the recorder counts them as unrecoverable."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.faults.faultstack import FaultStack, small_buffer_zenoh
from tests.faults.recovery_common import (
    DENSE,
    client,
    move_with_stopped_recorder,
    recorder_status,
    stored,
)

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FaultStack]:
    tmp = tmp_path_factory.mktemp("old-hole")
    env = {
        "VCMRIG_ZENOH__CONFIG_DIR": str(small_buffer_zenoh(tmp)),
        "VCMRIG_RUNTIME__HISTORY_S": "0.1",
    }
    s = FaultStack(tmp, extra_env=env)
    try:
        s.start()
        yield s
    finally:
        s.stop()


def test_hole_older_than_the_cache_is_a_gap(stack: FaultStack) -> None:
    rc = client(stack)
    try:
        before = recorder_status(rc)
        move = move_with_stopped_recorder(stack, target=-0.004)
        after = recorder_status(rc)
    finally:
        rc.close()
    rec = move["recording"]
    print(f"cache 0.1 s: {rec['status']}, gaps {rec['gaps']}, recovery {after['streams']}")
    lost = after["samples_unrecoverable"] - before["samples_unrecoverable"]
    assert lost > 0, after
    assert rec["status"] == "incomplete" and rec["gaps"], rec
    assert "missing in" in (rec.get("incomplete_reason") or ""), rec
    window = set(range(rec["k_first"], rec["k_last"] + 1))
    for stream in DENSE:
        ks = [k for k, _ in stored(stack, move["id"], stream)]
        holes = [g for g in rec["gaps"] if g["stream"] == stream]
        missing = {k for g in holes for k in range(g["k_from"], g["k_to"] + 1)}
        assert len(ks) + sum(g["n"] for g in holes) == len(window), (stream, holes)
        assert set(ks) | missing == window and not set(ks) & missing, stream
    # what the recording lacks is among what the recorder counted as lost for good (a hole
    # outside the window counts there too)
    ctl_gap = sum(g["n"] for g in rec["gaps"] if g["stream"] == "status")
    assert ctl_gap <= after["streams"].get("trace/controller", {}).get("unrecoverable", 0)
    stack.wait_operational()
