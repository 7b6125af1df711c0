"""The operator stack as separate processes (rig, controller, estimator, recorder, API), so that
each one can be killed on its own; built on the API tests' helpers (tests/api/apistack.py)."""

from __future__ import annotations

import contextlib
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import zenoh
from vcmrig.recorder.store import StoreReader
from vcmrig.runtime.session import ROLE_PORT_OFFSET

from tests.api.apistack import Stack
from tests.support.procs import ROOT, Proc, dump_logs, wait_until

CORE = ("rig", "controller", "estimator")
SMALL_TCP_BUFFER = 16384  # bytes (the kernel doubles it)
SMALL_DATA_QUEUE = 2  # batches per link


def small_buffer_zenoh(tmp: Path) -> Path:
    """``config/zenoh`` with small TCP buffers and data queues, so that a subscriber stalled for
    1-2 s overflows them and the publishers drop its messages, as on a loaded host (on this
    machine the default buffers hold seconds of telemetry). The loop's own queue is untouched."""
    dst = tmp / "zenoh"
    shutil.copytree(ROOT / "config" / "zenoh", dst)
    peer = dst / "peer.json5"
    text = peer.read_text()
    queue, link = "size: { real_time: 16, data: 16 },", "    link: {\n"
    assert queue in text and link in text, "config/zenoh/peer.json5 changed: update this helper"
    text = text.replace(queue, f"size: {{ real_time: 16, data: {SMALL_DATA_QUEUE} }},")
    tcp = f"      tcp: {{ so_sndbuf: {SMALL_TCP_BUFFER}, so_rcvbuf: {SMALL_TCP_BUFFER} }},\n"
    peer.write_text(text.replace(link, link + tcp, 1))
    conf = zenoh.Config.from_file(str(peer))
    assert json.loads(conf.get_json("transport/link/tcp/so_rcvbuf")) == SMALL_TCP_BUFFER
    assert json.loads(conf.get_json("transport/link/tx/queue/size/data")) == SMALL_DATA_QUEUE
    return dst


# ----------------------------------------------------------------------------- checks
@contextlib.contextmanager
def watch_states(stack: FaultStack) -> Iterator[tuple[list[Any], int]]:
    """Subscribe to the stack's ``rig/state`` from an outside session for the ``with`` block:
    yields the list the decoded samples are appended to and the watchdog in samples."""
    from vcmrig.runtime import messages as m
    from vcmrig.runtime.keys import Keys
    from vcmrig.runtime.ops import RigClient
    from vcmrig.settings import load_settings

    settings = load_settings(environ=stack.env)
    watchdog = round(settings.runtime.watchdog_ms * 1e-3 * settings.rig.rate_hz)  # [samples]
    client = RigClient.connect(settings)
    states: list[m.RigState] = []
    sub = client.session.declare_subscriber(
        Keys(settings.rig.id).state,
        lambda s: states.append(m.CODEC.decode(s.payload.to_bytes(), m.RigState)),
    )
    try:
        yield states, watchdog
    finally:
        sub.undeclare()
        client.close()


def loop_closed_again(stack: FaultStack, samples: int = 200, timeout: float = 30.0) -> None:
    """After a fault on the real-time rig: reset to an operational, idle stack, then the rig
    applies the controller's commands again with no safe flag, over ``samples`` samples seen by
    an outside subscriber. (A move after it is what the lock-step suite checks: on a host that
    stalls, a real-time move may trip the following-error limit by itself.)

    Behaviour, not timing: the loop is closed when the controller answers sample after sample
    (``ck`` advances with ``k``) and the rig applies those answers within its watchdog, some of
    them on time (``ck = k - 1``). The share on time is the benchmark's figure: on a host whose
    wake-ups lag by milliseconds (a stalled VM) it falls well under half without anything being
    wrong, while a loop still open (held or safe commands, ``ck = -1``) fails every clause."""
    from vcmrig.runtime import messages as m

    stack.wait_operational()
    with watch_states(stack) as (got, watchdog):
        wait_until(lambda: len(got) >= samples, timeout, f"{samples} rig/state samples")
        seen = list(got)
        applied = [s for s in seen if s.ck >= 0 and s.k - 1 - s.ck <= watchdog]
        on_time = [s for s in applied if s.ck == s.k - 1]
        answered = {s.ck for s in applied}
        why = f"{len(applied)} applied ({len(on_time)} on time) of {len(seen)} samples"
        assert len(applied) > samples // 2 and on_time, why
        assert len(answered) > samples // 4, f"{len(answered)} distinct answers: {why}"
        assert not any(s.flags & m.FLAG_SAFE for s in applied), "safe flag after the reset"


CLOSED = ("complete", "incomplete", "not_recorded")


def get_move(c: httpx.Client, mid: str) -> dict[str, Any]:
    return dict(c.get(f"/api/moves/{mid}").json())


def wait_recording(stack: FaultStack, c: httpx.Client, mid: str) -> None:
    wait_until(
        lambda: get_move(c, mid)["recording"]["status"] == "recording", 20, f"{mid} recording"
    )


def move_row(stack: FaultStack, mid: str) -> Any:
    with StoreReader(stack.data / "vcmrig.sqlite") as r:
        return r.get_move(mid)


