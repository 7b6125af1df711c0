"""Fleet benchmark: N lock-step rigs through one router on this host, printed as one table.

For each N: ``vcmrig up --rigs N --lockstep --no-estimator --api`` (one router, N rig + controller
pairs in client mode, one recorder and one API for all), a warm-up, then each rig's sample index
``k`` from its ``rig/status`` (subscribed through the router) over the window: steps/s per rig
(min / median / max) and in total, with the 1-minute load average at the end of the window.
Lock-step runs as fast as the processes allow, so the rigs share the CPUs: the table shows how the
per-rig rate falls as N grows (issue 9 goal: >= 8 rigs at >= 1k steps/s each with one API and
recorder on a 2-core host).

    .venv/bin/python bench/bench_fleet.py [--rigs 1 2 4 8] [--realtime 4 8] [--duration 10]
                                          [--json out.json]

Then the same fleets at 1 kHz real time (``runtime.wait = "sleep"``: they share the loop CPU):
the share of late (held) ticks per rig over the window.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "services"))

from vcmrig.runtime import messages as m  # noqa: E402
from vcmrig.runtime.keys import ANY_RIG, Keys, rig_of  # noqa: E402
from vcmrig.runtime.session import open_session, plan_session  # noqa: E402
from vcmrig.settings import load_settings  # noqa: E402

TOKEN = "bench-token-0123456789"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Watch:
    """First and last (k, wall) of every rig's rig/status after ``start()``."""

    def __init__(self, router: str) -> None:
        settings = load_settings(environ={}, zenoh={"mode": "client", "router": router})
        self.session = open_session(settings, plan_session(settings, "tool"))
        self.lock = threading.Lock()
        self.first: dict[str, tuple[int, float, int, int]] = {}  # k, wall, ticks, held
        self.last: dict[str, tuple[int, float, int, int]] = {}
        self.seen: set[str] = set()
        self.armed = False
        self.sub = self.session.declare_subscriber(Keys(ANY_RIG).rig_status, self._cb)

    def _cb(self, sample: Any) -> None:
        rig = rig_of(str(sample.key_expr))
        try:
            st = m.CODEC.decode(sample.payload.to_bytes(), m.RigStatus)
        except m.MalformedPayloadError:
            return
        if rig is None:
            return
        now = time.monotonic()
        with self.lock:
            self.seen.add(rig)
            if not self.armed:
                return
            self.first.setdefault(rig, (st.k, now, st.ticks, st.held))
            self.last[rig] = (st.k, now, st.ticks, st.held)

    def start(self) -> None:
        with self.lock:
            self.first.clear()
            self.last.clear()
            self.armed = True

    def rates(self) -> dict[str, tuple[float, float]]:
        """Per rig: steps/s and the late share (held ticks / ticks) over the window."""
        with self.lock:
            out = {}
            for rig, (k0, t0, n0, h0) in self.first.items():
                k1, t1, n1, h1 = self.last[rig]
                if t1 > t0:
                    out[rig] = ((k1 - k0) / (t1 - t0), (h1 - h0) / max(1, n1 - n0))
            return out

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def run_one(n: int, duration: float, warmup: float, mode: str = "lockstep") -> dict[str, Any]:
    router = f"tcp/127.0.0.1:{free_port()}"
    tmp = Path(tempfile.mkdtemp(prefix="vcmrig-fleet-bench-"))
    env = dict(os.environ)
    env.update(
        {
            "PYTHONUNBUFFERED": "1",
            "VCMRIG_RECORDER__DATA_DIR": str(tmp / "data"),
            "VCMRIG_API_TOKEN": TOKEN,
            "VCMRIG_API__PORT": str(free_port()),
            "VCMRIG_COMPENSATION__ADAPTIVE": "false",
        }
    )
    if mode == "realtime":  # the loop CPU is shared by every rig: none spins
        env["VCMRIG_RUNTIME__WAIT"] = "sleep"
    argv = [sys.executable, "-m", "vcmrig", "up", "--rigs", str(n)]
    argv += ["--lockstep"] if mode == "lockstep" else []
    argv += ["--no-estimator", "--api", "--router", router]
    proc = subprocess.Popen(
        argv,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    ready = threading.Event()
    tail: list[str] = []

    def _read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            tail.append(line)
            del tail[:-200]
            if line.startswith(f"vcmrig up: {n} rigs"):
                ready.set()

    threading.Thread(target=_read, daemon=True).start()
    watch: Watch | None = None
    try:
        deadline = time.monotonic() + 60 + 10 * n
        while not ready.wait(0.1):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"fleet of {n} did not start:\n{''.join(tail[-40:])}")
        watch = Watch(router)
        t_end = time.monotonic() + 30
        while len(watch.seen) < n and time.monotonic() < t_end:
            time.sleep(0.1)
        time.sleep(warmup)
        watch.start()
        time.sleep(duration)
        rates = watch.rates()
        load1 = os.getloadavg()[0]
    finally:
        if watch is not None:
            watch.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
    per = sorted(r for r, _ in rates.values())
    late = sorted(x for _, x in rates.values())
    return {
        "mode": mode,
        "late_max": late[-1] if late else 0.0,
        "late_median": statistics.median(late) if late else 0.0,
        "rigs": n,
        "measured": len(per),
        "min": per[0] if per else 0.0,
        "median": statistics.median(per) if per else 0.0,
        "max": per[-1] if per else 0.0,
        "total": sum(per),
        "load1": load1,
        "per_rig": rates,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rigs", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--duration", type=float, default=10.0, help="measuring window per N [s]")
    ap.add_argument("--warmup", type=float, default=2.0, help="before the window [s]")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    ap.add_argument(
        "--realtime",
        type=int,
        nargs="*",
        default=[4, 8],
        metavar="N",
        help="also run N rigs at 1 kHz real time (runtime.wait=sleep): late share",
    )
    args = ap.parse_args()
    rows = [run_one(n, args.duration, args.warmup) for n in args.rigs]
    rt_rows = [run_one(n, args.duration, args.warmup, "realtime") for n in args.realtime]
    cpus = os.cpu_count()
    print(
        f"\nfleet: N lock-step rigs (rig + controller each, no estimator) through one router, "
        f"one recorder + API; {cpus} CPUs, {args.duration:g} s windows"
    )
    print(f"{'rigs':>5} {'seen':>5} {'min/rig':>9} {'median/rig':>11} {'max/rig':>9} "
          f"{'total':>9} {'load1':>6}  [steps/s]")  # fmt: skip
    for r in rows:
        print(
            f"{r['rigs']:>5} {r['measured']:>5} {r['min']:>9.0f} {r['median']:>11.0f} "
            f"{r['max']:>9.0f} {r['total']:>9.0f} {r['load1']:>6.2f}"
        )
    if rt_rows:
        print("\n1 kHz real time (runtime.wait=sleep), same fleet; late = held ticks / ticks")
        head = f"{'rigs':>5} {'seen':>5} {'steps/s med':>12} {'late med':>9} {'late max':>9}"
        print(f"{head} {'load1':>6}")
        for r in rt_rows:
            print(
                f"{r['rigs']:>5} {r['measured']:>5} {r['median']:>12.0f} "
                f"{r['late_median'] * 100:>8.2f}% {r['late_max'] * 100:>8.2f}% {r['load1']:>6.2f}"
            )
    goal = [r for r in rows if r["rigs"] >= 8]
    if goal:
        ok = goal[0]["min"] >= 1000 and goal[0]["measured"] >= 8
        print(f"goal >= 8 rigs at >= 1k steps/s each: {'met' if ok else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows + rt_rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
