"""Faults whose promise is about real time, on the real-time rig (separate processes on
127.0.0.1, the shipped timing settings but for a 100 ms watchdog, see WATCHDOG_MS): a stopped
subscriber must not stall the loop, a cut rig-controller link trips the watchdog, and a CPU hog
on the loop's CPU never makes the rig apply a command older than its watchdog.

The rest of the fault suite (test_process_faults.py) checks what the other processes do and runs
the rig in lock-step held to 1 kHz.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator

import pytest
from vcmrig.runtime import messages as m

from tests.faults.faultstack import (
    CLOSED,
    FaultStack,
    loop_closed_again,
    move_row,
    move_state,
    next_move_works,
    rig_ok,
    wait_recording,
    watch_states,
)
from tests.support.procs import wait_until

pytestmark = pytest.mark.integration

FAULT_S = 1.5  # how long a SIGSTOPped process stays stopped [s]
LINK_DOWN_S = 0.5  # how long the rig-controller link stays cut [s] (> the watchdog)


#: The watchdog of this module's rig [ms]. The shipped 20 ms is exercised by tests/runtime (the
#: controller killed mid-move); here the stack also runs the recorder, the API and the estimator
#: beside the loop, and this VM's scheduling stalls reach 20 ms in bad minutes (the reference
#: loop, rtref, measured max 19.7 ms beside its 8 % misses): a 20 ms watchdog would trip before
#: the fault under test is injected. Every assertion is relative to this value.
WATCHDOG_MS = "100"


@pytest.fixture(scope="module")
def rt_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FaultStack]:
    s = FaultStack(
        tmp_path_factory.mktemp("rtfaults"),
        mode="realtime",
        extra_env={"VCMRIG_RUNTIME__WATCHDOG_MS": WATCHDOG_MS},
    )
    try:
        s.start()
        yield s
    finally:
        s.stop()


@pytest.mark.parametrize("role", ["estimator", "recorder", "api"])
def test_sigstop_of_an_auxiliary_process_does_not_stall_the_loop(
    rt_stack: FaultStack, role: str
) -> None:
    """A stopped subscriber (SIGSTOP: its sockets stay open, its buffers fill) must not
    back-pressure the rig: the move running meanwhile ends done, no fault is latched, and the
    process catches up after SIGCONT."""
    stack = rt_stack
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=0.005, duration=1.0)["id"]
        wait_recording(stack, c, mid)
        stack.pause(role)
        try:
            time.sleep(FAULT_S)  # the fault lasts this long (not a synchronisation)
        finally:
            stack.resume(role)
        move = stack.wait_move(c, mid, timeout=60)
        assert move["state"] == "done", move
        rec = move["recording"]
        assert rec["status"] in CLOSED
        print(f"SIGSTOP {role} {FAULT_S} s: recording {rec['status']}, gaps {rec['gaps']}")
        rig_ok(c)
        next_move_works(stack, c)


def test_link_cut_between_rig_and_controller_goes_safe_and_recovers(rt_stack: FaultStack) -> None:
    """The TCP link between rig and controller dropped mid-move for 0.5 s (``ss -K`` of every
    connection Zenoh re-dials meanwhile): the rig's output
    is 0 within the watchdog of the last command it got, and stays 0; the move ends with a
    reason; Zenoh re-links by itself and after a reset the loop is closed again."""
    stack = rt_stack
    stack.wait_operational()
    with watch_states(stack) as (states, watchdog), stack.client() as c:
        mid = stack.move(c, target=0.006, duration=2.0)["id"]
        wait_recording(stack, c, mid)
        k_cut = states[-1].k
        try:
            killed = stack.cut_link_for("rig", "controller", LINK_DOWN_S)
        except (OSError, subprocess.CalledProcessError) as exc:
            pytest.skip(f"cannot drop TCP connections here: {exc}")
        if killed == 0:
            pytest.skip("ss -K destroyed no socket (kernel without INET_DIAG_DESTROY?)")
        wait_until(lambda: any(s.flags & m.FLAG_SAFE for s in states[-50:]), 10, "safe")
        after = [s for s in list(states) if s.k > k_cut]
        i = next(i for i, s in enumerate(after) if s.flags & m.FLAG_SAFE)
        safe = after[i]
        # every sample from the safe one on has u = 0 (until the reset below)
        assert all(s.u == 0.0 for s in after[i:]), [s for s in after[i:] if s.u][:3]
        # and the rig went safe within the watchdog of the last command that reached it
        last_ck = max(s.ck for s in after[: i + 1])
        assert safe.k - 1 - last_ck <= watchdog + 1, (safe, last_ck)
        move = stack.wait_move(c, mid, timeout=30, recorded=False)
        assert move["state"] in ("aborted", "failed") and move["reason"], move
        wait_until(lambda: move_state(stack, mid) not in (None, "running"), 20, "recorded end")
        assert move_row(stack, mid).reason, move_row(stack, mid)
        # the link is back (Zenoh re-dials its connect endpoints): reset, then move again
        loop_closed_again(stack)
        rig_ok(c)


HOG_S = 2.0  # how long the CPU hog runs [s]


def test_cpu_hog_on_the_loop_cpu_keeps_the_watchdog_invariant(rt_stack: FaultStack) -> None:
    """A busy process pinned to the loop's CPU for 2 s in the middle of a move, at the loop's
    own priority: whatever the loop then manages, the rig never applies a command older than
    its watchdog (such a sample has u = 0 and the safe flag), the move ends in a terminal state
    (with a reason if it did not finish), its recording is closed, and after a reset the loop
    is closed again."""
    stack = rt_stack
    stack.wait_operational()
    with watch_states(stack) as (states, watchdog), stack.client() as c:
        mid = stack.move(c, target=0.006, duration=3.0)["id"]
        wait_recording(stack, c, mid)
        k0 = states[-1].k
        cpus = stack.hog(HOG_S)
        move = stack.wait_move(c, mid, timeout=60, recorded=False)
        assert move["state"] in ("done", "aborted", "failed"), move
        assert move["state"] == "done" or move["reason"], move
        during = [s for s in list(states) if s.k > k0]
        assert len(during) > 100, len(during)
        stale = [s for s in during if s.ck >= 0 and s.k - 1 - s.ck > watchdog + 1]
        unsafe = [s for s in stale if s.u != 0.0 or not s.flags & m.FLAG_SAFE]
        assert not unsafe, unsafe[:3]
        late = sum(1 for s in during if s.ck >= 0 and s.k - 1 - s.ck > 0)
        print(
            f"CPU hog on CPU {cpus} for {HOG_S} s: move {move['state']} "
            f"({move.get('reason') or 'no fault'}), {late}/{len(during)} samples late, "
            f"{len(stale)} older than the watchdog (all safe); rig: "
            f"{c.get('/api/rig').json()['faults']}"
        )
        wait_until(lambda: move_row(stack, mid).recording in CLOSED, 30, "recording closed")
        loop_closed_again(stack)
        rig_ok(c)


def test_sigstop_of_the_controller_trips_the_watchdog_and_recovers(rt_stack: FaultStack) -> None:
    """The controller stopped (SIGSTOP, its sockets open) for 1.5 s mid-move: the rig's output
    is 0 from the first sample whose command is older than the watchdog and stays 0; the move
    ends with a reason; after SIGCONT and a reset the loop is closed again."""
    stack = rt_stack
    stack.wait_operational()
    with watch_states(stack) as (states, watchdog), stack.client() as c:
        mid = stack.move(c, target=-0.004, duration=2.0)["id"]
        wait_recording(stack, c, mid)
        k0 = states[-1].k
        stack.pause("controller")
        try:
            wait_until(lambda: any(s.flags & m.FLAG_SAFE for s in states[-50:]), 10, "safe")
            time.sleep(FAULT_S)  # the fault lasts this long (not a synchronisation)
        finally:
            stack.resume("controller")
        after = [s for s in list(states) if s.k > k0]
        i = next(i for i, s in enumerate(after) if s.flags & m.FLAG_SAFE)
        assert all(s.u == 0.0 for s in after[i:]), [s for s in after[i:] if s.u][:3]
        last_ck = max(s.ck for s in after[: i + 1])
        assert after[i].k - 1 - last_ck <= watchdog + 1, (after[i], last_ck)
        stale = [s for s in after if s.ck >= 0 and s.k - 1 - s.ck > watchdog + 1]
        assert all(s.u == 0.0 for s in stale), [s for s in stale if s.u][:3]
        move = stack.wait_move(c, mid, timeout=30, recorded=False)
        assert move["state"] in ("aborted", "failed") and move["reason"], move
        wait_until(lambda: move_row(stack, mid).recording in CLOSED, 30, "recording closed")
        loop_closed_again(stack)
        rig_ok(c)


def test_sigkill_of_the_rig_closes_the_move_and_a_new_rig_run_is_driven(
    rt_stack: FaultStack,
) -> None:
    """The rig (emulator) killed mid-move: the controller e-stops and the move ends aborted, "rig
    lost" (it was recorded "done" with the axis 4 mm short before), its recording is closed
    (the samples up to the kill stored), and a restarted rig (a new run: new epoch) is armed and
    driven by the same controller after a reset."""
    stack = rt_stack
    stack.wait_operational()
    with stack.client() as c:
        mid = stack.move(c, target=0.004, duration=2.0)["id"]
        wait_recording(stack, c, mid)
        stack.kill("rig")
        move = stack.wait_move(c, mid, timeout=30, recorded=False)
        assert move["state"] in ("aborted", "failed"), move
        assert "rig lost" in (move["reason"] or ""), move  # the cause, not "done" or "e-stop"
        wait_until(lambda: move_row(stack, mid).recording in CLOSED, 30, "recording closed")
        row = move_row(stack, mid)
        assert row.counts.get("state", 0) > 0, row  # the samples before the kill are stored
        stack.restart("rig")
        loop_closed_again(stack)
        rig_ok(c)


def test_sigstop_of_the_rig_mid_move_ends_the_move_and_recovers(rt_stack: FaultStack) -> None:
    """The rig (emulator) stopped 1.5 s mid-move (SIGSTOP: its clock, plant and sockets frozen):
    when it runs again it never applies a command older than its watchdog (the emulated time is
    paused over its own stall, see README "Real time"), the move ends in a terminal state (with a
    reason if it did not finish), its recording is closed, and after a reset the loop is closed
    again."""
    stack = rt_stack
    stack.wait_operational()
    with watch_states(stack) as (states, watchdog), stack.client() as c:
        mid = stack.move(c, target=-0.002, duration=2.0)["id"]
        wait_recording(stack, c, mid)
        k0 = states[-1].k
        stack.pause("rig")
        try:
            time.sleep(FAULT_S)  # the fault lasts this long (not a synchronisation)
        finally:
            stack.resume("rig")
        move = stack.wait_move(c, mid, timeout=30, recorded=False)
        assert move["state"] == "done" or move["reason"], move
        after = [s for s in list(states) if s.k > k0]
        assert len(after) > 100, len(after)
        stale = [s for s in after if s.ck >= 0 and s.k - 1 - s.ck > watchdog + 1]
        assert all(s.u == 0.0 for s in stale), [s for s in stale if s.u][:3]
        wait_until(lambda: move_row(stack, mid).recording in CLOSED, 30, "recording closed")
        loop_closed_again(stack)
        rig_ok(c)
