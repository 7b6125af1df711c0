"""Process timing set-up and absolute-deadline waiting (see ../shared/NOTES.md §4).

- CPU affinity: the loop pair (rig + controller) on one CPU, everything else on the others.
- Timer slack 1 ns via ``prctl(PR_SET_TIMERSLACK)`` so that sleeps wake on time.
- Nice -20 for every rig + controller thread where permitted (`runtime.loop_nice`): a process
  nobody pinned that lands on the loop CPU is preempted at the loop's next wake-up.
- Optional SCHED_FIFO (off by default: it needs CAP_SYS_NICE and can starve a shared machine).
- :class:`DeadlineClock`: sleep with ``clock_nanosleep(TIMER_ABSTIME)`` until ``spin`` before the
  deadline, then spin with ``os.sched_yield()`` (never ``time.sleep(0)``; a pure-Python spin would
  starve Zenoh's callback threads of the GIL).

Every function falls back gracefully and says what was applied.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final, Literal

from vcmrig.settings import RuntimeSettings

PR_SET_TIMERSLACK: Final = 29
PR_SET_PDEATHSIG: Final = 1
CLOCK_MONOTONIC: Final = 1
TIMER_ABSTIME: Final = 1

Group = Literal["loop", "aux"]
LOOP_ROLES: Final = frozenset({"rig", "controller"})


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name or "libc.so.6", use_errno=True)
    except OSError:
        return None


_LIBC: Final = _libc()


def set_timer_slack(ns: int) -> bool:
    """Set this thread's (and future threads') timer slack; False when unavailable."""
    if _LIBC is None:
        return False
    return int(_LIBC.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0)) == 0


def set_parent_death_signal(sig: int) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux)."""
    if _LIBC is None:
        return False
    return int(_LIBC.prctl(PR_SET_PDEATHSIG, ctypes.c_ulong(sig), 0, 0, 0)) == 0


def available_cpus() -> list[int]:
    """CPUs this process may use: the cgroup's cpuset if known, else every CPU.

    Not ``sched_getaffinity(0)``: that is the mask inherited from the parent (``vcmrig up`` pins
    itself to the auxiliary CPUs), which would leave no loop CPU for the children."""
    for path in ("/sys/fs/cgroup/cpuset.cpus.effective", "/sys/fs/cgroup/cpuset/cpuset.cpus"):
        try:
            text = Path(path).read_text().strip()
        except OSError:
            continue
        cpus = _parse_cpulist(text)
        if cpus:
            return cpus
    return list(range(os.cpu_count() or 1))


def _parse_cpulist(text: str) -> list[int]:
    out: set[int] = set()
    for chunk in text.split(","):
        part = chunk.strip()
        if not part:
            continue
        lo, _, hi = part.partition("-")
        try:
            out.update(range(int(lo), int(hi or lo) + 1))
        except ValueError:
            return []
    return sorted(out)


def plan_cpus(rt: RuntimeSettings, group: Group, cpus: Sequence[int] | None = None) -> list[int]:
    """CPUs for a group: configured ones, else loop = the last CPU and aux = the others."""
    cpus = list(cpus) if cpus is not None else available_cpus()
    wanted = rt.loop_cpus if group == "loop" else rt.aux_cpus
    if wanted:
        return [c for c in wanted if c in cpus] or cpus
    if len(cpus) < 2:
        return cpus
    loop = [cpus[-1]]
    return loop if group == "loop" else [c for c in cpus if c not in loop]


def renice_all_threads(nice: int) -> int:
    """Set the nice value of every thread of this process (Linux nice is per thread; threads
    created later inherit their creator's); return how many threads took it.

    Raises
    ------
    PermissionError
        Lowering the nice value below the current one is not permitted (no CAP_SYS_NICE and
        RLIMIT_NICE too low): nothing changed.
    """
    n = 0
    for tid in _threads_main_first():
        try:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
            n += 1
        except PermissionError:
            if n == 0:
                raise
        except (ProcessLookupError, OSError):
            pass  # the thread ended meanwhile
    return n


def _threads_main_first() -> list[int]:
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]
    main = os.getpid()
    return sorted(tids, key=lambda t: t != main)  # the main thread first: a refusal changes nothing


def fifo_all_threads(priority: int) -> int:
    """Put every thread of this process in ``SCHED_FIFO`` at ``priority`` (threads created later
    inherit it); return how many threads took it.

    Raises
    ------
    PermissionError
        Not permitted (no CAP_SYS_NICE, RLIMIT_RTPRIO too low): nothing changed.
    """
    n = 0
    for tid in _threads_main_first():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            n += 1
        except PermissionError:
            if n == 0:
                raise
        except OSError:
            pass  # the thread ended meanwhile
    return n


