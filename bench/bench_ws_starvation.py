"""WebSocket telemetry under REST load (real stack, loopback): does a dashboard starve?

One WebSocket client (all channels, 30 Hz) counts the frames it receives for ``--seconds`` while
the API is idle, then while ``--threads`` HTTP clients hammer heavy reads (a 500-move list and
a 100 000-point profile preview). Printed: frames/s received by the client, the API's own
per-client figure (``GET /api/rig`` -> ``telemetry.ws_clients_detail``: fps, starved, skipped)
and the REST requests served per second.

    .venv/bin/python bench/bench_ws_starvation.py [--seconds 5] [--threads 4] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the tests package (tests.api.apistack)

import httpx  # noqa: E402
import websockets  # noqa: E402
from benchout import print_rows  # noqa: E402

from tests.api.apistack import Stack  # noqa: E402

HEAVY = (
    "/api/moves?limit=500",
    "/api/profiles/quintic/preview?duration=20&target=0.01&max_points=100000",
)


async def _count_frames(url: str, seconds: float) -> int:
    n = 0
    async with websockets.connect(url, max_size=None) as ws:
        await ws.recv()  # hello
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            if '"type":"telemetry"' in str(msg)[:120]:
                n += 1
    return n


def _phase(stack: Stack, seconds: float, threads: int) -> dict[str, Any]:
    stop = threading.Event()
    served = [0]

    def hammer(i: int) -> None:
        with httpx.Client(base_url=stack.url, timeout=60.0) as c:
            j = i
            while not stop.is_set():
                c.get(HEAVY[j % len(HEAVY)])
                served[0] += 1
                j += 1

    workers = [threading.Thread(target=hammer, args=(i,), daemon=True) for i in range(threads)]
    for w in workers:
        w.start()
    url = stack.url.replace("http", "ws") + "/ws/telemetry?rate_hz=30"
    detail: dict[str, Any] = {}

    async def run() -> int:
        task = asyncio.create_task(_count_frames(url, seconds))
        await asyncio.sleep(seconds * 0.9)
        async with httpx.AsyncClient(base_url=stack.url, timeout=60.0) as c:
            tele = (await c.get("/api/rig")).json()["telemetry"]
        if tele.get("ws_clients_detail"):
            detail.update(tele["ws_clients_detail"][0])
        return await task

    t0 = time.monotonic()
    frames = asyncio.run(run())
    elapsed = time.monotonic() - t0
    stop.set()
    for w in workers:
        w.join(60)
    return {
        "load_threads": threads,
        "client_fps": round(frames / elapsed, 1),
        "api_fps": detail.get("fps"),
        "api_starved": detail.get("starved"),
        "api_skipped": detail.get("skipped"),
        "rest_req_per_s": round(served[0] / elapsed, 1),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--threads", type=int, default=4)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        stack = Stack(Path(tmp))
        try:
            stack.start()
            with stack.client() as c:  # a few moves so that the list has rows
                for i in range(5):
                    stack.wait_move(c, stack.move(c, target=0.001 * (i % 2), duration=0.05)["id"])
            rows = [_phase(stack, args.seconds, 0), _phase(stack, args.seconds, args.threads)]
        finally:
            stack.stop()
    print_rows(
        rows, "WebSocket frames/s under REST load (30 Hz requested)", as_json=bool(args.json)
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
