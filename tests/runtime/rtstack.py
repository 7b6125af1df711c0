"""Helpers for the runtime tests: real ``python -m vcmrig`` processes on 127.0.0.1.

- every test gets its own ports (a free block of 4 for the peer mesh) and its own rig id;
- processes run in their own process group, readiness is the ``READY <role>`` line they print
  (polled with a deadline, never a fixed sleep);
- teardown SIGTERMs (then SIGKILLs) each group; the captured output of every process is printed
  when the test failed.
"""

from __future__ import annotations

import contextlib
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vcmrig.settings import Settings, load_settings

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT = 40.0


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


_used: set[int] = set()


def free_port_block(n: int = 4) -> int:
    """Base of ``n`` consecutive free loopback ports below the ephemeral range (so that no
    outgoing connection can take one), not handed out before in this session."""
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(500):
        base = rnd.randrange(12000, 20000 - n)
        block = range(base, base + n)
        if not _used.intersection(block) and all(_port_free(p) for p in block):
            _used.update(block)
            return base
    raise RuntimeError("no free port block found")


def load_scale() -> float:
    """Deadline multiplier on a shared machine: 1 when idle, up to 4 when heavily loaded."""
    scale = float(os.environ.get("VCMRIG_TEST_TIMEOUT_SCALE", "0") or 0)
    if scale > 0:
        return scale
    return min(4.0, max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1)))


def wait_for(pred: Callable[[], Any], timeout: float, what: str, interval: float = 0.02) -> Any:
    """Poll ``pred`` until it returns something truthy; fail with ``what`` after ``timeout``
    (scaled by :func:`load_scale`)."""
    timeout *= load_scale()
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


class Proc:
    """One child process with captured output."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], cwd: Path = ROOT) -> None:
        self.name = name
        self.argv = argv
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self.popen = subprocess.Popen(
            argv,
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,  # own process group: teardown kills it and its children
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self) -> str:
        with self._cv:
            return "\n".join(self.lines)

    def wait_line(self, pattern: str, timeout: float = START_TIMEOUT) -> re.Match[str]:
        """Wait for a line matching ``pattern`` (regex); fail early if the process exits."""
        rx = re.compile(pattern)
        timeout *= load_scale()
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cv:
            while True:
                for line in self.lines[seen:]:
                    match = rx.search(line)
                    if match:
                        return match
                seen = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"{self.name}: no line matching {pattern!r} in {timeout:g} s"
                    )
                if self.popen.poll() is not None and seen == len(self.lines):
                    self._cv.wait(0.2)  # let the reader drain the pipe
                    if seen == len(self.lines):
                        raise AssertionError(
                            f"{self.name} exited ({self.popen.returncode}) before {pattern!r}"
                        )
                self._cv.wait(min(left, 0.1))

    def signal(self, sig: int) -> None:
        if self.alive():
            os.killpg(self.popen.pid, sig)

    def stop(self, timeout: float = 8.0) -> int | None:
        """SIGTERM the group, SIGKILL it after ``timeout``; return the exit code. Never raises."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            self.signal(signal.SIGTERM)
        try:
            self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.lines.append(f"[test] {self.name} ignored SIGTERM for {timeout:g} s: SIGKILL")
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, signal.SIGKILL)  # also anything left in the group
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(10)
        self._reader.join(2)
        return self.popen.returncode


class Stack:
    """Launches vcmrig processes for one test with a unique rig id and port block."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.port = free_port_block(4)
        self.rig_id = "t" + uuid.uuid4().hex[:8]
        self.procs: list[Proc] = []
        self.env = dict(os.environ)
        self.env.pop("VCMRIG_CONFIG", None)
        self.env["PYTHONUNBUFFERED"] = "1"
        # the loop runs as shipped: pinned to its own CPU, the rig spinning (runtime.wait auto).
        # These tests check the plumbing, and the development machine is shared with other
        # developers' stacks pinned to the same CPU: a starved loop must not trip the
        # following-error limit or the watchdog in the middle of a plumbing test (the watchdog
        # and e-stop tests set the shipped 20 ms themselves)
        self.env["VCMRIG_CONTROLLER__FOLLOWING_ERROR_LIMIT"] = "0"
        self.env["VCMRIG_RUNTIME__WATCHDOG_MS"] = "250"

    def args(self, rig_id: str | None = None, port: int | None = None) -> list[str]:
        return ["--rig-id", rig_id or self.rig_id, "--port", str(port or self.port)]

    def settings(self, **over: Any) -> Settings:
        over.setdefault("rig", {})["id"] = over.get("rig", {}).get("id", self.rig_id)
        over.setdefault("zenoh", {}).setdefault("port", self.port)
        return load_settings(environ={}, **over)

    def start(
        self, role: str, *extra: str, name: str | None = None, ready: str | None = None,
        env: dict[str, str] | None = None, net: bool = True, timeout: float = START_TIMEOUT,
    ) -> Proc:  # fmt: skip
        argv = [sys.executable, "-m", "vcmrig", role, *(self.args() if net else []), *extra]
        proc = Proc(name or role, argv, {**self.env, **(env or {})})
        self.procs.append(proc)
        proc.wait_line(ready or rf"^READY {role}\b", timeout)
        return proc

    def services(self, *extra_rig: str, estimator: bool = True) -> dict[str, Proc]:
        out = {"rig": self.start("rig", *extra_rig), "controller": self.start("controller")}
        if estimator:
            out["estimator"] = self.start("estimator")
        return out

    def dump(self) -> str:
        parts = []
        for p in self.procs:
            parts.append(
                f"----- {p.name} (pid {p.pid}, rc {p.popen.returncode}): {' '.join(p.argv)}"
            )
            parts.append(p.output())
        return "\n".join(parts)

    def close(self) -> None:
        for p in reversed(self.procs):
            p.stop()


class Collector:
    """Subscribes on an existing session and keeps every decoded message (thread-safe append)."""

    def __init__(self, session: Any, key: str, cls: Any) -> None:
        from vcmrig.runtime.messages import CODEC, MalformedPayloadError

        self.items: list[Any] = []
        self.bad = 0

        def cb(sample: Any) -> None:
            try:
                self.items.append(CODEC.decode(sample.payload.to_bytes(), cls))
            except MalformedPayloadError:
                self.bad += 1

        self.sub = session.declare_subscriber(key, cb)

    def last(self) -> Any:
        return self.items[-1] if self.items else None

    def close(self) -> None:
        self.sub.undeclare()