def pin_all_threads(cpus: Sequence[int]) -> int:
    """Set the affinity of every thread of this process (threads inherit it from their creator,
    and Zenoh starts some of its threads at import); return how many threads were pinned."""
    n = 0
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
            n += 1
        except OSError:
            pass  # the thread ended meanwhile
    return n


@dataclass
class TimingReport:
    """What was applied (printed at start-up and published in rig/status)."""

    applied: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    cpus: list[int] = field(default_factory=list)
    wait: str = "sleep"  # how the rig waits for its deadlines (runtime.wait resolved)
    fifo: bool = False  # SCHED_FIFO was applied (at priority ``fifo_priority``)
    fifo_priority: int = 0
    nice: int = 0  # the nice value applied to every thread (0: none)

    def repin(self) -> None:
        """Pin (and renice / make real-time, as at set-up) the threads started since set-up
        (call once the Zenoh session is open)."""
        if self.cpus:
            pin_all_threads(self.cpus)
        with contextlib.suppress(OSError):
            if self.nice:
                renice_all_threads(self.nice)
            if self.fifo:
                fifo_all_threads(self.fifo_priority)

    def describe(self) -> str:
        text = "; ".join(self.applied) or "nothing"
        if self.skipped:
            text += " (not applied: " + "; ".join(self.skipped) + ")"
        return text


def _renice(rep: TimingReport, nice: int) -> None:
    """Renice every thread of the process to ``nice``; what happened noted in ``rep``."""
    try:
        n = renice_all_threads(nice)
        rep.applied.append(f"nice {nice} ({n} threads)")
        rep.nice = nice
    except (AttributeError, OSError) as exc:
        rep.skipped.append(f"nice {nice}: {exc}")


def setup_process(role: str, rt: RuntimeSettings, *, realtime: bool = True) -> TimingReport:
    """Apply affinity, timer slack, scheduler and GC settings for ``role``."""
    rep = TimingReport()
    group: Group = "loop" if role in LOOP_ROLES else "aux"
    if rt.pin_cores:
        cpus = plan_cpus(rt, group)
        try:
            os.sched_setaffinity(0, cpus)
            pin_all_threads(cpus)
            rep.cpus = cpus
            rep.applied.append(f"cpus={','.join(map(str, cpus))} ({group})")
        except (AttributeError, OSError) as exc:
            rep.skipped.append(f"affinity: {exc}")
    else:
        rep.skipped.append("affinity: runtime.pin_cores=false")
    if role == "router" and rt.loop_nice != 0:
        # in client mode every sample and command passes through the router (on the aux CPUs)
        _renice(rep, rt.loop_nice)
    if group == "loop" and realtime:
        if set_timer_slack(rt.timer_slack_ns):
            rep.applied.append(f"timerslack={rt.timer_slack_ns}ns")
        else:
            rep.skipped.append("timer slack: prctl unavailable")
        if rt.loop_nice != 0:
            _renice(rep, rt.loop_nice)
        if rt.realtime_priority > 0 and rt.fifo_when == "late":
            rep.applied.append(
                f"SCHED_FIFO {rt.realtime_priority} once late (> {LATE_SHARE:.0%} of "
                f"{LATE_WINDOW} samples)"
            )
        elif rt.realtime_priority > 0:
            try:
                n = fifo_all_threads(rt.realtime_priority)
                rep.applied.append(f"SCHED_FIFO {rt.realtime_priority} ({n} threads)")
                rep.fifo, rep.fifo_priority = True, rt.realtime_priority
            except (AttributeError, OSError) as exc:
                rep.skipped.append(f"SCHED_FIFO: {exc}")
    if role == "rig" and realtime:
        rep.wait, why = _choose_wait(rt.wait, rep.cpus)
        rep.applied.append(f"wait={rep.wait}{why}")
    if group == "loop":
        group_name = autogroup()
        if group_name:  # rig and controller must share it (README: Real time)
            rep.applied.append(group_name)
    if group == "loop" and rt.zenoh_runtime and "ZENOH_RUNTIME" not in os.environ:
        os.environ["ZENOH_RUNTIME"] = rt.zenoh_runtime  # read when the first session opens
        rep.applied.append(f"ZENOH_RUNTIME={rt.zenoh_runtime}")
    if group == "loop":
        # a request handler (a Zenoh thread) computing a move plan holds the GIL; the loop thread
        # waiting for it would get it only after the 5 ms default switch interval
        sys.setswitchinterval(rt.gil_switch_us * 1e-6)
        rep.applied.append(f"gil switch {rt.gil_switch_us:g}us")
        # no cyclic garbage is created per sample; collect once now and freeze what exists
        gc.collect()
        gc.freeze()
        gc.disable()
        rep.applied.append("gc frozen+disabled")
    return rep


