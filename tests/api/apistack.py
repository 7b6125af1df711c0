"""Real-stack helpers for the API tests: rig + controller + estimator (``vcmrig up``), recorder and
the API as separate processes on 127.0.0.1 with their own ports and a tmp data directory.

Nothing is mocked; synchronisation is by READY lines and polling with deadlines (ports, waits and
processes are :mod:`tests.support.procs`'s).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import httpx

from tests.support.procs import Proc, free_port, free_port_block, wait_until

TOKEN = "test-token-0123456789"


class Stack:
    """rig + controller + estimator (one ``vcmrig up``), recorder, API."""

    def __init__(
        self,
        tmp: Path,
        *,
        mode: str = os.environ.get("VCMRIG_TEST_MODE", "lockstep"),
        extra_env: dict[str, str] | None = None,
    ):
        self.tmp = tmp
        self.mode = mode
        self.base = free_port_block(4)
        self.api_port = free_port()
        self.data = tmp / "data"
        self.env = dict(os.environ)
        self.env.update(
            {
                "PYTHONUNBUFFERED": "1",
                "VCMRIG_ZENOH__PORT": str(self.base),
                "VCMRIG_RECORDER__DATA_DIR": str(self.data),
                "VCMRIG_API_TOKEN": TOKEN,
                # The API, dashboard and fault suites test what the operator service does, not
                # the loop's timing (tests/runtime and bench/ do that): by default they run the
                # rig in lock-step held to 1 kHz (Gazebo-style lock-step at real-time factor 1):
                # moves take their real duration, but a host that stalls the loop (a shared VM
                # measured at 8 % missed ticks for the reference loop, rtref) delays a sample
                # instead of holding a command, so no following-error trip or biased experiment
                # comes from the host. VCMRIG_TEST_MODE=realtime runs them on the real-time rig.
                "VCMRIG_RIG__MODE": mode,
                "VCMRIG_RUNTIME__LOCKSTEP_MAX_RATE_HZ": "1000",
                "VCMRIG_API__QUERY_TIMEOUT": "15",
                # lock-step with adaptation on waits for each parameter update; the API tests
                # exercise the API, not the adaptation, so they run on the nominal model
                "VCMRIG_COMPENSATION__ADAPTIVE": "false",
            }
        )
        # two estimators instead of three: the estimator is the heaviest process in lock-step
        config = tmp / "vcmrig-test.toml"
        config.write_text(
            '[[estimators]]\nname = "default"\npreset = "default"\n\n'
            '[[estimators]]\nname = "rls"\npreset = "rls"\n'
        )
        self.env["VCMRIG_CONFIG"] = str(config)
        self.env.update(extra_env or {})
        self.py = [sys.executable, "-m", "vcmrig"]
        self.procs: dict[str, Proc] = {}
        self.url = f"http://127.0.0.1:{self.api_port}"
        self.auth = {"Authorization": f"Bearer {TOKEN}"}

    # -- processes ----------------------------------------------------------------------
    def start_core(self) -> None:
        up = ["up", "--no-api", "--port", str(self.base)]
        if self.env["VCMRIG_RIG__MODE"] == "lockstep":
            up.append("--lockstep")
        self.procs["up"] = Proc("up", [*self.py, *up], self.env, "vcmrig up: rig")

    def start_recorder(self) -> Proc:
        p = self.procs["recorder"] = Proc(
            "recorder", [*self.py, "recorder"], self.env, "READY recorder"
        )
        return p

    def start_api(self) -> Proc:
        p = self.procs["api"] = Proc(
            "api", [*self.py, "api", "--port", str(self.api_port)], self.env, "READY api"
        )
        return p

    def start(self) -> None:
        self.start_core()
        self.procs["up"].wait_ready()
        self.start_recorder().wait_ready()
        self.start_api().wait_ready()
        self.wait_operational()

    def start_fleet(self, n: int) -> None:
        """``vcmrig up --rigs n --api`` (router, rig1..rign, recorder, API; no estimators) in
        lock-step held to 1 kHz: deterministic (a stalled loop on a loaded host holds no
        command, so no following-error trips) and as gentle on the CPUs as real time."""
        self.env["VCMRIG_RIG__MODE"] = "lockstep"
        self.env["VCMRIG_RUNTIME__LOCKSTEP_MAX_RATE_HZ"] = "1000"
        self.env["VCMRIG_API__PORT"] = str(self.api_port)
        router = f"tcp/127.0.0.1:{free_port()}"
        argv = [*self.py, "up", "--rigs", str(n), "--lockstep", "--api", "--no-estimator"]
        self.procs["up"] = Proc("up", [*argv, "--router", router], self.env, f"vcmrig up: {n} rigs")
        self.procs["up"].wait_ready()
        ids = [f"rig{i}" for i in range(1, n + 1)]
        wait_until(lambda: self.fleet_operational(ids), 90.0, "operational, idle rigs", 0.2)

    def fleet_operational(self, ids: list[str]) -> bool:
        """Every rig listed with rig, controller and recorder alive, faults reset, idle."""
        with self.client() as c:
            try:
                rigs = {r["rig_id"]: r for r in c.get("/api/rigs").json()["rigs"]}
            except (httpx.HTTPError, ValueError):
                return False
            ok = True
            for rid in ids:
                r = rigs.get(rid)
                if r is None or not all(
                    r["alive"].get(p) for p in ("rig", "controller", "recorder")
                ):
                    return False
                if r["faults"] or r["estop"] or r["controller_state"] in (None, "fault", "estop"):
                    c.post(f"/api/rigs/{rid}/reset", headers=self.auth)
                    ok = False
                elif r["controller_state"] != "idle":
                    ok = False
            return ok

    def stop(self) -> None:
        for name in ("api", "recorder", "up"):
            p = self.procs.get(name)
            if p is not None:
                p.stop()

    # -- http ---------------------------------------------------------------------------
    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=30.0)

    def rig(self) -> dict[str, Any]:
        with self.client() as c:
            return dict(c.get("/api/rig").json())

    def wait_operational(self, timeout: float = 60.0) -> None:
        """Every process alive, faults cleared (start-up watchdog trips are reset), idle."""
        with self.client() as c:

            def ok() -> bool:
                try:
                    r = c.get("/api/rig").json()
                except httpx.TimeoutException:
                    return False
                procs = r["processes"]
                if not all(
                    procs[p]["alive"] for p in ("rig", "controller", "estimator", "recorder")
                ):
                    return False
                if r["faults"] or r["estop"] or r["controller_state"] in (None, "fault", "estop"):
                    c.post("/api/rig/reset", headers=self.auth)
                    return False
                return r["controller_state"] == "idle"

            wait_until(ok, timeout, "an operational, idle stack", interval=0.1)

    def move(self, c: httpx.Client, **body: Any) -> dict[str, Any]:
        r = c.post("/api/moves", json=body, headers=self.auth)
        assert r.status_code == 202, r.text
        return dict(r.json())

    def wait_move(
        self, c: httpx.Client, move_id: str, timeout: float = 20.0, recorded: bool = True
    ) -> dict[str, Any]:
        def done() -> dict[str, Any] | None:
            m = c.get(f"/api/moves/{move_id}").json()
            if m["state"] in ("done", "aborted", "failed") and (
                not recorded or m["recording"]["status"] in ("complete", "incomplete")
            ):
                return dict(m)
            return None

        return dict(wait_until(done, timeout, f"move {move_id} to finish", interval=0.05))
