"""Shared process scaffolding: typed publish/subscribe/queryable helpers over one Zenoh session.

- every publisher declares the message's encoding, so every put carries it;
- a malformed payload on any key is counted, logged at most once per interval per key, and dropped;
- each process declares a liveliness token ``vcmrig/<rig>/alive/<role>``;
- SIGINT/SIGTERM set :attr:`Node.stop` so that main loops end cleanly.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any, Final, TypeVar

import zenoh

from vcmrig.runtime.keys import Keys, Role
from vcmrig.runtime.messages import (
    CODEC,
    EventBase,
    MalformedPayloadError,
    Msg,
    Reply,
    Severity,
    decode_request,
    event_fields,
    make_event,
)

M = TypeVar("M", bound=Msg)
log = logging.getLogger("vcmrig.runtime")

# errors a message handler may raise on bad input; anything else is a bug and propagates
HANDLER_ERRORS: Final = (ValueError, TypeError, ArithmeticError, LookupError, AttributeError)

_ENCODINGS: dict[type[Msg], zenoh.Encoding] = {}


def encoding_of(cls: type[Msg]) -> zenoh.Encoding:
    enc = _ENCODINGS.get(cls)
    if enc is None:
        enc = _ENCODINGS[cls] = zenoh.Encoding(CODEC.encoding(cls))
    return enc


def setup_logging(role: str, level: int = logging.INFO) -> None:
    logging.basicConfig(
        level=level,
        stream=sys.stderr,
        format=f"%(asctime)s {role} %(levelname)s %(message)s",
    )


class MalformedCounter:
    """Counts dropped payloads per key and logs at most once per interval per key."""

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self.total = 0
        self.per_key: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._unlogged: dict[str, int] = {}

    def count(self, key: str, error: BaseException) -> None:
        self.total += 1
        self.per_key[key] = self.per_key.get(key, 0) + 1
        now = time.monotonic()
        pending = self._unlogged.get(key, 0) + 1
        if now - self._last_log.get(key, -1e18) >= self.interval_s:
            log.warning("dropped %d malformed payload(s) on %s: %s", pending, key, error)
            self._last_log[key] = now
            pending = 0
        self._unlogged[key] = pending


class Node:
    """One process: a session, its publishers, a liveliness token and the stop flag."""

    def __init__(
        self, session: zenoh.Session, keys: Keys, role: Role, malformed_interval_s: float
    ) -> None:
        self.session = session
        self.keys = keys
        self.role = role
        self.stop = threading.Event()
        self.malformed = MalformedCounter(malformed_interval_s)
        self._keep: list[Any] = []  # declared entities (kept alive until close)
        self._events = self.publisher(keys.events, EventBase)
        self.token: zenoh.LivelinessToken | None = None
        self.closing = False

    # -- lifecycle -----------------------------------------------------------------------
    def announce(self) -> None:
        """Declare the liveliness token (call once ready to serve)."""
        self.token = self.session.liveliness().declare_token(self.keys.alive(self.role))

    def install_signal_handlers(self) -> None:
        def _stop(signum: int, _frame: FrameType | None) -> None:
            self.stop.set()

        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)

    def close(self) -> None:
        """Stop callbacks (subscribers, queryables, liveliness) before the session closes;
        publishers are released by the session itself (a callback may still be using one)."""
        self.closing = True
        if self.token is not None:
            with contextlib.suppress(zenoh.ZError, RuntimeError):
                self.token.undeclare()
            self.token = None
        for ent in reversed(self._keep):
            if isinstance(ent, zenoh.Publisher):
                continue
            with contextlib.suppress(zenoh.ZError, RuntimeError):
                ent.undeclare()
        self._keep.clear()

    def keep(self, entity: Any) -> None:
        """Keep a declared entity alive until :meth:`close` (which undeclares it)."""
        self._keep.append(entity)

    # -- publish -------------------------------------------------------------------------
    def publisher(
        self, key: str, cls: type[Msg], *, realtime: bool = False, drop: bool = True
    ) -> zenoh.Publisher:
        """Declare a publisher carrying ``cls``'s encoding on every put.

        ``realtime``: the loop's own traffic (rig/state, controller/command) goes in Zenoh's
        REAL_TIME priority queue, ahead of telemetry. No ``express``: one batch per message would
        fill the small per-link queues and drop samples for a slow subscriber.
        """
        pub = self.session.declare_publisher(
            key,
            encoding=encoding_of(cls),
            priority=zenoh.Priority.REAL_TIME if realtime else zenoh.Priority.DATA,
            congestion_control=zenoh.CongestionControl.DROP
            if drop
            else zenoh.CongestionControl.BLOCK,
        )
        self._keep.append(pub)
        return pub

    def event(
        self,
        kind: str,
        message: str = "",
        *,
        severity: Severity = "info",
        k: int = -1,
        **fields: Any,
    ) -> None:
        """Publish the event of ``kind`` (its struct in :data:`messages.Event`, built from
        ``fields``) on ``vcmrig/<rig>/events``, and log it."""
        ev = make_event(
            kind, source=self.role, k=k, tw=time.time(), severity=severity, message=message,
            **fields,
        )  # fmt: skip
        self._events.put(CODEC.encode(ev))
        logf = log.info if severity == "info" else log.warning
        logf("event %s: %s %s", kind, message, event_fields(ev) or "")

    # -- subscribe -----------------------------------------------------------------------
    def subscribe(
        self, key: str, cls: type[M], handler: Callable[[M], None]
    ) -> zenoh.Subscriber[None]:
        """Subscribe with schema decoding; malformed payloads are counted and dropped."""
        decode = CODEC.decode
        counter = self.malformed

        def _cb(sample: zenoh.Sample) -> None:
            try:
                msg = decode(sample.payload.to_bytes(), cls)
            except MalformedPayloadError as exc:
                counter.count(str(sample.key_expr), exc)
                return
            try:
                handler(msg)
            except HANDLER_ERRORS as exc:
                counter.count(str(sample.key_expr), exc)
            except zenoh.ZError:
                if not self.closing:
                    raise

        sub = self.session.declare_subscriber(key, _cb)
        self._keep.append(sub)
        return sub

    def channel(self, key: str, capacity: int = 1024) -> zenoh.Subscriber[Any]:
        """Subscribe ``key`` into a bounded FIFO channel, for a loop thread that blocks in
        ``sub.handler.recv()`` (the GIL is released while it waits; no callback thread has to win
        the GIL for each sample). Decoding is the caller's: see :meth:`decode_sample`.

        :meth:`wake` puts an empty payload that only this session's subscribers receive, so a loop
        blocked in ``recv()`` can be woken to check its stop flag or pending work."""
        sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
        self._keep.append(sub)
        return sub

    def decode_sample(self, sample: zenoh.Sample, cls: type[M]) -> M | None:
        """Decode a sample from :meth:`channel`; None for a wake-up (empty) or a malformed one
        (counted and dropped like :meth:`subscribe` does)."""
        data = sample.payload.to_bytes()
        if not data:
            return None
        try:
            return CODEC.decode(data, cls)
        except MalformedPayloadError as exc:
            self.malformed.count(str(sample.key_expr), exc)
            return None

    def wake(self, key: str) -> None:
        """Wake this process's own :meth:`channel` reader on ``key`` (session-local, empty)."""
        with contextlib.suppress(zenoh.ZError):
            self.session.put(key, b"", allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def watch_alive(self, role: Role, on_change: Callable[[bool], None]) -> zenoh.Subscriber[None]:
        """Call ``on_change(alive)`` when ``role``'s liveliness token appears or goes."""

        def _cb(sample: zenoh.Sample) -> None:
            on_change(sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(self.keys.alive(role), _cb, history=True)
        self._keep.append(sub)
        return sub

    # -- queryables ----------------------------------------------------------------------
    def serve(self, key: str, cls: type[M], handler: Callable[[M], Reply]) -> zenoh.Queryable[None]:
        """Declare a queryable answering requests of type ``cls`` with a :class:`Reply`."""
        op = key.rsplit("/", 1)[-1]
        enc = encoding_of(Reply)
        counter = self.malformed

        def _cb(query: zenoh.Query) -> None:
            payload = query.payload
            try:
                req = decode_request(payload.to_bytes() if payload is not None else None, cls)
            except MalformedPayloadError as exc:
                counter.count(key, exc)
                reply = Reply(ok=False, op=op, reason=f"malformed request: {exc}", code="invalid")
            else:
                try:
                    reply = handler(req)
                except HANDLER_ERRORS as exc:
                    log.warning("request %s failed: %s", op, exc)
                    reply = Reply(
                        ok=False, op=op, reason=f"{type(exc).__name__}: {exc}", code="invalid"
                    )
            try:
                query.reply(key, CODEC.encode(reply), encoding=enc)
            except zenoh.ZError as exc:
                log.warning("cannot reply to %s: %s", key, exc)

        q = self.session.declare_queryable(key, _cb)
        self._keep.append(q)
        return q


def ready_line(role: str, **info: Any) -> None:
    """Print the line supervisors and tests wait for (stdout, flushed)."""
    extra = " ".join(f"{k}={v}" for k, v in info.items())
    print(f"READY {role} {extra}".rstrip(), flush=True)