LATE_WINDOW: Final = 1000
"""Samples per window of :class:`FifoSwitch` (1 s at 1 kHz)."""
LATE_SHARE: Final = 0.01
"""Late (held) share of a window above which :class:`FifoSwitch` switches (the rig's own
``realtime_ok`` threshold)."""


class FifoSwitch:
    """``runtime.fifo_when = "late"``: put this process's threads in ``SCHED_FIFO`` (at
    ``runtime.realtime_priority``) once the loop is late, not at start-up.

    On a quiet host normal scheduling of a spinning rig is the better one (README "Real time":
    0.01-0.09 % late vs 0.1-0.5 % under FIFO on this 2-vCPU VM), under interference FIFO is
    (three unpinned CPU hogs: 0.4 % vs 37 %). :meth:`late` says when a window of ``window``
    samples had more than ``share`` of them late; :meth:`apply` switches (once: a host that
    interfered once is kept from doing it again, no oscillation between policies). The rig feeds
    its tick and held counters, the controller the samples it answered and those the rig flagged
    as held. Order matters on a shared CPU: a rig spinning under FIFO leaves a normal-priority
    controller only its ``fifo_window_us`` per period (measured: the watchdog tripped), so the
    controller switches first and the rig only once the controller reports ``fifo``.
    """

    def __init__(
        self,
        report: TimingReport,
        priority: int,
        window: int = LATE_WINDOW,
        share: float = LATE_SHARE,
    ) -> None:
        self.report = report
        self.priority = priority
        self.window = window
        self.share = share
        self.done = False
        self._t0 = self._l0 = 0

    def late(self, samples: int, late: int) -> str | None:
        """Feed cumulative counts (restarting counters are followed); return why, when the
        window just completed had too many late samples, else ``None``."""
        if self.done:
            return None
        if samples < self._t0 or late < self._l0:  # the counters were restarted
            self._t0, self._l0 = samples, late
            return None
        n = samples - self._t0
        if n < self.window:
            return None
        frac = (late - self._l0) / n
        self._t0, self._l0 = samples, late
        return f"{100 * frac:.1f} % of {n} samples late" if frac > self.share else None

    def apply(self, why: str) -> tuple[bool, str]:
        """Switch every thread to SCHED_FIFO (once); ``(switched, message)``."""
        self.done = True
        try:
            threads = fifo_all_threads(self.priority)
        except (AttributeError, OSError) as exc:
            self.report.skipped.append(f"SCHED_FIFO once late: {exc}")
            return False, f"{why}: SCHED_FIFO {self.priority} not permitted ({exc})"
        self.report.fifo, self.report.fifo_priority = True, self.priority
        self.report.applied.append(f"SCHED_FIFO {self.priority} since {why}")
        return True, f"{why}: switched to SCHED_FIFO {self.priority} ({threads} threads)"

    def update(self, samples: int, late: int) -> tuple[bool, str] | None:
        """:meth:`late`, then :meth:`apply` when it says so (the controller's use)."""
        why = self.late(samples, late)
        return None if why is None else self.apply(why)


def autogroup() -> str:
    """This process's Linux scheduling autogroup (one per session, when
    ``kernel.sched_autogroup_enabled`` is 1), e.g. ``"autogroup-1528"``; "" when there is none.

    A spinning rig hands the CPU to the controller with ``sched_yield()`` only within one group:
    started from different sessions (two terminals, ``setsid``) the two are scheduled as separate
    groups and the answer waits for the rig's time slice (measured +30-60 us round trip)."""
    try:
        if Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() != "1":
            return ""
        return Path("/proc/self/autogroup").read_text().split()[0].lstrip("/")
    except (OSError, IndexError):
        return ""


_SPIN_LOCKS: list[int] = []  # flock'ed file descriptors, held for the life of the process


def _choose_wait(wanted: str, cpus: Sequence[int]) -> tuple[str, str]:
    """Resolve ``runtime.wait``: ``auto`` spins only when the rig is pinned to loop CPUs that are
    not all the CPUs there are, and no other rig already spins there (one lock file per CPU, in
    the temporary directory, held while the process lives); otherwise it sleeps.

    A spinning rig yields (``sched_yield``) thousands of times per period; Linux's EEVDF
    scheduler pushes a yielding task's virtual deadline back at every yield, so any other task
    that lands on the loop CPU -- a shell, a compiler, a browser nobody pinned, whatever its nice
    value -- runs its full slice, to the next scheduler tick (4 ms at HZ=250), before the rig
    ticks again: 1-16 ms gaps of the rig's clock, traced with ``sched_switch`` on this machine
    under load (README: Real time). Under ``SCHED_FIFO`` it cannot: the loop spins with a
    window for normal tasks (:class:`DeadlineClock`)."""
    if wanted != "auto":
        return wanted, ""
    if not cpus or len(cpus) >= len(available_cpus()):
        return "sleep", " (auto: no loop CPU of its own)"
    import fcntl
    import tempfile

    for cpu in cpus:
        path = Path(tempfile.gettempdir()) / f"vcmrig-spin-cpu{cpu}.lock"
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _SPIN_LOCKS.append(fd)
        return "spin", f" (auto: loop CPU {cpu} is this rig's)"
    return "sleep", " (auto: another rig already spins on the loop CPU)"


