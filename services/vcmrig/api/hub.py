"""WebSocket telemetry fan-out: batched, decimated frames; a slow client only loses its own frames.

One asyncio task ticks at the highest rate any client asked for (<= ``api.ws_max_rate_hz``),
drains the live inbox into the rings, and for every subscription group (same channels, rate and
decimation) builds one JSON frame of the samples since that group's last frame. Each client has
a bounded queue (``api.ws_queue_frames``); when it is full the frame is dropped *for that client*
and counted (``dropped`` in the next frame and in ``GET /api/rig``). Frames the hub could not
build on time because the event loop stalled are counted as ``skipped``; ``GET /api/rig`` gives
every client's measured frames/s and flags it ``starved`` below half its requested rate. The
publisher side (Zenoh callbacks) never waits for anything here.

Frame (JSON text)::

    {"type": "telemetry", "seq": 12, "dropped": 0, "skipped": 0, "wall": 1765500000.123,
     "rate_hz": 30, "decimate": 1, "newest_k": 52310,
     "k": [...], "t": [...],                      # sample index, rig time k*T [s]
     "position": {"y": [...]},                    # [m]
     "reference": {"r": [...], "v_ref": [...], "a_ref": [...]},   # [m], [m/s], [m/s^2]
     "error": {"error": [...]},                   # r - y [m]
     "command": {"u": [...], "saturated": [...]}, # [V], 0/1
     "pid": {"u_pid": [...], "u_p": [...], "u_i": [...], "u_d": [...]},             # [V]
     "feedforward": {"u_ff": [...], "u_ff_inertia": [...], ...},                    # [V]
     "model": {"K": [...], "Tm": [...], "coulomb_volts": [...]},  # feedforward model in use
     "servo": {"command_age": [...], "degraded": [...]},          # samples, 0/1
     "rig": {"k": [...], "t": [...], "y": [...], "u": [...], "flags": [...], "ck": [...],
             "tw": [...]},                        # rig/state rows (own k, t; decimated alike)
     "params": {"<estimator>": {"k": [...], "m": [...], "b": [...], "K": [...], "Tm": [...],
                                "coulomb": [...], "valid": [...], "sigma_m": [...],
                                "sigma_b": [...], "sigma_K": [...], "sigma_Tm": [...],
                                "excited": [...], "coulomb_volts", "sigma_coulomb", "Ts",
                                "updates", "apply_k", "idle_k", "a1", "a2", "b1", "b2",
                                "P0".."P4"}},                                      # SI
     "truth": {"k": [...], "m": [...], "b": [...], "coulomb": [...], ...},         # emulator
     "status": {"state": "moving", "move_id": "m3", "fault": "", ...},
     "moves": [{"id": "m3", "state": "done", "k_queued": 100, "k_start": 101, "k_end": 420,
                "reason": null, "queued_position": 0, "request": {...}, "controller": {...}}]}

``moves``: every move whose state changed since the group's last frame (queued, running, done,
aborted, failed: the controller's events through the one reducer), each once with its newest
state, so a page learns that a move ended without polling ``GET /api/moves``.

Client messages (JSON) change the subscription at any time:
``{"channels": ["position", "reference"], "rate_hz": 20, "decimate": 2}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vcmrig.api.live import CHANNELS, LiveState, Ring

log = logging.getLogger("vcmrig.api.hub")


class SubscriptionError(ValueError):
    """A client asked for an unknown channel or an out-of-range rate."""


@dataclass(frozen=True)
class Subscription:
    channels: frozenset[str]
    rate_hz: float
    decimate: int

    @classmethod
    def parse(
        cls,
        channels: Iterable[str] | None,
        rate_hz: float | None,
        decimate: int | None,
        *,
        default_rate: float,
        max_rate: float,
    ) -> Subscription:
        chans = frozenset(channels) if channels is not None else frozenset(CHANNELS)
        unknown = sorted(chans - set(CHANNELS))
        if unknown:
            raise SubscriptionError(
                f"unknown channel(s) {', '.join(unknown)}; known: {', '.join(CHANNELS)}"
            )
        rate = default_rate if rate_hz is None else float(rate_hz)
        if not (math.isfinite(rate) and 1.0 <= rate <= max_rate):
            raise SubscriptionError(f"rate_hz must be within 1..{max_rate:g} Hz, got {rate_hz!r}")
        dec = 1 if decimate is None else int(decimate)
        if not 1 <= dec <= 1000:
            raise SubscriptionError(f"decimate must be within 1..1000, got {decimate!r}")
        return cls(chans, rate, dec)


FPS_WINDOW_S = 2.0  # frames/s per client are measured over this window
STARVED_FRACTION = 0.5  # below this share of the requested rate a client counts as starved


@dataclass(eq=False)
class Client:
    sub: Subscription
    queue: asyncio.Queue[str]
    dropped: int = 0  # frames dropped for this client (its queue was full)
    sent: int = 0
    seq: int = 0
    skipped: int = 0  # frames the hub could not build on time (the API's event loop stalled)
    connected: float = field(default_factory=time.monotonic)
    sent_at: deque[float] = field(default_factory=lambda: deque(maxlen=512))
    id: int = 0

    def mark_sent(self, now: float) -> None:
        self.sent += 1
        self.sent_at.append(now)

    def fps(self, now: float) -> float:
        """Frames/s actually sent to this client over the last FPS_WINDOW_S seconds."""
        span = min(FPS_WINDOW_S, now - self.connected)
        if span <= 0.0:
            return 0.0
        n = sum(1 for t in self.sent_at if t > now - FPS_WINDOW_S)
        return n / span

    def stats(self, now: float) -> dict[str, Any]:
        fps = self.fps(now)
        settled = now - self.connected >= FPS_WINDOW_S
        return {
            "id": self.id,
            "rate_hz": self.sub.rate_hz,
            "fps": round(fps, 2),
            "starved": bool(settled and fps < STARVED_FRACTION * self.sub.rate_hz),
            "sent": self.sent,
            "dropped": self.dropped,
            "skipped": self.skipped,
            "queued": self.queue.qsize(),
            "age_s": round(now - self.connected, 1),
        }


@dataclass(eq=False)
class _Group:
    sub: Subscription
    cursor: int
    params_cursor: dict[str, int] = field(default_factory=dict)
    truth_cursor: int = 0
    rig_cursor: int = 0
    moves_cursor: int = 0
    next_due: float = 0.0
    clients: list[Client] = field(default_factory=list)


def _floats(a: np.ndarray) -> list[float | None]:
    return [None if not math.isfinite(x) else x for x in a.tolist()]


def _decimate_idx(n: int, step: int) -> np.ndarray:
    """Indices keeping the newest sample and every ``step``-th one before it."""
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    return np.arange(n - 1, -1, -step, dtype=np.int64)[::-1]


class TelemetryHub:
    def __init__(self, live: LiveState, *, queue_frames: int, max_rate: float) -> None:
        self.live = live
        self.queue_frames = queue_frames
        self.max_rate = max_rate
        self.groups: dict[Subscription, _Group] = {}
        self.clients: set[Client] = set()
        self.dropped_total = 0
        self.frames_total = 0
        self.skipped_total = 0
        self._next_id = 0
        self._task: asyncio.Task[None] | None = None
        self._wake = asyncio.Event()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="telemetry-hub")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    # ------------------------------------------------------------------ clients
    def add(self, sub: Subscription) -> Client:
        self._next_id += 1
        client = Client(sub=sub, queue=asyncio.Queue(maxsize=self.queue_frames), id=self._next_id)
        self._attach(client)
        self.clients.add(client)
        self._wake.set()
        return client

    def change(self, client: Client, sub: Subscription) -> None:
        self._detach(client)
        client.sub = sub
        self._attach(client)

    def remove(self, client: Client) -> None:
        self._detach(client)
        self.clients.discard(client)

    def _attach(self, client: Client) -> None:
        group = self.groups.get(client.sub)
        if group is None:
            live = self.live
            group = _Group(
                sub=client.sub,
                cursor=live.status_ring.total,
                params_cursor={n: r.total for n, r in live.params_rings.items()},
                truth_cursor=live.truth_ring.total,
                rig_cursor=live.rig_ring.total,
                moves_cursor=live.move_seq,
                next_due=time.monotonic(),
            )
            self.groups[client.sub] = group
        group.clients.append(client)

    def _detach(self, client: Client) -> None:
        group = self.groups.get(client.sub)
        if group is None:
            return
        with contextlib.suppress(ValueError):
            group.clients.remove(client)
        if not group.clients:
            del self.groups[client.sub]

    # ------------------------------------------------------------------ loop
    async def _run(self) -> None:
        while True:
            if not self.groups:
                self.live.drain()
                self._wake.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), timeout=0.1)
                continue
            now = time.monotonic()
            self.live.drain()
            next_due = now + 1.0 / self.max_rate
            for group in list(self.groups.values()):
                if now >= group.next_due:
                    self._emit(group)
                    period = 1.0 / group.sub.rate_hz
                    group.next_due += period
                    if group.next_due < now:  # fell behind (stall): do not burst, but count
                        missed = int((now - group.next_due) / period) + 1
                        for client in group.clients:
                            client.skipped += missed
                        self.skipped_total += missed * len(group.clients)
                        group.next_due = now + period
                next_due = min(next_due, group.next_due)
            await asyncio.sleep(max(0.0, next_due - time.monotonic()))

    def _emit(self, group: _Group) -> None:
        frame = self._build(group)
        if frame is None:
            return
        self.frames_total += 1
        body = json.dumps(frame, separators=(",", ":"), allow_nan=False)[1:]
        for client in group.clients:
            client.seq += 1
            text = (
                f'{{"seq":{client.seq},"dropped":{client.dropped},"skipped":{client.skipped},{body}'
            )
            try:
                client.queue.put_nowait(text)
            except asyncio.QueueFull:
                client.dropped += 1
                self.dropped_total += 1

    def stats(self) -> dict[str, Any]:
        """Per-client frames/s (measured at the socket) and the starved ones."""
        now = time.monotonic()
        clients = [c.stats(now) for c in sorted(self.clients, key=lambda c: c.id)]
        return {
            "ws_clients_detail": clients,
            "ws_starved": sum(1 for c in clients if c["starved"]),
            "ws_skipped": self.skipped_total,
        }

    def _build(self, group: _Group) -> dict[str, Any] | None:
        live = self.live
        sub = group.sub
        ring: Ring = live.status_ring
        group.cursor, block = ring.since(group.cursor)
        idx = _decimate_idx(block.shape[1], sub.decimate)
        frame: dict[str, Any] = {
            "type": "telemetry",
            "wall": time.time(),
            "rate_hz": sub.rate_hz,
            "decimate": sub.decimate,
        }
        ks = ring.column(block, "k")[idx]
        frame["newest_k"] = int(ks[-1]) if len(ks) else None
        frame["k"] = [int(x) for x in ks.tolist()]
        frame["t"] = _floats(ring.column(block, "t")[idx])
        for channel in sub.channels:
            cols = CHANNELS[channel]
            if cols:
                frame[channel] = {c: _floats(ring.column(block, c)[idx]) for c in cols}
        if "params" in sub.channels:
            params: dict[str, Any] = {}
            for name, pring in live.params_rings.items():
                cur, pblock = pring.since(group.params_cursor.get(name, 0))
                group.params_cursor[name] = cur
                params[name] = {f: _floats(pblock[i]) for i, f in enumerate(pring.fields)}
            frame["params"] = params
        if "truth" in sub.channels:
            tring = live.truth_ring
            group.truth_cursor, tblock = tring.since(group.truth_cursor)
            frame["truth"] = {f: _floats(tblock[i]) for i, f in enumerate(tring.fields)}
        if "rig" in sub.channels:
            rring = live.rig_ring
            group.rig_cursor, rblock = rring.since(group.rig_cursor)
            ridx = _decimate_idx(rblock.shape[1], sub.decimate)
            frame["rig"] = {f: _floats(rblock[i][ridx]) for i, f in enumerate(rring.fields)}
        if "moves" in sub.channels:
            group.moves_cursor, frame["moves"] = live.moves_since(group.moves_cursor)
        if "status" in sub.channels:
            st = live.latest_status
            frame["status"] = (
                None
                if st is None
                else {
                    "k": st.k,
                    "state": st.state,
                    "move_id": st.move_id or None,
                    "fault": st.fault,
                    "degraded": st.degraded,
                    "params_source": st.params_source,
                }
            )
        return frame
