"""The WebSocket hub in-process: batching, decimation, channel selection, per-client drops."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time

import pytest
from vcmrig.api.hub import Subscription, SubscriptionError, TelemetryHub, _decimate_idx
from vcmrig.api.live import LiveState, Ring
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC


def _status(k: int) -> bytes:
    return CODEC.encode(
        m.ControllerStatus(
            k=k,
            t=k * 1e-3,
            y=k * 1e-6,
            r=k * 1e-6,
            v_ref=0.0,
            a_ref=0.0,
            error=0.0,
            u=0.1,
            u_pid=0.05,
            u_p=0.0,
            u_i=0.0,
            u_d=0.0,
            u_ff=0.05,
            u_ff_inertia=0.0,
            u_ff_viscous=0.0,
            u_ff_coulomb=0.0,
            saturated=False,
            move_id="",
            state="idle",
        )
    )


def test_ring_wraps_and_returns_rows_since_cursor() -> None:
    ring = Ring(("k", "x"), 16)
    ring.extend([(float(i), float(i) * 2) for i in range(10)])
    cur, block = ring.since(0)
    assert cur == 10 and block[0].tolist() == list(range(10))
    ring.extend([(float(i), 0.0) for i in range(10, 30)])
    cur, block = ring.since(cur)
    assert cur == 30 and block[0].tolist() == list(range(14, 30))  # capacity-limited
    assert ring.last(3)[0].tolist() == [27, 28, 29]
    assert ring.last(100).shape[1] == 16


def test_decimation_keeps_the_newest_sample() -> None:
    assert _decimate_idx(10, 3).tolist() == [0, 3, 6, 9]
    assert _decimate_idx(11, 3).tolist() == [1, 4, 7, 10]
    assert _decimate_idx(0, 3).tolist() == []


def test_subscription_validation() -> None:
    sub = Subscription.parse(["position"], 20, 2, default_rate=30, max_rate=50)
    assert sub.channels == frozenset({"position"}) and sub.rate_hz == 20 and sub.decimate == 2
    with pytest.raises(SubscriptionError, match="unknown channel"):
        Subscription.parse(["nope"], None, None, default_rate=30, max_rate=50)
    with pytest.raises(SubscriptionError, match="rate_hz"):
        Subscription.parse(None, 500, None, default_rate=30, max_rate=50)
    with pytest.raises(SubscriptionError, match="decimate"):
        Subscription.parse(None, None, 0, default_rate=30, max_rate=50)


def test_slow_client_frames_are_dropped_and_counted_others_unaffected() -> None:
    async def run() -> tuple[int, int, list[int], int]:
        live = LiveState(Keys("rig1"), 1000.0, 5.0)
        hub = TelemetryHub(live, queue_frames=2, max_rate=50)
        hub.start()
        sub = Subscription.parse(["position"], 50, 1, default_rate=30, max_rate=50)
        slow = hub.add(sub)  # never drained
        fast = hub.add(sub)
        got: list[int] = []
        k = 0
        for _ in range(30):
            for _ in range(20):
                live.on_status(_status(k))
                k += 1
            await asyncio.sleep(0.02)
            while not fast.queue.empty():
                frame = json.loads(fast.queue.get_nowait())
                got.extend(frame["k"])
        await hub.stop()
        return slow.dropped, fast.dropped, got, hub.dropped_total

    slow_dropped, fast_dropped, got, total = asyncio.run(run())
    assert slow_dropped > 5 and total == slow_dropped
    assert fast_dropped == 0
    assert got == list(range(got[0], got[0] + len(got)))  # every sample, in order


def test_starvation_is_visible_per_client() -> None:
    """A blocked event loop (REST load) starves every client without a single drop: the frames
    are skipped, counted, and the client's measured frames/s says it is starved."""

    async def run() -> tuple[dict[str, object], dict[str, object], int]:
        live = LiveState(Keys("rig1"), 1000.0, 5.0)
        hub = TelemetryHub(live, queue_frames=4, max_rate=50)
        hub.start()
        client = hub.add(Subscription.parse(["position"], 40, 1, default_rate=30, max_rate=50))
        client.connected -= 5.0  # as if connected for a while (the fps window is full)
        loop = asyncio.get_running_loop()

        async def consume(until: float) -> None:
            while loop.time() < until:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(client.queue.get(), 0.1)
                    client.mark_sent(time.monotonic())

        await consume(loop.time() + 2.2)  # healthy: ~40 frames/s
        healthy = client.stats(time.monotonic())
        time.sleep(2.1)  # the loop is blocked (what heavy REST handlers did to the hub)
        await consume(loop.time() + 0.05)
        starved = hub.stats()["ws_clients_detail"][0]  # type: ignore[index]
        await hub.stop()
        return healthy, starved, client.dropped

    healthy, starved, dropped = asyncio.run(run())
    assert healthy["starved"] is False and float(healthy["fps"]) > 20  # type: ignore[arg-type]
    assert starved["starved"] is True and float(starved["fps"]) < 5  # type: ignore[arg-type]
    assert int(starved["skipped"]) > 50 and dropped == 0  # type: ignore[call-overload]
