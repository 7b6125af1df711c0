"""Runtime benchmark: real processes, real Zenoh on 127.0.0.1.

1. Real-time loop at 1 kHz and 2 kHz for ``--duration`` s (default 30) with the estimator and a
   full-rate logger (``vcmrig tap --out``: every sample of every key decoded and written as JSON)
   running, and back-and-forth moves: late-command rate and command round trip p50/p99/p99.9/max
   (measured by the rig: rig/state k published -> command k received).
2. Lock-step: steps/s without the estimator (no adaptation) and with it (adaptation on, the
   controller applies the estimator's parameters at fixed samples).

Goals (issue): 1 kHz <= 0.1 % late with p99 round trip <= 150 us; 2 kHz <= 0.5 % late;
lock-step >= 10k steps/s.

    .venv/bin/python bench/bench_runtime.py [--duration 30] [--rates 1000,2000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "services"))

from vcmrig.runtime.ops import RigClient  # noqa: E402
from vcmrig.settings import load_settings  # noqa: E402


def free_base(n: int = 4) -> int:
    for base in range(23000, 30000, 17):
        ok = True
        for p in range(base, base + n):
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", p))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise RuntimeError("no free ports")


class Proc:
    def __init__(self, argv: list[str], env: dict[str, str]) -> None:
        self.lines: list[str] = []
        self.p = subprocess.Popen(
            argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True,
        )  # fmt: skip
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, pattern: str, timeout: float = 180.0) -> str:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if rx.search(line):
                    return line
            if self.p.poll() is not None:
                time.sleep(0.1)
                for line in list(self.lines):
                    if rx.search(line):
                        return line
                raise RuntimeError(f"process exited before {pattern!r}:\n" + "\n".join(self.lines))
            time.sleep(0.02)
        raise RuntimeError(f"timeout waiting for {pattern!r}:\n" + "\n".join(self.lines[-30:]))

    def stop(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGTERM)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()


def conditions() -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    try:
        zver = version("eclipse-zenoh")
    except PackageNotFoundError:
        zver = "?"
    load = os.getloadavg()
    return {
        "cpus": os.cpu_count(),
        "loadavg_1m": round(load[0], 2),
        "python": platform.python_version(),
        "zenoh": zver,
        "kernel": platform.release(),
    }


def vcmrig(role: str, base: int, rig_id: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "vcmrig", role, "--rig-id", rig_id, "--port", str(base), *extra]


def stats_of(client: RigClient) -> dict[str, Any]:
    """The rig's counters (and restart them); retried, the machine may be busy."""
    reason = ""
    for _ in range(5):
        reply = client.request("rig", "stats")
        if reply.ok:
            return reply.data
        reason = reply.reason
    raise RuntimeError(f"rig stats request failed: {reason}")


def arm(client: RigClient, timeout: float = 120.0) -> None:
    """Wait until the rig runs (armed by the controller), resetting start-up faults."""
    deadline = time.monotonic() + timeout
    while True:
        state = client.status("rig").data.get("state")
        if state == "running":
            return
        if state == "fault":
            client.reset()
        if time.monotonic() > deadline:
            raise RuntimeError(f"rig not running after {timeout:g} s (state {state})")
        time.sleep(0.1)


def realtime_run(
    rate: float, duration: float, env: dict[str, str], *, bare: bool = False
) -> dict[str, Any]:
    """One real-time run; ``bare``: rig and controller only (no estimator, no logger)."""
    base = free_base()
    rig_id = f"bench{int(rate)}"
    procs: list[Proc] = []
    env = dict(env)
    if bare:
        env["VCMRIG_COMPENSATION__ADAPTIVE"] = "false"
    with tempfile.TemporaryDirectory() as tmp:
        log_file = Path(tmp) / "tap.jsonl"
        tap: Proc | None = None
        try:
            roles = ("rig", "controller") if bare else ("rig", "controller", "estimator")
            for role in roles:
                p = Proc(vcmrig(role, base, rig_id, "--rate", str(rate)), env)
                procs.append(p)
                p.wait_line(rf"^READY {role}")
            if not bare:
                tap = Proc(vcmrig("tap", base, rig_id, "--out", str(log_file)), env)
                procs.append(tap)
                tap.wait_line(r"READY tap")
            settings = load_settings(environ={}, rig={"id": rig_id, "rate_hz": rate},
                                     zenoh={"port": base})  # fmt: skip
            with RigClient.connect(settings) as client:
                arm(client)
                time.sleep(2.0)  # warm-up: caches, estimator start, first params
                arm(client)  # a start-up stall may have tripped the 20 ms watchdog: reset it
                stats_of(client)  # restart the counters
                t_end = time.monotonic() + duration
                target, moves, done = 0.005, 0, 0
                client.watch_events()
                while time.monotonic() < t_end:
                    reply = client.move(target, profile="quintic", duration=0.05)
                    if reply.ok:
                        moves += 1
                        ev = client.wait_move(reply.data["move_id"], 2.0, reply.data["k"])
                        done += ev is not None and ev.kind == "move_done"
                    target = -target
                    time.sleep(0.25)
                st = stats_of(client)
            logged = 0
            if tap is not None:
                tap.stop()
                logged = sum(1 for _ in log_file.open())
        finally:
            for p in reversed(procs):
                p.stop()
    ticks = max(1, st["ticks"])
    return {
        "rate_hz": rate,
        "duration_s": duration,
        "ticks": st["ticks"],
        "late_pct": 100.0 * st["held"] / ticks,
        "held": st["held"],
        "late_arrivals": st["late"],
        "missing": st["missing"],
        "overruns": st["overruns"],
        "rtt_p50_us": st["rtt_p50_us"],
        "rtt_p99_us": st["rtt_p99_us"],
        "rtt_p999_us": st["rtt_p999_us"],
        "rtt_max_us": st["rtt_max_us"],
        "moves": moves,
        "moves_done": done,
        "logged_samples": logged,
        "affinity": st["affinity"],
        "bare": bare,
    }


