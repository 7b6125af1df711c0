"""Ports, waits and child processes of the suites that start real processes (tests/runtime,
tests/api, tests/faults, tests/browser): one implementation of each.

Ports
    :func:`free_port_block` hands out ``n`` consecutive loopback ports (``n <= 8``; a peer mesh
    takes base + 0..3) below the kernel's ephemeral range, so that no outgoing connection can take
    one while the stack starts, and never the same port twice on this machine while the process
    that got it lives: every block is an aligned slot of :data:`SLOT` ports with a lock file in
    the temporary directory, held with ``flock`` until the process ends (the kernel releases it
    however the process ends). So two suites, two pytest runs or two xdist workers cannot be
    handed overlapping ports, and every port of the block is checked to bind (nothing else on the
    machine listens there). :func:`free_port` hands out single ports (an API, a router) from
    one such slot.
Waits
    :func:`wait_until` polls a condition until a deadline (scaled by :func:`load_scale` on a
    loaded machine) and fails saying what it waited for and the last value it saw. Tests wait on
    conditions, never sleep to synchronise.
Processes
    :class:`Proc` starts a child in its own process group with its output captured (stdout and
    stderr, the last :data:`KEEP_LINES` lines), waits for a line (its ``READY`` line) with a
    deadline, failing at once if the child exits first, and stops the whole group (a signal,
    then SIGKILL); :func:`dump_logs` formats the output of several for a failed test's report.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import os
import random
import re
import socket
import subprocess
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from signal import SIGCONT, SIGKILL, SIGTERM
from typing import Any

ROOT = Path(__file__).resolve().parents[2]

# ------------------------------------------------------------------------------------ ports
PORT_LOW = 12000
PORT_HIGH = 20000  # exclusive; lowered to the ephemeral range's start if that is lower
SLOT = 8  # ports per reserved slot: the largest block one call may ask for
LOCK_DIR = Path(tempfile.gettempdir()) / f"vcmrig-test-ports-{os.getuid()}"

_ports_lock = threading.Lock()
_held: list[int] = []  # descriptors of the slot lock files this process holds (open = locked)
_singles: list[int] = []  # the ports left of the slot that free_port() hands out
_rnd = random.Random()  # seeded from os.urandom: every process draws its own sequence


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default range is 32768-60999


def port_free(port: int) -> bool:
    """Whether a TCP socket can bind ``127.0.0.1:port`` now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _lock_slot(base: int) -> int | None:
    """The descriptor holding slot ``base``'s lock, or None when another holder has it (a
    descriptor of this process counts as another: a slot is never handed out twice)."""
    LOCK_DIR.mkdir(mode=0o700, exist_ok=True)
    fd = os.open(LOCK_DIR / str(base), os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _reserve(n: int) -> int:
    high = min(PORT_HIGH, _ephemeral_low())
    slots = (high - PORT_LOW) // SLOT
    if slots < 1:
        raise RuntimeError(f"no room for test ports below the ephemeral range ({high})")
    for _ in range(4 * slots):
        base = PORT_LOW + SLOT * _rnd.randrange(slots)
        fd = _lock_slot(base)
        if fd is None:
            continue
        if all(port_free(p) for p in range(base, base + n)):
            _held.append(fd)
            return base
        os.close(fd)  # something else listens there: leave the slot to whoever frees it
    raise RuntimeError(f"no free block of {n} ports in {PORT_LOW}-{high}")


def free_port_block(n: int = 4) -> int:
    """Base of ``n`` consecutive free loopback ports (``1 <= n <= SLOT``), reserved for this
    process: no other call, suite or process on this machine gets any of them while it lives."""
    if not 1 <= n <= SLOT:
        raise ValueError(f"a port block has 1 to {SLOT} ports, not {n}")
    with _ports_lock:
        return _reserve(n)


def free_port() -> int:
    """One free loopback port, reserved like :func:`free_port_block`'s."""
    with _ports_lock:
        while True:
            if not _singles:
                base = _reserve(SLOT)
                _singles.extend(range(base + SLOT - 1, base - 1, -1))
            port = _singles.pop()
            if port_free(port):
                return port


# ------------------------------------------------------------------------------------ waits
def load_scale() -> float:
    """Deadline multiplier on a shared machine: ``VCMRIG_TEST_TIMEOUT_SCALE`` when set, else the
    1-minute load per CPU clipped to 1 (idle) .. 4 (heavily loaded)."""
    scale = float(os.environ.get("VCMRIG_TEST_TIMEOUT_SCALE", "0") or 0)
    if scale > 0:
        return scale
    return min(4.0, max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1)))


