"""The runtime tests' stack: real ``python -m vcmrig`` processes on 127.0.0.1.

- every test gets its own ports (a reserved block of 4 for the peer mesh) and its own rig id;
- processes run in their own process group, readiness is the ``READY <role>`` line they print
  (waited for with a deadline, never a fixed sleep);
- teardown SIGTERMs (then SIGKILLs) each group; the captured output of every process is printed
  when the test failed.

Ports, waits and processes are :mod:`tests.support.procs`'s.
"""

from __future__ import annotations

import os
import sys
import uuid
from pathlib import Path
from typing import Any

from vcmrig.settings import Settings, load_settings

from tests.support.procs import Proc, dump_logs, free_port_block

START_TIMEOUT = 40.0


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
        proc = Proc(name or role, argv, {**self.env, **(env or {})}, ready or rf"^READY {role}\b")
        self.procs.append(proc)
        proc.wait_ready(timeout)
        return proc

    def services(self, *extra_rig: str, estimator: bool = True) -> dict[str, Proc]:
        out = {"rig": self.start("rig", *extra_rig), "controller": self.start("controller")}
        if estimator:
            out["estimator"] = self.start("estimator")
        return out

    def dump(self) -> str:
        return dump_logs(self.procs)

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