def lockstep_run(steps: int, with_estimator: bool, env: dict[str, str]) -> dict[str, Any]:
    base = free_base()
    rig_id = "benchls"
    env = dict(env)
    if not with_estimator:
        env["VCMRIG_COMPENSATION__ADAPTIVE"] = "false"
    procs: list[Proc] = []
    try:
        roles = ["controller"] + (["estimator"] if with_estimator else [])
        for role in roles:
            p = Proc(vcmrig(role, base, rig_id), env)
            procs.append(p)
            p.wait_line(rf"^READY {role}")
        rig = Proc(vcmrig("rig", base, rig_id, "--lockstep", "--steps", str(steps)), env)
        procs.append(rig)
        line = rig.wait_line(r"^STATS ", timeout=600)
        stats = json.loads(line[len("STATS ") :])
    finally:
        for p in reversed(procs):
            p.stop()
    return {
        "steps": steps,
        "estimator": with_estimator,
        "adaptive": with_estimator,
        "steps_per_s": stats["steps_per_s"],
        "rtt_p50_us": stats["rtt_p50_us"],
        "rtt_p99_us": stats["rtt_p99_us"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--duration", type=float, default=30.0, help="real-time run length [s]")
    ap.add_argument("--rates", default="1000,2000", help="real-time sample rates [Hz]")
    ap.add_argument("--steps", type=int, default=30000, help="lock-step samples")
    ap.add_argument("--lowlatency", action="store_true", help="zenoh transport/unicast/lowlatency")
    ap.add_argument(
        "--bare",
        action="store_true",
        help="also run each real-time rate with rig + controller only (no estimator, no logger)",
    )
    ap.add_argument("--no-lockstep", action="store_true", help="skip the lock-step runs")
    ap.add_argument("--json", help="write the results to this file")
    args = ap.parse_args()
    env = dict(os.environ)
    env.pop("VCMRIG_CONFIG", None)
    env["PYTHONUNBUFFERED"] = "1"
    if args.lowlatency:
        env["VCMRIG_ZENOH__LOWLATENCY"] = "true"
    out: dict[str, Any] = {"conditions_before": conditions(), "realtime": [], "lockstep": []}
    runs = [(float(r), False) for r in args.rates.split(",") if r]
    if args.bare:
        runs = [(rate, bare) for rate, _ in runs for bare in (True, False)]
    for rate, bare in runs:
        r = realtime_run(rate, args.duration, env, bare=bare)
        out["realtime"].append(r)
        what = "rig+controller" if bare else "full"
        print(
            f"real-time {rate:6.0f} Hz {args.duration:.0f} s {what}: late {r['late_pct']:.3f} % "
            f"({r['held']}/{r['ticks']}: {r['late_arrivals']} late, {r['missing']} missing, "
            f"{r['overruns']} overruns)  round trip p50 {r['rtt_p50_us']:.0f} us  p99 "
            f"{r['rtt_p99_us']:.0f} us  p99.9 {r['rtt_p999_us']:.0f} us  max "
            f"{r['rtt_max_us']:.0f} us  [{r['moves_done']}/{r['moves']} moves, "
            f"logger {r['logged_samples']} samples]",
            flush=True,
        )
    for with_est in () if args.no_lockstep else (False, True):
        r = lockstep_run(args.steps, with_est, env)
        out["lockstep"].append(r)
        label = "with estimator + adaptation" if with_est else "rig + controller, no adaptation"
        print(f"lock-step {label}: {r['steps_per_s']:.0f} steps/s ({r['steps']} steps)", flush=True)
    out["conditions_after"] = conditions()
    print(
        "conditions:",
        json.dumps(out["conditions_before"]),
        "->",
        out["conditions_after"]["loadavg_1m"],
    )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
