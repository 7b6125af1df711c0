"""Lossless recording on a loaded host: the share of complete recordings without and with the
recovery of holes from the publishers' history (``recorder.recovery``), and what caching costs
a publisher per message.

Table 1 (in-process, no stack): one trace block (a 20-row ``controller-trace``, 7.3 kB) put on a
Zenoh publisher with a subscriber in a second session over loopback TCP: the plain put, the put
followed by ``History.add`` (what the rig and controller do), zenoh-python's
``AdvancedPublisher`` with a cache of the same length (the alternative, ``zenoh.ext``), and
``History.add`` alone. Best of 5 interleaved runs of 5000 each, in microseconds per message.

Table 2 (the real stack as separate processes, tests/faults/faultstack.py): for each mode a fresh
stack, one CPU hog process beside it (a busy loop, niced like the stack), then ``--moves`` moves
of ``--duration`` s; 0.2 s into each the recorder is SIGSTOPped for ``--stop`` s (what the full
buffers drop then falls inside the move's window). The Zenoh links use small
buffers (tests/faults/faultstack.small_buffer_zenoh) so that such a stall overflows them as it
would on a loaded host (``--default-buffers``: the shipped ones, which on this machine hold a few
seconds of telemetry). Rows: moves, recordings complete / incomplete, the recorder's recovered
and unrecoverable samples, moves that did not end done (a loop fault on the loaded host), the
rig's late commands over the whole run (held / ticks, %: what the history requests cost the loop
CPU shows there).

    .venv/bin/python bench/bench_recording.py [--moves 20] [--duration 2] [--stop 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the tests package (tests.faults.faultstack)

import httpx  # noqa: E402
import zenoh  # noqa: E402
import zenoh.ext  # noqa: E402
from benchout import print_rows  # noqa: E402
from vcmrig.runtime import messages as m  # noqa: E402
from vcmrig.runtime.history import History  # noqa: E402
from vcmrig.runtime.ops import RigClient  # noqa: E402
from vcmrig.settings import load_settings  # noqa: E402

from tests.faults.faultstack import FaultStack, small_buffer_zenoh  # noqa: E402
from tests.support.procs import wait_until  # noqa: E402

HOG = "import os\nos.nice(19)\nwhile True:\n    pass\n"
CACHE = 1500  # blocks: 30 s of trace at 1 kHz


def _block() -> bytes:
    row = m.ControllerStatus(
        k=0, t=0.0, y=1e-3, r=1e-3, v_ref=0.1, a_ref=1.0, error=1e-6, u=0.5, u_pid=0.1,
        u_p=0.1, u_i=0.1, u_d=0.1, u_ff=0.4, u_ff_inertia=0.1, u_ff_viscous=0.1,
        u_ff_coulomb=0.2, saturated=False, move_id="m12", state="moving", params_source="default",
    )  # fmt: skip
    rows = [row] * 20
    return m.CODEC.encode(m.ControllerTrace(epoch=1, rows=rows))


def _session(listen: str, connect: str = "") -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return zenoh.open(conf)


def publisher_cost(n: int = 5000, runs: int = 5) -> list[dict[str, Any]]:
    """Microseconds per put of one trace block, with a subscriber over loopback TCP."""
    port = 17000 + os.getpid() % 2000
    pub_s = _session(f"tcp/127.0.0.1:{port}")
    sub_s = _session("", f"tcp/127.0.0.1:{port}")
    got = [0]

    def _count(_s: zenoh.Sample) -> None:
        got[0] += 1

    subs = [sub_s.declare_subscriber("bench/**", _count)]
    wait_until(pub_s.info.peers_zid, 10, "the subscriber session")
    data = _block()
    drop = zenoh.CongestionControl.DROP
    plain = pub_s.declare_publisher("bench/plain", congestion_control=drop)
    cached = pub_s.declare_publisher("bench/cached", congestion_control=drop)
    hist = History(CACHE)
    adv = zenoh.ext.declare_advanced_publisher(
        pub_s,
        "bench/adv",
        congestion_control=drop,
        cache=zenoh.ext.CacheConfig(CACHE),
        sample_miss_detection=zenoh.ext.MissDetectionConfig(
            heartbeat=None, sporadic_heartbeat=None
        ),
    )
    time.sleep(0.5)  # let the subscription reach the publisher session

    def put_plain() -> None:
        plain.put(data)

    def put_cached() -> None:
        cached.put(data)
        hist.add(1, 0, 19, data)

    def put_adv() -> None:
        adv.put(data)

    def add_only() -> None:
        hist.add(1, 0, 19, data)

    cases = [
        ("put (today)", put_plain),
        ("put + History.add (this change)", put_cached),
        ("zenoh.ext AdvancedPublisher.put, cache + miss detection", put_adv),
        ("History.add alone", add_only),
    ]
    best = {name: float("inf") for name, _ in cases}
    for _ in range(runs):  # interleaved, so that a load change hits every case alike
        for name, fn in cases:
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t0) / n * 1e6)
            time.sleep(0.2)  # let the subscriber drain
    adv.undeclare()
    for s in subs:
        s.undeclare()
    sub_s.close()
    pub_s.close()
    base = best[cases[0][0]]
    return [
        {"publisher": name, "us_per_put": round(us, 2), "vs_put": f"{us / base:.2f}x"}
        for name, us in best.items()
    ]


def _status(rc: RigClient) -> dict[str, Any]:
    reply = rc.request("recorder", "status")
    return dict(reply.data) if reply.ok else {}


def run_mode(
    recovery: bool, moves: int, duration: float, stop_s: float, small: bool
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        env = {"VCMRIG_RECORDER__RECOVERY": "true" if recovery else "false"}
        if small:
            env["VCMRIG_ZENOH__CONFIG_DIR"] = str(small_buffer_zenoh(Path(tmp)))
        stack = FaultStack(Path(tmp), extra_env=env)
        hog = subprocess.Popen([sys.executable, "-c", HOG])
        loads: deque[float] = deque()
        stop = threading.Event()

        def _sample_load() -> None:
            while not stop.wait(1.0):
                loads.append(os.getloadavg()[0])

        threading.Thread(target=_sample_load, daemon=True).start()
        recs: dict[str, int] = {}
        not_done = failures = 0
        try:
            stack.start()
            rc = RigClient.connect(load_settings(environ={"VCMRIG_ZENOH__PORT": str(stack.base)}))
            with stack.client() as c:
                for i in range(moves):
                    try:
                        stack.wait_operational()
                        target = 0.003 if i % 2 == 0 else -0.003
                        mid = stack.move(c, target=target, duration=duration)["id"]
                        wait_until(
                            lambda mid=mid: (
                                c.get(f"/api/moves/{mid}").json()["recording"]["status"]
                                == "recording"
                            ),
                            30,
                            "recording",
                        )
                        time.sleep(0.2)
                        stack.pause("recorder")
                        try:
                            time.sleep(stop_s)  # the fault's duration
                        finally:
                            stack.resume("recorder")
                        move = stack.wait_move(c, mid, timeout=90)
                    except (AssertionError, httpx.HTTPError) as exc:
                        print(f"move {i}: {exc}", file=sys.stderr, flush=True)
                        recs["lost"] = recs.get("lost", 0) + 1
                        failures += 1
                        if failures >= 3:  # the host does not run the stack: report, go on
                            print(stack.dump()[-3000:], file=sys.stderr, flush=True)
                            break
                        continue
                    failures = 0
                    status = move["recording"]["status"]
                    recs[status] = recs.get(status, 0) + 1
                    not_done += move["state"] != "done"
                    print(
                        f"{'with' if recovery else 'without'} recovery, move {i}: "
                        f"{move['state']}, {status}, gaps {move['recording']['gaps'][:3]}",
                        file=sys.stderr,
                        flush=True,
                    )
            st = _status(rc)
            rig = rc.request("rig", "status").data
            rc.close()
        finally:
            stop.set()
            hog.kill()
            hog.wait()
            stack.stop()
    done = recs.get("complete", 0) + recs.get("incomplete", 0)  # recorded moves
    return {
        "recovery": "on" if recovery else "off",
        "buffers": "small" if small else "default",
        "moves": moves,
        "complete": f"{recs.get('complete', 0)}/{done}",
        "not_run": recs.get("lost", 0),
        "incomplete": recs.get("incomplete", 0),
        "recovered": st.get("samples_recovered", "?"),
        "unrecoverable": st.get("samples_unrecoverable", "?"),
        "not_done": not_done,
        "loop_late_pct": round(100 * rig.get("held", 0) / max(1, rig.get("ticks", 1)), 3),
        "load_avg": f"{min(loads, default=0):.1f}-{max(loads, default=0):.1f}",
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--moves", type=int, default=20)
    p.add_argument("--duration", type=float, default=2.0, help="move duration [s]")
    p.add_argument("--stop", type=float, default=2.0, help="recorder SIGSTOP per move [s]")
    p.add_argument("--default-buffers", action="store_true")
    p.add_argument("--skip-stack", action="store_true", help="only the publisher-cost table")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # clean up the stack and the hog
    cost = publisher_cost()
    print_rows(cost, "Publisher cost of one 7.3 kB trace block", as_json=bool(args.json))
    if args.skip_stack:
        return 0
    rows = []
    for recovery in (False, True):
        rows.append(
            run_mode(recovery, args.moves, args.duration, args.stop, not args.default_buffers)
        )
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print_rows(
        rows,
        f"Recordings with the recorder SIGSTOPped {args.stop:g} s in each {args.duration:g} s "
        "move, one CPU hog",
        as_json=bool(args.json),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
