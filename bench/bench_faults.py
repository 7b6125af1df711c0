"""Fault table for the auxiliary processes and the loop's link (real stack, separate processes,
loopback).

Each row injects one fault (SIGKILL, then restart; SIGSTOP for 1.5 s; garbage) in the middle of
a 0.6 s move and reports what the promise is about:
the move's terminal state and reason, the recording status, samples lost (recording gaps of the
per-sample streams state/command/status, and of the sparse ones: params/*, truth), whether
the rig or controller latched a fault (``loop_fault``: the loop does not depend on these
processes, but on a loaded host the CPU burst of a dying process can stall it) and the time
from the restart of the killed process to an operational, idle stack. The controller/rig faults
(watchdog, e-stop latency) are measured by the runtime benchmarks, not here.

    .venv/bin/python bench/bench_faults.py [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the tests package (tests.faults.faultstack)

import zenoh  # noqa: E402
from benchout import print_rows  # noqa: E402
from vcmrig.runtime import messages as m  # noqa: E402
from vcmrig.runtime.keys import Keys  # noqa: E402
from vcmrig.runtime.ops import RigClient  # noqa: E402
from vcmrig.settings import load_settings  # noqa: E402

from tests.faults.faultstack import FaultStack  # noqa: E402
from tests.support.procs import wait_until  # noqa: E402

DENSE = ("state", "command", "status")  # per-sample streams; others: params/*, truth


def _stall(stack: FaultStack, role: str, seconds: float = 1.5) -> None:
    stack.pause(role)
    try:
        time.sleep(seconds)  # the fault's duration
    finally:
        stack.resume(role)


def _garbage(stack: FaultStack) -> None:
    keys = Keys("rig1")
    client = RigClient.connect(load_settings(environ={"VCMRIG_ZENOH__PORT": str(stack.base)}))
    try:
        for key in (keys.state, keys.command, keys.rig_trace, keys.controller_trace, keys.events):
            for payload in (b"\xc1", b"\x92\x01\x02", m.CODEC.encode(m.Empty())):
                client.session.put(key, payload, encoding=zenoh.Encoding("application/msgpack"))
        for role, op in (("rig", "scenario"), ("controller", "gains")):
            list(
                client.session.get(
                    keys.request(role, op),
                    payload=m.CODEC.encode(m.Empty()) + b"",
                    timeout=5.0,
                )
            )
    finally:
        client.close()


def _cut(stack: FaultStack) -> None:
    if stack.cut_link("rig", "controller") == 0:
        raise RuntimeError("ss -K destroyed no socket")


def _hog(stack: FaultStack) -> None:
    stack.hog(2.0)


def _row(stack: FaultStack, fault: str, inject: Callable[[], None], restart: str | None) -> Any:
    stack.wait_operational()
    with stack.client() as c:
        faults_before = c.get("/api/rig").json()["faults"]
        mid = stack.move(c, target=0.004, duration=0.6)["id"]
        wait_until(
            lambda: c.get(f"/api/moves/{mid}").json()["recording"]["status"] == "recording",
            20,
            "recording",
        )
    inject()
    loop_fault: list[str] | None = None
    if restart != "api":
        with stack.client() as c:
            stack.wait_move(c, mid, timeout=30, recorded=False)
            loop_fault = [f for f in c.get("/api/rig").json()["faults"] if f not in faults_before]
    t0 = time.monotonic()
    if restart is not None:
        stack.restart(restart)
    try:
        stack.wait_operational()
        recovered: float | str = round(time.monotonic() - t0, 2)
    except AssertionError:
        with stack.client() as c:
            rig = c.get("/api/rig").json()
        alive = {k: v["alive"] for k, v in rig["processes"].items()}
        recovered = f"not in 60 s: {rig['controller_state']}, {rig['faults']}, {alive}"
    with stack.client() as c:
        move = stack.wait_move(c, mid, timeout=30)
        if loop_fault is None:
            loop_fault = list(c.get("/api/rig").json()["faults"])
    rec = move["recording"]
    gaps = rec.get("gaps", [])
    # samples of the move never stored at all (after the last stored one, e.g. while no
    # recorder ran): up to the end of the move, per dense stream
    tail = 0
    if move.get("k_end") is not None and rec.get("k_first") is not None:
        expected = move["k_end"] - rec["k_first"] + 1
        tail = sum(max(0, expected - rec["samples"].get(s, 0)) for s in DENSE)
    return {
        "fault": fault,
        "move": move["state"],
        "reason": move.get("reason") or "",
        "recording": rec["status"],
        "lost_dense": max(sum(g["n"] for g in gaps if g["stream"] in DENSE), tail),
        "lost_other": sum(g["n"] for g in gaps if g["stream"] not in DENSE),
        "loop_fault": "; ".join(loop_fault) or "none",
        "recovered_s": recovered,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        stack = FaultStack(Path(tmp), mode="realtime")
        try:
            stack.start()
            plan: list[tuple[str, Callable[[], None], str | None]] = [
                ("SIGKILL estimator mid-move", lambda: stack.kill("estimator"), "estimator"),
                ("SIGKILL recorder mid-move", lambda: stack.kill("recorder"), "recorder"),
                ("SIGKILL API mid-move", lambda: stack.kill("api"), "api"),
                ("SIGSTOP estimator 1.5 s mid-move", lambda: _stall(stack, "estimator"), None),
                ("SIGSTOP recorder 1.5 s mid-move", lambda: _stall(stack, "recorder"), None),
                ("SIGSTOP API 1.5 s mid-move", lambda: _stall(stack, "api"), None),
                ("garbage on every key + bad requests", lambda: _garbage(stack), None),
                # the loop's own link: the rig must go safe (loop_fault), then recover by reset
                ("TCP link rig-controller cut (ss -K)", lambda: _cut(stack), None),
                ("CPU hog on the loop CPU 2 s mid-move", lambda: _hog(stack), None),
            ]
            for fault, inject, restart in plan:
                rows.append(_row(stack, fault, inject, restart))
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        finally:
            stack.stop()
    print_rows(
        rows,
        "Auxiliary-process faults mid-move (0.6 s move, real-time 1 kHz)",
        as_json=bool(args.json),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
