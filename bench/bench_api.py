"""Operator API benchmarks on the real stack (real-time mode, 1 kHz, loopback).

1. Move request -> first reference sample applied: wall time from just before ``POST /api/moves``
   to the rig tick at which the first command computed for the move is applied (``k_start + 1``,
   one-sample delay; its ``rig/state.tw``). p50/p99 over ``--moves`` short moves.
2. WebSocket newest-sample latency: for every frame, receive time minus the rig tick time of the
   newest sample it carries, with 1 and with 20 clients (all channels, 30 Hz).
3. The loop's late-command rate in each phase: Δheld / Δticks from ``rig/status`` (a held tick is
   one whose command had not arrived in time; the rig then holds the last command).

Goals (issue): WebSocket p99 <= 100 ms; loop still <= 0.1 % late with the clients connected.

    .venv/bin/python bench/bench_api.py [--moves 40] [--seconds 10] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the tests package (tests.api.apistack)

import httpx  # noqa: E402
import websockets  # noqa: E402
import zenoh  # noqa: E402
from vcmrig.runtime import messages as m  # noqa: E402
from vcmrig.runtime.keys import Keys  # noqa: E402
from vcmrig.runtime.messages import CODEC  # noqa: E402
from vcmrig.runtime.session import open_session, plan_session  # noqa: E402
from vcmrig.settings import load_settings  # noqa: E402

from tests.api.apistack import Stack  # noqa: E402
from tests.support.procs import wait_until  # noqa: E402


class Tap:
    """The bench's own Zenoh view: tick wall times, move starts, rig loop counters."""

    def __init__(self, stack: Stack) -> None:
        settings = load_settings(environ=stack.env)
        self.keys = Keys(settings.rig.id)
        self.session = open_session(settings, plan_session(settings, "tap"))
        self.tw: dict[int, float] = {}
        self.move_start: dict[str, int] = {}
        self.rig_status: m.RigStatus | None = None
        self._lock = threading.Lock()
        self._prev: dict[str, str] = {}

        def on_state(sample: zenoh.Sample) -> None:
            st = CODEC.decode(sample.payload.to_bytes(), m.RigState)
            with self._lock:
                self.tw[st.k] = st.tw
                if len(self.tw) > 200_000:
                    for k in sorted(self.tw)[:100_000]:
                        del self.tw[k]

        def on_status(sample: zenoh.Sample) -> None:  # every sample's status, in blocks
            for cs in CODEC.decode(sample.payload.to_bytes(), m.ControllerTrace).rows:
                if cs.move_id and cs.state == "moving" and cs.move_id not in self.move_start:
                    self.move_start[str(cs.move_id)] = cs.k

        def on_rig_status(sample: zenoh.Sample) -> None:
            self.rig_status = CODEC.decode(sample.payload.to_bytes(), m.RigStatus)

        self.subs = [
            self.session.declare_subscriber(self.keys.state, on_state),
            self.session.declare_subscriber(self.keys.controller_trace, on_status),
            self.session.declare_subscriber(self.keys.rig_status, on_rig_status),
        ]

    def tick_time(self, k: int) -> float | None:
        with self._lock:
            return self.tw.get(k)

    def counters(self) -> tuple[int, int, int]:
        rs = self.rig_status
        return (0, 0, 0) if rs is None else (rs.ticks, rs.held, rs.late)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def late_rate(before: tuple[int, int, int], after: tuple[int, int, int]) -> dict[str, float]:
    dt = after[0] - before[0]
    return {
        "ticks": float(dt),
        "held_pct": 100.0 * (after[1] - before[1]) / dt if dt > 0 else float("nan"),
        "late_pct": 100.0 * (after[2] - before[2]) / dt if dt > 0 else float("nan"),
    }


