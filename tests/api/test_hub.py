"""The WebSocket hub in-process: batching, decimation, channel selection, per-client drops."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time

import msgspec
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


def test_signal_picker_channels_carry_every_numeric_field() -> None:
    """Issue 11: ``model``/``servo`` columns of controller/status, every rig/state row (``rig``)
    and every numeric field of the params and the truth reach the frame."""
    live = LiveState(Keys("rig1"), 1000.0, 5.0)
    hub = TelemetryHub(live, queue_frames=4, max_rate=50)
    sub = Subscription.parse(["model", "servo", "rig", "params", "truth"], 50, 2, default_rate=30,
                             max_rate=50)  # fmt: skip
    hub.add(sub)
    group = hub.groups[sub]
    for k in range(5):
        st = msgspec.structs.replace(
            CODEC.decode(_status(k), m.ControllerStatus), K=0.095, Tm=0.0048, command_age=k,
            degraded=k == 4,
        )  # fmt: skip
        live.on_status(CODEC.encode(st))
    live.on_rig_rows(
        [m.RigState(k=k, t=k * 1e-3, y=k * 1e-6, u=0.1 * k, flags=1 if k == 3 else 0, ck=k - 1,
                    tw=1.7e9 + k * 1e-3) for k in range(5)]
    )  # fmt: skip
    live.on_params(
        CODEC.encode(
            m.EstimatorParams(
                name="default", k=4, t=0.004, theta=[-1.8, 0.8, 4e-8, 3.8e-8], Ts=1e-3, K=0.095,
                Tm=0.0048, m=0.5, b=5.0, coulomb=0.3, coulomb_volts=0.03,
                cov_diag=[1.0, 2.0, 3.0, 4.0], valid=True, updates=7, sigma_coulomb=0.01,
            )
        )
    )  # fmt: skip
    live.on_truth(
        CODEC.encode(
            m.RigTruth(k=4, t=0.004, m=0.5, b=5.0, coulomb=0.3, coulomb_pos=0.31, coulomb_neg=0.29,
                       K=0.095, Tm=0.0048, position=4e-6, velocity=0.0, disturbance=0.2)
        )
    )  # fmt: skip
    live.drain()
    frame = hub._build(group)
    assert frame is not None
    assert frame["k"] == [0, 2, 4]  # decimate 2, the newest kept
    assert frame["model"] == {"K": [0.095] * 3, "Tm": [0.0048] * 3, "coulomb_volts": [0.0] * 3}
    assert frame["servo"] == {"command_age": [0.0, 2.0, 4.0], "degraded": [0.0, 0.0, 1.0]}
    rig = frame["rig"]
    assert rig["k"] == [0.0, 2.0, 4.0] and rig["u"] == pytest.approx([0.0, 0.2, 0.4])
    assert set(rig) == {"k", "t", "y", "u", "flags", "ck", "tw"}
    p = frame["params"]["default"]
    assert p["a1"] == [-1.8] and p["b2"] == [3.8e-8] and p["updates"] == [7.0]
    assert p["P3"] == [4.0] and p["P4"] == [None]  # no Coulomb regressor: four entries
    assert p["coulomb_volts"] == [0.03] and p["sigma_coulomb"] == [0.01]
    t = frame["truth"]
    assert t["coulomb_pos"] == [0.31] and t["disturbance"] == [0.2]
    assert t["breakaway_pos"] == [None]  # NaN (not emulated) -> null
    json.dumps(frame, allow_nan=False)


def test_moves_channel_carries_each_change_once_from_the_events() -> None:
    """The dashboard learns a move's end from the WebSocket (``moves``), not by polling: the
    controller's events go through the one reducer; a late event for an ended move is ignored."""
    live = LiveState(Keys("rig1"), 1000.0, 5.0)
    hub = TelemetryHub(live, queue_frames=4, max_rate=50)
    sub = Subscription.parse(["moves"], 30, 1, default_rate=30, max_rate=50)
    hub.add(sub)
    group = hub.groups[sub]
    ctl = {"source": "controller"}
    live.on_event(CODEC.encode(m.MoveQueued(**ctl, k=10, move_id="m1", target=0.004,
                                            profile="cubic", start=0.0, duration=0.4)))  # fmt: skip
    live.on_event(CODEC.encode(m.MoveQueued(**ctl, k=11, move_id="m2", target=0.0,
                                            profile="cubic", start=0.004, duration=0.1,
                                            queued_position=1)))  # fmt: skip
    frame = hub._build(group)
    assert frame is not None
    assert [(mv["id"], mv["state"]) for mv in frame["moves"]] == [
        ("m1", "queued"),
        ("m2", "queued"),
    ]
    assert frame["moves"][1]["request"]["start"] == 0.004
    live.on_event(CODEC.encode(m.MoveStarted(**ctl, k=12, move_id="m1", profile="cubic",
                                             start=0.0, target=0.004, duration=0.4)))  # fmt: skip
    live.on_event(CODEC.encode(m.MoveAborted(**ctl, k=50, move_id="m1", cleared=["m2"],
                                             reason="abort")))  # fmt: skip
    live.on_event(CODEC.encode(m.MoveDone(**ctl, k=60, move_id="m1")))  # impossible: ignored
    frame = hub._build(group)
    assert frame is not None
    got = {mv["id"]: mv for mv in frame["moves"]}
    assert got["m1"]["state"] == "aborted" and got["m1"]["k_start"] == 12
    assert (got["m1"]["k_end"], got["m1"]["reason"]) == (50, "abort")
    assert (got["m2"]["state"], got["m2"]["reason"]) == (
        "aborted",
        "cleared from the queue by move_aborted",
    )
    json.dumps(frame, allow_nan=False)  # what the hub sends
    frame = hub._build(group)
    assert frame is not None and frame["moves"] == []  # nothing changed since
