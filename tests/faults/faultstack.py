"""The operator stack as separate processes (rig, controller, estimator, recorder, API), so that
each one can be killed on its own; built on the API tests' helpers (tests/api/apistack.py)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "api"))

from apistack import Proc, Stack
from vcmrig.runtime.session import ROLE_PORT_OFFSET

CORE = ("rig", "controller", "estimator")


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
        os.killpg(self.procs[role].proc.pid, signal.SIGSTOP)

    def resume(self, role: str) -> None:
        os.killpg(self.procs[role].proc.pid, signal.SIGCONT)

    def cut_link(self, a: str, b: str) -> int:
        """Drop every TCP connection between processes ``a`` and ``b`` (``ss -K``: the kernel
        aborts both ends, as a pulled cable would once noticed); the number of sockets
        destroyed. Zenoh re-establishes the link by itself (peers listed in connect/endpoints)."""
        ss = shutil.which("ss")
        if ss is None:
            raise OSError("ss (iproute2) is not installed")
        pids = {role: self.procs[role].proc.pid for role in (a, b)}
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
        return "\n".join(f"----- {n}\n{p.output()[-4000:]}" for n, p in self.procs.items())