def wait_until(cond: Callable[[], Any], timeout: float, what: str, interval: float = 0.02) -> Any:
    """Poll ``cond`` every ``interval`` s until it returns something truthy, and return that;
    after ``timeout`` s (times :func:`load_scale`) fail with ``what`` and the last value."""
    timeout *= load_scale()
    deadline = time.monotonic() + timeout
    while True:
        last = cond()
        if last:
            return last
        if time.monotonic() >= deadline:
            shown = repr(last)
            shown = shown if len(shown) <= 500 else shown[:500] + "..."
            raise AssertionError(
                f"timed out after {timeout:g} s waiting for {what} (last: {shown})"
            )
        time.sleep(interval)


# -------------------------------------------------------------------------------- processes
KEEP_LINES = 10000  # output lines kept per process (the oldest are dropped)
READY_TIMEOUT = 120.0  # [s] default wait for a READY line (times load_scale())
STOP_TIMEOUT = 15.0  # [s] grace after the stop signal before SIGKILL


class Proc:
    """A child process in its own process group (teardown stops it and its children) whose
    stdout and stderr are captured line by line.

    ``ready`` is the regular expression of its ready line (searched in each line), waited for
    by :meth:`wait_ready`; :meth:`wait_line` waits for any other.
    """

    def __init__(
        self,
        name: str,
        argv: list[str],
        env: dict[str, str],
        ready: str | None = None,
        *,
        cwd: Path = ROOT,
    ) -> None:
        self.name = name
        self.argv = argv
        self.env = env
        self.ready = ready
        self.ready_line = ""
        self.lines: deque[str] = deque(maxlen=KEEP_LINES)
        self._count = 0  # lines read so far (the kept ones are the last len(self.lines))
        self._eof = False
        self._stopped = False
        self._cv = threading.Condition()
        self.popen = subprocess.Popen(
            argv,
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,  # own process group: stop() ends it and its children
        )
        self._reader = threading.Thread(target=self._read, name=f"proc-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._count += 1
                self._cv.notify_all()
        with self._cv:
            self._eof = True
            self._cv.notify_all()

    def _note(self, text: str) -> None:
        with self._cv:
            self.lines.append(f"[test] {text}")
            self._count += 1

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self, tail: int | None = None) -> str:
        """The captured output (its last ``tail`` characters)."""
        with self._cv:
            text = "\n".join(self.lines)
        return text if tail is None else text[-tail:]

    def wait_line(self, pattern: str, timeout: float = READY_TIMEOUT) -> re.Match[str]:
        """The first line (since the start) matching the regular expression ``pattern``; fail
        after ``timeout`` s (times :func:`load_scale`), or at once when the process has exited
        without printing it."""
        rx = re.compile(pattern)
        timeout *= load_scale()
        deadline = time.monotonic() + timeout
        seen = 0  # lines searched so far
        with self._cv:
            while True:
                first = self._count - len(self.lines)  # number of the oldest kept line
                for line in itertools.islice(self.lines, max(0, seen - first), None):
                    match = rx.search(line)
                    if match:
                        return match
                seen = self._count
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"{self.name}: no line matching {pattern!r} in {timeout:g} s:\n"
                        f"{self.output(3000)}"
                    )
                if self._eof or self.popen.poll() is not None:
                    self._cv.wait(0.2)  # let the reader drain the pipe
                    if self._count == seen:
                        raise AssertionError(
                            f"{self.name} exited ({self.popen.poll()}) before a line matching "
                            f"{pattern!r}:\n{self.output(3000)}"
                        )
                    continue
                self._cv.wait(min(left, 0.5))

    def wait_ready(self, timeout: float = READY_TIMEOUT) -> str:
        """Wait for the ready line (``ready``) and return it (also kept as ``ready_line``)."""
        if self.ready is None:
            raise ValueError(f"{self.name} was started without a ready pattern")
        self.ready_line = self.wait_line(self.ready, timeout).string
        return self.ready_line

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the process group (nothing once the process has exited)."""
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.popen.pid, sig)

    def stop(self, sig: int = SIGTERM, timeout: float = STOP_TIMEOUT) -> int | None:
        """Send ``sig`` to the group (and SIGCONT, so that a stopped process sees it), SIGKILL
        the group after ``timeout`` s or once the process has exited (what it left behind);
        the exit code. Never raises; a second call only returns the exit code."""
        if self._stopped:
            return self.popen.poll()
        self._stopped = True
        if self.alive():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, sig)
                os.killpg(self.popen.pid, SIGCONT)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self._note(f"{self.name} still running {timeout:g} s after signal {sig}: SIGKILL")
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(10)
        self._reader.join(2)
        return self.popen.returncode


def dump_logs(procs: Iterable[Proc], tail: int | None = None) -> str:
    """Every process's command line, exit code and captured output (its last ``tail``
    characters), for a failed test's report."""
    parts = []
    for p in procs:
        parts.append(f"----- {p.name} (pid {p.pid}, rc {p.popen.poll()}): {' '.join(p.argv)}")
        parts.append(p.output(tail))
    return "\n".join(parts)
