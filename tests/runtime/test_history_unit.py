"""The publisher-side history (runtime/history.py) and its request schema, without processes."""

from __future__ import annotations

import msgspec
import pytest
from vcmrig.runtime import messages as m
from vcmrig.runtime.history import History, capacity
from vcmrig.runtime.keys import Keys


def _hist(blocks: int, epoch: int = 5, block: int = 20) -> History:
    h = History(8)
    for i in range(blocks):
        h.add(epoch, i * block, i * block + block - 1, f"b{i}".encode())
    return h


def test_history_keys_only_for_the_cached_streams() -> None:
    k = Keys("rig1")
    assert k.history(k.rig_trace) == "vcmrig/rig1/rig/trace/history"
    assert k.history(k.controller_trace) == "vcmrig/rig1/controller/trace/history"
    assert k.history(k.truth) == "vcmrig/rig1/rig/truth/history"
    assert k.history(k.params("rls")) == "vcmrig/rig1/estimator/params/rls/history"
    for key in (k.state, k.command, k.events, k.params_all, Keys("rig2").rig_trace):
        with pytest.raises(ValueError, match="no history"):
            k.history(key)
    with pytest.raises(ValueError, match="one rig"):
        Keys("*").history(Keys("*").rig_trace)


def test_capacity_covers_the_configured_seconds() -> None:
    assert capacity(30.0, 1000 / 20) == 1500
    assert capacity(0.05, 50) == 3
    assert capacity(0.0, 50) == 0


def test_select_returns_the_overlapping_messages_of_the_epoch() -> None:
    h = _hist(12)  # ring of 8: blocks 4..11 (k 80..239) are held
    r = h.select(m.HistoryRequest(epoch=5, k_from=100, k_to=141))
    assert r.ok and r.items == [b"b5", b"b6", b"b7"]
    assert (r.oldest_k, r.newest_k, r.reason) == (80, 239, "")
    old = h.select(m.HistoryRequest(epoch=5, k_from=0, k_to=99))
    assert old.items == [b"b4"] and "80 sample(s) older than the cache" in old.reason
    other = h.select(m.HistoryRequest(epoch=6, k_from=100, k_to=141))
    assert other.ok and other.items == [] and other.oldest_k == -1
    assert "no messages of epoch 6" in other.reason


@pytest.mark.parametrize(
    ("fields", "why"),
    [
        ({"epoch": 1, "k_from": 10, "k_to": 5}, "must be >= k_from"),
        ({"epoch": 1, "k_from": -1, "k_to": 5}, "k_from must be >= 0"),
        ({"epoch": -3, "k_from": 0, "k_to": 5}, "epoch must be >= 0"),
        ({"epoch": 1, "k_from": 0, "k_to": m.HISTORY_MAX_SPAN}, "spans"),
        ({"epoch": 1, "k_from": 0, "k_to": 5, "kk": 1}, "unknown field `kk`"),
        ({"epoch": 1, "k_from": "0", "k_to": 5}, "Expected `int`"),
        ({"k_from": 0, "k_to": 5}, "missing required field `epoch`"),
    ],
)
def test_malformed_history_requests_are_refused(fields: dict[str, object], why: str) -> None:
    payload = msgspec.msgpack.encode({"v": 1, **fields})
    with pytest.raises(m.MalformedPayloadError, match=why):
        m.decode_request(payload, m.HistoryRequest)
