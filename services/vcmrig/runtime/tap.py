"""``vcmrig tap``: the external logger -- decodes any sample from its Zenoh encoding alone.

It follows docs/PROTOCOL.md only (no vcmrig schema classes): ``application/msgpack*`` payloads are
decoded as generic MessagePack maps, ``application/json*`` as JSON, anything else is shown as text
or hex. Prints one line per sample, or writes JSON Lines with ``--out``::

    {"key": "vcmrig/rig1/rig/state", "encoding": "application/msgpack;vcmrig=rig-state/v1",
     "rx": 1733000000.123456, "data": {"k": 42, "t": 0.042, "y": 1.2e-06, ...}}

NaN/inf become null in JSON. Undecodable payloads are counted and reported, never fatal.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any, Literal, TextIO

import msgspec
import zenoh

from vcmrig.runtime.session import open_session, plan_session
from vcmrig.settings import Settings

_JSON = msgspec.json.Encoder()  # NaN/inf -> null
_MSGPACK = msgspec.msgpack.Decoder()


def decode_sample(payload: bytes, encoding: str) -> Any:
    """Decode by the declared encoding; raise ValueError when the payload does not decode."""
    if encoding.startswith("application/msgpack"):
        try:
            return _MSGPACK.decode(payload)
        except msgspec.DecodeError as exc:
            raise ValueError(f"bad msgpack: {exc}") from exc
    if encoding.startswith(("application/json", "text/json")):
        try:
            return json.loads(payload)
        except json.JSONDecodeError as exc:
            raise ValueError(f"bad json: {exc}") from exc
    try:
        return payload.decode("utf-8")
    except UnicodeDecodeError:
        return payload.hex()


class Tap:
    def __init__(self, out: TextIO, *, quiet: bool = False) -> None:
        self.out = out
        self.quiet = quiet
        self.counts: Counter[str] = Counter()
        self.bad: Counter[str] = Counter()
        self._q: deque[tuple[str, str, float, bytes]] = deque()
        self._wake = threading.Event()

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.DELETE:
            self._q.append((key, "delete", time.time(), b""))
        else:
            self._q.append((key, str(sample.encoding), time.time(), sample.payload.to_bytes()))
        self._wake.set()

    def on_alive(self, sample: zenoh.Sample) -> None:
        state = "joined" if sample.kind == zenoh.SampleKind.PUT else "left"
        self._q.append((str(sample.key_expr), "liveliness", time.time(), state.encode()))
        self._wake.set()

    def flush(self) -> None:
        q = self._q
        write = self.out.write
        while q:
            key, enc, rx, payload = q.popleft()
            self.counts[key] += 1
            try:
                data = decode_sample(payload, enc)
            except ValueError as exc:
                self.bad[key] += 1
                data = {"error": str(exc), "hex": payload[:64].hex()}
            if self.quiet:
                continue
            line = _JSON.encode({"key": key, "encoding": enc, "rx": rx, "data": data})
            write(line.decode() + "\n")

    def run(self, stop: threading.Event, count: int | None, duration: float | None) -> None:
        end = None if duration is None else time.monotonic() + duration
        while not stop.is_set():
            self._wake.wait(0.05)
            self._wake.clear()
            self.flush()
            if count is not None and sum(self.counts.values()) >= count:
                break
            if end is not None and time.monotonic() >= end:
                break
        self.flush()
        self.out.flush()

    def summary(self) -> str:
        lines = [f"{n:10d}  {key}" for key, n in sorted(self.counts.items())]
        bad = sum(self.bad.values())
        lines.append(f"{sum(self.counts.values()):10d}  samples, {bad} undecodable")
        return "\n".join(lines)


def main(
    settings: Settings,
    *,
    keyexpr: str | None = None,
    out: Path | None = None,
    count: int | None = None,
    duration: float | None = None,
    liveliness: bool = True,
    quiet: bool = False,
    zenoh_mode: Literal["peer", "client"] | None = None,
    connect: tuple[str, ...] = (),
) -> int:
    """Subscribe to ``keyexpr`` (default ``vcmrig/<rig>/**``) and print or record every sample."""
    import signal

    from vcmrig.runtime.timing import setup_process

    # off the loop CPU like the stack's own subscribers: a full-rate logger decoding and writing
    # every sample on the rig's CPU took it for milliseconds (traced)
    report = setup_process("tap", settings.runtime, realtime=False)
    if not quiet:
        print(f"tap timing: {report.describe()}", file=sys.stderr)
    key = keyexpr or f"vcmrig/{settings.rig.id}/**"
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    plan = plan_session(settings, "tap", mode=zenoh_mode, connect=connect)
    fh: TextIO = out.open("w", buffering=1 << 20) if out is not None else sys.stdout
    tap = Tap(fh, quiet=quiet)
    try:
        with open_session(settings, plan) as session:
            sub = session.declare_subscriber(key, tap.on_sample)
            lsub = None
            if liveliness:
                lsub = session.liveliness().declare_subscriber(key, tap.on_alive, history=True)
            print(f"tap: {key} ({plan.describe()})", file=sys.stderr)
            print(f"READY tap key={key}", file=sys.stderr, flush=True)
            tap.run(stop, count, duration)
            sub.undeclare()
            if lsub is not None:
                lsub.undeclare()
    finally:
        if out is not None:
            fh.close()
    print(tap.summary(), file=sys.stderr)
    return 0