def bench_moves(stack: Stack, tap: Tap, n: int) -> dict[str, Any]:
    lat: list[float] = []
    before = tap.counters()
    with httpx.Client(base_url=stack.url, timeout=10) as c:
        for i in range(n):
            target = 0.001 if i % 2 == 0 else 0.0
            t_post = time.time()
            r = c.post(
                "/api/moves",
                json={"target": target, "profile": "quintic", "duration": 0.02},
                headers=stack.auth,
            )
            if r.status_code != 202:
                stack.wait_operational()
                continue
            mid = r.json()["id"]
            k0 = wait_until(lambda mid=mid: tap.move_start.get(mid), 5, f"move {mid} start")
            tw = wait_until(lambda k0=k0: tap.tick_time(k0 + 1), 5, "the applied tick")
            lat.append(tw - t_post)
            wait_until(
                lambda mid=mid: (
                    c.get(f"/api/moves/{mid}").json()["state"] in ("done", "aborted", "failed")
                ),
                10,
                "move end",
            )
    return {
        "n": len(lat),
        "p50_ms": pct(lat, 50) * 1e3,
        "p99_ms": pct(lat, 99) * 1e3,
        "max_ms": max(lat) * 1e3 if lat else float("nan"),
        "loop": late_rate(before, tap.counters()),
    }


async def _ws_client(url: str, tap: Tap, until: float, out: list[float]) -> int:
    frames = 0
    async with websockets.connect(url, max_size=None) as ws:
        while time.monotonic() < until:
            try:
                text = await asyncio.wait_for(ws.recv(), 2.0)
            except TimeoutError:
                continue
            now = time.time()
            msg = json.loads(text)
            if msg.get("type") != "telemetry" or msg.get("newest_k") is None:
                continue
            tw = tap.tick_time(int(msg["newest_k"]))
            if tw is not None:
                out.append(now - tw)
            frames += 1
    return frames


def bench_ws(stack: Stack, tap: Tap, clients: int, seconds: float) -> dict[str, Any]:
    url = stack.url.replace("http", "ws") + "/ws/telemetry?rate_hz=30"
    lat: list[float] = []
    before = tap.counters()

    async def run() -> list[int]:
        until = time.monotonic() + seconds
        return list(
            await asyncio.gather(*(_ws_client(url, tap, until, lat) for _ in range(clients)))
        )

    frames = asyncio.run(run())
    with httpx.Client(base_url=stack.url) as c:
        dropped = c.get("/api/rig").json()["telemetry"]["ws_dropped"]
    return {
        "clients": clients,
        "frames": sum(frames),
        "frame_rate_hz": sum(frames) / clients / seconds,
        "p50_ms": pct(lat, 50) * 1e3,
        "p99_ms": pct(lat, 99) * 1e3,
        "max_ms": max(lat) * 1e3 if lat else float("nan"),
        "dropped_total": dropped,
        "loop": late_rate(before, tap.counters()),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    stack = Stack(
        Path(tempfile.mkdtemp(prefix="bench_api_")),
        mode="realtime",
        extra_env={"VCMRIG_COMPENSATION__ADAPTIVE": "true", "VCMRIG_RUNTIME__WATCHDOG_MS": "20"},
    )
    results: dict[str, Any] = {}
    try:
        stack.start()
        tap = Tap(stack)
        wait_until(lambda: tap.rig_status is not None, 10, "rig status")
        idle_before = tap.counters()
        time.sleep(args.seconds)  # baseline: nothing connected (measuring window, not a sync)
        results["idle"] = {"loop": late_rate(idle_before, tap.counters())}
        results["moves"] = bench_moves(stack, tap, args.moves)
        results["ws_1"] = bench_ws(stack, tap, 1, args.seconds)
        results["ws_20"] = bench_ws(stack, tap, 20, args.seconds)
        tap.close()
    finally:
        stack.stop()
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print("vcmrig API benchmark (real-time 1 kHz, loopback, 2 shared cores)")
    print(f"  idle                      loop held {results['idle']['loop']['held_pct']:.3f} %")
    mv = results["moves"]
    print(
        f"  move -> first applied     p50 {mv['p50_ms']:.2f} ms  p99 {mv['p99_ms']:.2f} ms  "
        f"max {mv['max_ms']:.2f} ms  (n={mv['n']})  loop held {mv['loop']['held_pct']:.3f} %"
    )
    for key in ("ws_1", "ws_20"):
        w = results[key]
        print(
            f"  ws newest sample, {w['clients']:2d} cl  p50 {w['p50_ms']:.2f} ms  "
            f"p99 {w['p99_ms']:.2f} ms  max {w['max_ms']:.1f} ms  "
            f"{w['frame_rate_hz']:.1f} frames/s/client  dropped {w['dropped_total']}  "
            f"loop held {w['loop']['held_pct']:.3f} % (late {w['loop']['late_pct']:.3f} %)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
