"""``vcmrig up``: start and supervise the local stack (rig, controller, estimator[, API]).

``vcmrig up --rigs N`` (a fleet): one router (``vcmrig router``) on ``zenoh.router``, N
rig/controller/estimator sets with the rig ids of :func:`fleet_ids`, one recorder and one API for
all of them, every process in client mode through the router. ``--secure`` (or ``[zenoh.auth]
enabled``): each process authenticates as its own identity and the router enforces the access
control of :mod:`vcmrig.runtime.access` (credentials from ``zenoh.auth.credentials_dir``, created
there when missing).

Peer mode on loopback, multicast scouting off, explicit endpoints (``zenoh.port`` + offset per
role). Children are ``python -m vcmrig <role>`` with the same ``--config`` and the overrides passed
as ``VCMRIG_<SECTION>__<KEY>`` environment variables; each must print ``READY <role>`` on stdout.

- A child that dies is reported (the rig's watchdog puts the axis in its safe state); with
  ``--restart`` it is started again (it rejoins; faults stay latched until ``vcmrig reset``).
- SIGINT/SIGTERM stop every child (SIGTERM, then SIGKILL after a grace period); children also get
  SIGTERM from the kernel if the supervisor itself dies (PR_SET_PDEATHSIG), so nothing is orphaned.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Final

from vcmrig.runtime.keys import check_id
from vcmrig.runtime.session import ROLE_PORT_OFFSET, role_endpoint
from vcmrig.runtime.timing import set_parent_death_signal, setup_process
from vcmrig.settings import Settings

GRACE_S = 5.0


def _child_init() -> None:
    set_parent_death_signal(signal.SIGTERM)


@dataclass
class Child:
    role: str
    argv: list[str]
    env: dict[str, str]
    proc: subprocess.Popen[str] | None = None
    ready: threading.Event = field(default_factory=threading.Event)
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=200))
    restarts: int = 0
    next_start: float = 0.0
    reported: bool = False
    label: str = ""  # shown in the output and the table (fleet: "<rig>/<role>"); "" = the role

    @property
    def name(self) -> str:
        return self.label or self.role

    def start(self) -> None:
        self.ready.clear()
        self.reported = False
        self.proc = subprocess.Popen(
            self.argv,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            preexec_fn=_child_init,  # noqa: PLW1509 (spawned from the main thread only)
        )
        threading.Thread(target=self._relay, args=(self.proc,), daemon=True).start()

    def _relay(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.tail.append(line)
            if line.startswith(f"READY {self.role}"):
                self.ready.set()
            sys.stdout.write(f"[{self.name:<10}] {line}")
            sys.stdout.flush()

    @property
    def pid(self) -> int:
        return -1 if self.proc is None else self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


def api_available() -> bool:
    try:
        return importlib.util.find_spec("vcmrig.api.cli") is not None
    except ModuleNotFoundError:
        return False


def child_env(env_overrides: dict[str, str], unset: Sequence[str] = ()) -> dict[str, str]:
    env = dict(os.environ)
    for name in unset:
        env.pop(name, None)
    env.update(env_overrides)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _cpus(pid: int) -> str:
    try:
        return ",".join(map(str, sorted(os.sched_getaffinity(pid))))
    except (AttributeError, OSError):
        return "?"


def fleet_ids(base: str, n: int) -> list[str]:
    """N rig ids from ``base`` without its trailing digits: ``rig1`` -> rig1..rigN,
    ``axis`` -> axis1..axisN (so the default rig ``rig.id`` is the fleet's first rig)."""
    if n < 1:
        raise ValueError(f"--rigs must be at least 1 (got {n})")
    prefix = base.rstrip("0123456789") or "rig"
    ids = [f"{prefix}{i}" for i in range(1, n + 1)]
    for rid in ids:
        check_id(rid)
    return ids


@dataclass(frozen=True)
class ChildSpec:
    """One child of a fleet: its role, label and extra environment (rig id, zenoh mode)."""

    role: str
    label: str = ""
    env: dict[str, str] = field(default_factory=dict)


def fleet_plan(
    settings: Settings, n: int, *, estimator: bool = True, extras: Sequence[str] = ()
) -> list[ChildSpec]:
    """The children of ``vcmrig up --rigs n``: router, then rig/controller[/estimator] per rig
    id (rig first: it owns the clock), then ``extras`` (recorder, api, ...) once for all rigs.
    Every process but the router runs in client mode through ``zenoh.router``."""
    client = {"VCMRIG_ZENOH__MODE": "client", "VCMRIG_ZENOH__ROUTER": settings.zenoh.router}
    specs = [ChildSpec("router")]
    roles = ["rig", "controller"] + (["estimator"] if estimator else [])
    ids = fleet_ids(settings.rig.id, n)
    for rid in ids:
        for role in roles:
            specs.append(ChildSpec(role, f"{rid}/{role}", {**client, "VCMRIG_RIG__ID": rid}))
    # the recorder and the API serve every rig; their default rig (today's paths) is the first
    specs.extend(ChildSpec(role, "", {**client, "VCMRIG_RIG__ID": ids[0]}) for role in extras)
    return specs


def describe(settings: Settings, children: Sequence[Child]) -> str:
    z = settings.zenoh
    fleet = any(ch.role == "router" for ch in children)
    secured = " (secured: user/password + access control)" if z.auth.enabled else ""
    what = (
        f"{sum(ch.role == 'rig' for ch in children)} rigs through router {z.router}{secured}"
        if fleet
        else f"rig {settings.rig.id!r}"
    )
    head = (
        f"vcmrig up: {what}, {settings.rig.mode} at {settings.rig.rate_hz:g} Hz, "
        f"zenoh {'client' if fleet else z.mode} on {z.host} (multicast scouting off)"
    )
    width = max([11, *(len(ch.name) + 1 for ch in children)])
    rows = [head, f"  {'role':<{width}}{'pid':>8}  {'listen':<24}{'cpus':<8}"]
    for ch in children:
        if ch.role == "router":
            listen = z.router
        elif fleet or z.mode != "peer":
            listen = f"-> {z.router}"
        elif ch.role in ROLE_PORT_OFFSET:
            listen = role_endpoint(settings, ch.role)
        else:  # recorder, rerun-logger: ephemeral loopback port, connect to every service
            listen = "tcp/127.0.0.1:(any)"
        rows.append(f"  {ch.name:<{width}}{ch.pid:>8}  {listen:<24}{_cpus(ch.pid):<8}")
    rows.append("  stop with Ctrl-C; `vcmrig move --target 0.005` starts a move")
    return "\n".join(rows)


def main(
    settings: Settings,
    *,
    config: str | None,
    env_overrides: dict[str, str],
    roles: Sequence[str] = ("rig", "controller", "estimator"),
    restart: bool = False,
    ready_timeout: float = 90.0,
    specs: Sequence[ChildSpec] | None = None,
    unset_env: Sequence[str] = (),
) -> int:
    """Start ``roles`` (or the fleet ``specs``) in order, wait for each to be ready, supervise
    until stopped."""
    setup_process("supervisor", settings.runtime, realtime=False)
    stop = threading.Event()

    def _stop(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    env = child_env(env_overrides, unset_env)
    base = [sys.executable, "-m", "vcmrig"]
    children = []
    for spec in specs if specs is not None else [ChildSpec(r) for r in roles]:
        argv = [*base, spec.role] + (["--config", config] if config else [])
        if spec.role == "router":
            argv += ["--listen", settings.zenoh.router]
        children.append(Child(spec.role, argv, {**env, **spec.env}, label=spec.label))
    code = 0
    try:
        for ch in children:  # the rig first: it owns the clock
            ch.start()
            if not _wait_ready(ch, stop, ready_timeout):
                if stop.is_set():
                    return 130
                print(f"[up] {ch.name} did not become ready within {ready_timeout:g} s", flush=True)
                return 1
        print(describe(settings, children), flush=True)
        code = _supervise(children, stop, restart)
    finally:
        _shutdown(children)
    return code


def _wait_ready(ch: Child, stop: threading.Event, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not stop.is_set():
        if ch.ready.wait(0.05):
            return True
        if not ch.alive():
            print(f"[up] {ch.name} exited during start-up (code {ch.proc and ch.proc.poll()})")
            return False
    return False


def _supervise(children: list[Child], stop: threading.Event, restart: bool) -> int:
    while not stop.wait(0.2):
        for ch in children:
            if ch.alive() or ch.proc is None:
                continue
            if not ch.reported:
                rc = ch.proc.poll()
                note = {
                    "controller": "the rig's watchdog has put the axis in its safe state",
                    "rig": "nothing drives the axis; the controller idles",
                    "estimator": "the controller continues on the last valid parameters (degraded)",
                    "router": "the rigs keep their safe state; clients re-connect when it is back",
                }.get(ch.role, "")
                print(f"[up] {ch.name} (pid {ch.pid}) exited with code {rc}; {note}", flush=True)
                ch.reported = True
                ch.next_start = time.monotonic() + min(10.0, 1.0 + ch.restarts)
            if restart and time.monotonic() >= ch.next_start:
                ch.restarts += 1
                print(f"[up] restarting {ch.name} (restart {ch.restarts})", flush=True)
                ch.start()
        if not restart and all(not ch.alive() for ch in children):
            print("[up] every process has exited", flush=True)
            return 1
    return 0


#: Shutdown phases, in order: whatever drives or reads the axis first, then the recorders (they
#: record the others' last events and flush), then the router they all talk through.
SHUTDOWN_LAST: Final = ("recorder", "router")


def shutdown_phases(children: list[Child]) -> list[list[Child]]:
    """``children`` grouped into the order they are stopped (each phase in reverse start order)."""
    rest = [ch for ch in reversed(children) if ch.role not in SHUTDOWN_LAST]
    late = [[ch for ch in reversed(children) if ch.role == role] for role in SHUTDOWN_LAST]
    return [phase for phase in (rest, *late) if phase]


def _shutdown(children: list[Child]) -> None:
    """SIGTERM phase by phase (:func:`shutdown_phases`); a process still running ``GRACE_S``
    after its phase began is killed. Prints how long each took."""
    t0 = time.monotonic()
    took: list[str] = []
    for phase in shutdown_phases(children):
        live = [ch for ch in phase if ch.alive() and ch.proc is not None]
        start = time.monotonic()
        for ch in live:
            assert ch.proc is not None
            ch.proc.send_signal(signal.SIGTERM)
        deadline = start + GRACE_S
        for ch in live:
            assert ch.proc is not None
            try:
                ch.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f"[up] {ch.name} did not stop in {GRACE_S:g} s: killing it", flush=True)
                ch.proc.kill()
                ch.proc.wait()
            took.append(f"{ch.name} {time.monotonic() - start:.2f} s")
    print(f"[up] stopped in {time.monotonic() - t0:.2f} s ({', '.join(took)})", flush=True)
