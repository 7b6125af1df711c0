"""Zenoh round trip between two processes on one CPU: back to back vs with idle gaps.

Explains the real-time figures of ``bench_runtime.py``: at 1 kHz the loop core is idle most of
each period, so every round trip starts by waking a sleeping CPU. A bare zenoh-python ping-pong
(64 B, peer mode on 127.0.0.1, both processes and all their threads pinned to the last CPU) is
timed back to back and with ``--gap-us`` (default 900) of sleep between pings; the ratio of the
two medians is the cost of waking an idle CPU on this machine, with no vcmrig code involved.

    .venv/bin/python bench/bench_wakeup.py [--pings 3000] [--gap-us 900]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "services"))
from vcmrig.runtime.timing import pin_all_threads


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _session(port: int, listen: bool) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')
    else:
        conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
        conf.insert_json5("listen/endpoints", "[]")
    return zenoh.open(conf)


def pong(port: int, cpu: int) -> None:
    """Echo every ``bw/ping`` on ``bw/pong`` until stdin closes."""
    os.sched_setaffinity(0, [cpu])
    with _session(port, listen=True) as s:
        pin_all_threads([cpu])
        pub = s.declare_publisher("bw/pong")
        s.declare_subscriber("bw/ping", lambda smp: pub.put(smp.payload))
        print("READY", flush=True)
        sys.stdin.read()


def ping(port: int, cpu: int, pings: int, gap_us: float) -> list[float]:
    """Round trips [us] of ``pings`` pings, ``gap_us`` of sleep between them."""
    os.sched_setaffinity(0, [cpu])
    rtts: list[float] = []
    got = threading.Event()
    t0 = [0]
    with _session(port, listen=False) as s:
        pin_all_threads([cpu])
        pub = s.declare_publisher("bw/ping")

        def on_pong(_smp: zenoh.Sample) -> None:
            rtts.append((time.perf_counter_ns() - t0[0]) / 1e3)
            got.set()

        s.declare_subscriber("bw/pong", on_pong)
        payload = b"x" * 64
        deadline = time.monotonic() + 10.0  # wait until the link carries pongs
        while not rtts and time.monotonic() < deadline:
            t0[0] = time.perf_counter_ns()
            pub.put(payload)
            got.wait(0.1)
        rtts.clear()
        for _ in range(pings):
            got.clear()
            t0[0] = time.perf_counter_ns()
            pub.put(payload)
            got.wait(0.1)
            if gap_us:
                time.sleep(gap_us * 1e-6)
    return rtts


def _pct(sorted_us: list[float], q: float) -> float:
    return sorted_us[min(len(sorted_us) - 1, int(q * len(sorted_us)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--pings", type=int, default=3000)
    ap.add_argument("--gap-us", type=float, default=900.0, help="idle time between pings [us]")
    ap.add_argument("--pong", type=int, help=argparse.SUPPRESS)  # internal: the echo process
    args = ap.parse_args()
    cpu = sorted(os.sched_getaffinity(0))[-1]
    if args.pong is not None:
        pong(args.pong, cpu)
        return 0
    medians = []
    print(f"zenoh ping-pong, 64 B, both processes on CPU {cpu}, load {os.getloadavg()[0]:.2f}")
    for gap in (0.0, args.gap_us):
        port = _free_port()
        echo = subprocess.Popen(
            [sys.executable, __file__, "--pong", str(port)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert echo.stdout is not None and echo.stdout.readline().strip() == "READY"
            r = sorted(ping(port, cpu, args.pings, gap))
        finally:
            assert echo.stdin is not None
            echo.stdin.close()
            echo.wait(10)
        if not r:
            print(f"gap {gap:6.0f} us: no pongs")
            return 1
        medians.append(_pct(r, 0.5))
        print(
            f"gap {gap:6.0f} us: round trip p50 {_pct(r, 0.5):7.1f} us  p99 {_pct(r, 0.99):8.1f} us"
            f"  (n={len(r)})"
        )
    print(f"waking an idle CPU costs {medians[1] / medians[0]:.1f}x the back-to-back median")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
