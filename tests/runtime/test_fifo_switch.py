"""``runtime.fifo_when = "late"`` on real processes: a rig and a controller start under normal
scheduling; a CPU hog pinned to their CPU makes the loop late, and both switch every thread to
SCHED_FIFO, each saying so in a ``realtime`` event and the rig in ``rig/status`` -- the
controller first: a rig spinning under FIFO beside a normal controller starved it until the
watchdog tripped (the first version of this switch did that). Needs the permission to use
SCHED_FIFO (root or CAP_SYS_NICE): skipped without it."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from typing import Any

import pytest
from vcmrig.runtime import messages as m
from vcmrig.runtime.timing import plan_cpus

from tests.runtime.rtstack import Stack
from tests.runtime.test_runtime_stack import wait_running
from tests.support.procs import wait_until

pytestmark = pytest.mark.integration
HOG = (
    "import os, sys, time\n"
    "os.sched_setaffinity(0, {int(sys.argv[1])})\n"
    "end = time.monotonic() + float(sys.argv[2])\n"
    "while time.monotonic() < end:\n"
    "    pass\n"
)


def _policies(pid: int) -> set[int]:
    out = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError):  # the thread ended meanwhile
            out.add(os.sched_getscheduler(int(tid)))
    return out


def test_the_loop_switches_to_fifo_once_late(stack: Stack, client_of: Any) -> None:
    if os.geteuid() != 0:
        pytest.skip("SCHED_FIFO needs root or CAP_SYS_NICE")
    stack.env["VCMRIG_RUNTIME__REALTIME_PRIORITY"] = "20"
    stack.env["VCMRIG_RUNTIME__FIFO_WHEN"] = "late"
    procs = stack.services(estimator=False)
    c = client_of()
    wait_running(c)
    c.watch_events()
    pids = {role: procs[role].popen.pid for role in ("rig", "controller")}
    for role, pid in pids.items():
        assert _policies(pid) == {os.SCHED_OTHER}, role  # not at start-up
    cpus = plan_cpus(stack.settings().runtime, "loop")
    hogs = [subprocess.Popen([sys.executable, "-c", HOG, str(cpu), "20"]) for cpu in cpus]
    try:

        def switched(source: str) -> m.Event | None:
            return c.wait_event(
                lambda ev: (
                    ev.kind == "realtime" and ev.source == source and "SCHED_FIFO" in ev.message
                ),
                0.1,
            )

        got = wait_until(
            lambda: (r := switched("rig")) and (k := switched("controller")) and (r, k),
            30,
            "the rig and the controller to switch to SCHED_FIFO",
        )
    finally:
        for h in hogs:
            h.kill()
            h.wait(10)
    rig_ev, ctl_ev = got
    for ev in got:
        assert "switched to SCHED_FIFO 20" in ev.message and "samples late" in ev.message, ev
    assert ctl_ev.tw <= rig_ev.tw, (ctl_ev, rig_ev)  # the controller first
    trip = c.wait_event(
        lambda ev: ev.kind in ("watchdog", "fault", "estop") and ev.tw >= rig_ev.tw, 0.5
    )
    assert trip is None, trip  # the rig's switch starved nothing
    for role, pid in pids.items():
        assert _policies(pid) == {os.SCHED_FIFO}, role
    st = c.request("rig", "status")
    assert st.ok and "SCHED_FIFO 20 since" in st.data["affinity"], st.data["affinity"]
    # and the loop goes on: samples still answered
    wait_running(c)