def move_state(stack: FaultStack, mid: str) -> str | None:
    row = move_row(stack, mid)
    return None if row is None else str(row.state)


def open_rows(stack: FaultStack) -> int:
    with StoreReader(stack.data / "vcmrig.sqlite") as r:
        return r.count_moves("running") + r.count_moves("queued")


def rig_ok(c: httpx.Client) -> dict[str, Any]:
    rig = dict(c.get("/api/rig").json())
    assert not rig["faults"] and not rig["estop"] and rig["state"] == "running", rig
    return rig


def next_move_works(stack: FaultStack, c: httpx.Client) -> dict[str, Any]:
    stack.wait_operational()
    nxt = stack.wait_move(c, stack.move(c, target=0.0, duration=0.1)["id"], timeout=30)
    assert nxt["state"] == "done" and nxt["recording"]["status"] in CLOSED, nxt
    return nxt


class FaultStack(Stack):
    def start_core(self) -> None:
        for role in CORE:
            self.start_role(role).wait_ready()

    def start_role(self, role: str) -> Proc:
        argv = [*self.py, role, "--port", str(self.base)]
        if role == "rig" and self.env["VCMRIG_RIG__MODE"] == "lockstep":
            argv.append("--lockstep")
        p = self.procs[role] = Proc(role, argv, self.env, f"READY {role}")
        return p

    def start(self) -> None:
        self.start_core()
        self.start_recorder().wait_ready()
        self.start_api().wait_ready()
        self.wait_operational()

    def kill(self, role: str) -> None:
        self.procs[role].stop(signal.SIGKILL)

    def pause(self, role: str) -> None:
        """SIGSTOP the process (a stalled, not a dead, process: its sockets stay open)."""
        self.procs[role].signal(signal.SIGSTOP)

    def resume(self, role: str) -> None:
        self.procs[role].signal(signal.SIGCONT)

    def cut_link(self, a: str, b: str) -> int:
        """Drop every TCP connection between processes ``a`` and ``b`` (``ss -K``: the kernel
        aborts both ends, as a pulled cable would once noticed); the number of sockets
        destroyed. Zenoh re-establishes the link by itself (peers listed in connect/endpoints)."""
        ss = shutil.which("ss")
        if ss is None:
            raise OSError("ss (iproute2) is not installed")
        pids = {role: self.procs[role].pid for role in (a, b)}
        ports = {role: self.base + ROLE_PORT_OFFSET[role] for role in (a, b)}
        table = subprocess.run([ss, "-tnpH"], capture_output=True, text=True, check=True).stdout
        local: list[int] = []
        for line in table.splitlines():
            f = line.split()
            if len(f) < 6:
                continue
            owner = {int(x) for x in re.findall(r"pid=(\d+)", " ".join(f[5:]))}
            lport, pport = int(f[3].rsplit(":", 1)[1]), int(f[4].rsplit(":", 1)[1])
            if (pids[a] in owner and pport == ports[b]) or (pids[b] in owner and pport == ports[a]):
                local.append(lport)  # the dialling end's ephemeral port names the connection
        killed = 0
        for lport in local:
            out = subprocess.run(
                [ss, "-K", f"( sport = :{lport} or dport = :{lport} )"],
                capture_output=True, text=True, check=False,
            )  # fmt: skip
            killed += out.stdout.count("ESTAB")
        return killed

    def cut_link_for(self, a: str, b: str, seconds: float) -> int:
        """Keep the link between ``a`` and ``b`` down for ``seconds``: every connection Zenoh
        re-dials is dropped again (a cable out for that long; one ``ss -K`` alone heals in tens
        of milliseconds, faster than a 100 ms watchdog). The sockets destroyed in all."""
        killed = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            killed += self.cut_link(a, b)
        return killed

    def hog(self, seconds: float) -> list[int]:
        """A CPU hog on the loop's CPUs for ``seconds``: one busy process per loop CPU, pinned
        there, at the loop's own (normal) priority; the CPUs hogged."""
        from vcmrig.runtime.timing import plan_cpus
        from vcmrig.settings import load_settings

        cpus = plan_cpus(load_settings(environ={}).runtime, "loop")
        code = (
            "import os, sys, time\n"
            "os.sched_setaffinity(0, {int(sys.argv[1])})\n"
            "end = time.monotonic() + float(sys.argv[2])\n"
            "while time.monotonic() < end:\n"
            "    pass\n"
        )
        hogs = [
            subprocess.Popen([sys.executable, "-c", code, str(cpu), str(seconds)]) for cpu in cpus
        ]
        for h in hogs:
            h.wait(seconds + 30)
        return cpus

    def restart(self, role: str) -> None:
        if role == "recorder":
            self.start_recorder().wait_ready()
        elif role == "api":
            self.start_api().wait_ready()
        else:
            self.start_role(role).wait_ready()

    def stop(self) -> None:
        for name in ("api", "recorder", "estimator", "controller", "rig"):
            p = self.procs.get(name)
            if p is not None:
                p.stop()

    def dump(self) -> str:
        return dump_logs(self.procs.values(), tail=4000)