WINDOW_GUARD_NS: Final = 400_000
"""The window (``fifo_window_us``) is slept only when it ends at least this long before the next
deadline [ns]: waking an idle vCPU takes up to a few hundred microseconds."""


class DeadlineClock:
    """Absolute deadlines ``t0 + k*period`` on CLOCK_MONOTONIC (nanoseconds).

    Two ways of waiting (``runtime.wait``):

    - ``"spin"`` (default): spin the whole period calling ``os.sched_yield()``. Each call releases
      the GIL and hands the CPU to whatever else is runnable on it -- the controller process, pinned
      to the same CPU, and the Zenoh threads -- so the loop wakes within microseconds of its
      deadline and the controller's answer is never queued behind a sleeping timer. It costs one
      CPU (the loop CPU), as on a real-time host with a dedicated core.
    - ``"sleep"``: ``clock_nanosleep(TIMER_ABSTIME)`` until ``spin`` before the deadline, then the
      same yield-spin. Cheaper, but every wake-up depends on the host's timer latency: measured
      10x more late commands on a 2-vCPU VM (bench/bench_runtime.py).

    ``window_s`` (spin under ``SCHED_FIFO``, ``runtime.fifo_window_us``): once per period, after
    the housekeeping, the rig sleeps this long. A FIFO thread's ``sched_yield()`` lets only FIFO
    threads of its own priority run (the controller's, all FIFO too); without the window the
    kernel's per-CPU threads (softirq, workqueues) would never run on the loop CPU, and RT
    throttling would stop the loop for 50 ms every second. Nothing of normal priority can
    delay the loop by more than the window.
    """

    def __init__(
        self, period_s: float, spin_s: float, wait: str = "spin", window_s: float = 0.0
    ) -> None:
        if wait not in ("spin", "sleep"):
            raise ValueError(f"wait must be 'spin' or 'sleep', got {wait!r}")
        self.period_ns = round(period_s * 1e9)
        self.spin_ns = round(spin_s * 1e9)
        self.window_ns = round(window_s * 1e9)
        self.wait = wait
        self.t0_ns = time.monotonic_ns()
        self._ts = _Timespec()
        self._nanosleep = None if _LIBC is None else _LIBC.clock_nanosleep

    def start(self, t0_ns: int | None = None) -> None:
        self.t0_ns = time.monotonic_ns() if t0_ns is None else t0_ns

    def deadline(self, k: int) -> int:
        return self.t0_ns + k * self.period_ns

    def sleep_until(self, deadline_ns: int) -> None:
        """Sleep (not spin) until ``deadline_ns``."""
        if self._nanosleep is not None:
            ts = self._ts
            ts.tv_sec, ts.tv_nsec = divmod(deadline_ns, 1_000_000_000)
            while self._nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None) == 4:
                pass  # EINTR: sleep again to the same absolute deadline
            return
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining / 1e9)

    def wait_until(
        self,
        deadline_ns: int,
        work: Callable[[], None] | None = None,
        ready: Callable[[], bool] | None = None,
    ) -> int:
        """Wait for ``deadline_ns`` (see the class doc); return the lag [ns] (>= 0).

        ``work`` (the last tick's housekeeping) runs once during the wait, when ``ready()`` says
        the answer to the last sample is in or half a period before the deadline, whichever
        comes first: never between a ``put()`` and its answer, when the loop CPU is the
        controller's (the scheduler would let this thread finish its slice first). Blocking
        instead of spinning until the answer was measured slower: an idle vCPU halts, and waking
        it costs more than the spin (bench/bench_runtime.py)."""
        clock = time.monotonic_ns
        yield_ = os.sched_yield
        now = clock()
        if work is not None:
            late_start = deadline_ns - self.period_ns // 2
            while now < late_start and (ready is None or not ready()):
                yield_()
                now = clock()
            work()
            if self.window_ns and deadline_ns - clock() > self.window_ns + WINDOW_GUARD_NS:
                self.sleep_until(clock() + self.window_ns)  # normal tasks' share of the CPU
        if self.wait == "sleep" and deadline_ns - clock() > self.spin_ns:
            self.sleep_until(deadline_ns - self.spin_ns)
        now = clock()
        while now < deadline_ns:
            yield_()
            now = clock()
        return now - deadline_ns
