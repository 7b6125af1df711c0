"""Publisher-side caches of the lossless streams, answered on ``<stream key>/history``.

Trace blocks, truth and parameter sets are published with congestion control DROP (the loop
never blocks on a slow subscriber), so a subscriber that stalls -- a recorder stopped for a
second, a loaded host -- loses messages. Each publisher keeps the last ``capacity`` messages of
such a stream, exactly as published, in a ring; a subscriber that sees a hole in ``k`` asks for
the missing range (:class:`~vcmrig.runtime.messages.HistoryRequest`) and gets the messages back
(:class:`~vcmrig.runtime.messages.HistoryReply`). docs/PROTOCOL.md section 6 has the contract.

Cost on the loop: :meth:`History.add` is one ``deque.append`` under a lock, called after the
message's ``put()`` -- in the rig from its housekeeping (once the sample's answer is in), in the
controller after the command went out. The queryable's callback runs on a Zenoh-python thread
of its own; it holds the lock only to copy the ring (no decoding or encoding under it).
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections import deque

import zenoh

from vcmrig.runtime.messages import (
    CODEC,
    HistoryReply,
    HistoryRequest,
    MalformedPayloadError,
    decode_request,
)
from vcmrig.runtime.node import Node, encoding_of

Entry = tuple[int, int, int, bytes]  # epoch, k_first, k_last, payload


def capacity(history_s: float, messages_per_s: float) -> int:
    """Ring length that covers ``history_s`` seconds of a stream (0: no cache)."""
    if history_s <= 0 or messages_per_s <= 0:
        return 0
    return max(1, math.ceil(history_s * messages_per_s))


class History:
    """The last ``capacity`` messages of one stream with their epoch and k range."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("a history holds at least one message")
        self.capacity = capacity
        self._ring: deque[Entry] = deque(maxlen=capacity)
        self._lock = threading.Lock()

    def add(self, epoch: int, k_first: int, k_last: int, payload: bytes) -> None:
        """Keep a message just published (the publishing thread, after its ``put()``)."""
        entry = (epoch, k_first, k_last, payload)
        with self._lock:
            self._ring.append(entry)

    def snapshot(self) -> list[Entry]:
        with self._lock:
            return list(self._ring)

    def select(self, req: HistoryRequest) -> HistoryReply:
        """The held messages of ``req.epoch`` that overlap ``req.k_from..req.k_to``."""
        entries = self.snapshot()  # the lock is released here: filter a copy
        mine = [e for e in entries if e[0] == req.epoch]
        reply = HistoryReply(ok=True, epoch=req.epoch, k_from=req.k_from, k_to=req.k_to)
        if not mine:
            held = sorted({e[0] for e in entries})
            reply.reason = f"no messages of epoch {req.epoch} held (epochs held: {held})"
            return reply
        reply.oldest_k = min(e[1] for e in mine)
        reply.newest_k = max(e[2] for e in mine)
        # the messages of one run hold disjoint k ranges: at most one per wanted sample
        reply.items = [e[3] for e in mine if e[2] >= req.k_from and e[1] <= req.k_to]
        if req.k_from < reply.oldest_k:
            gone = min(req.k_to, reply.oldest_k - 1) - req.k_from + 1
            reply.reason = f"{gone} sample(s) older than the cache (oldest held k {reply.oldest_k})"
        return reply


def serve_history(node: Node, stream_key: str, history: History) -> zenoh.Queryable[None]:
    """Declare ``<stream_key>/history`` answering :class:`HistoryRequest` from ``history``.

    A malformed request (not MessagePack, unknown field, negative or reversed range, too wide)
    is counted like every malformed payload and answered ``ok: false, "malformed request: ..."``.
    Replies go with congestion control DROP, as the stream itself: the asker retries."""
    key = node.keys.history(stream_key)
    enc = encoding_of(HistoryReply)

    def _cb(query: zenoh.Query) -> None:
        payload = query.payload
        try:
            req = decode_request(
                payload.to_bytes() if payload is not None else None, HistoryRequest
            )
        except MalformedPayloadError as exc:
            node.malformed.count(key, exc)
            reply = HistoryReply(ok=False, reason=f"malformed request: {exc}")
        else:
            reply = history.select(req)
        with contextlib.suppress(zenoh.ZError):
            query.reply(
                key,
                CODEC.encode(reply),
                encoding=enc,
                congestion_control=zenoh.CongestionControl.DROP,
            )

    q = node.session.declare_queryable(key, _cb)
    node.keep(q)
    return q
