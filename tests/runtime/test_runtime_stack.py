"""Real processes, real Zenoh on 127.0.0.1: the distributed runtime end to end."""

from __future__ import annotations

import itertools
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import zenoh
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys

from tests.runtime.rtstack import Collector, Stack
from tests.support.procs import ROOT, free_port_block, wait_until

pytestmark = pytest.mark.integration


def rig_running(client: Any) -> bool:
    r = client.status("rig")
    return bool(r.ok and r.data.get("state") == "running")


def arm(client: Any, timeout: float = 30.0) -> None:
    """Wait until the rig runs, resetting a fault it latched before the test began (with the
    shipped 20 ms watchdog a host stall at start-up trips it, as it should: the test's own
    fault comes later)."""

    def running() -> bool:
        r = client.status("rig")
        if r.ok and r.data.get("state") == "fault":
            client.reset()
        return bool(r.ok and r.data.get("state") == "running")

    wait_until(running, timeout, "rig armed (a start-up fault reset)")


def wait_running(client: Any, timeout: float = 20.0, what: str = "rig armed") -> None:
    """Wait until the rig reports 'running' (armed by the controller); say why if it does not."""
    last: list[Any] = []

    def check() -> bool:
        r = client.status("rig")
        last[:] = [r]
        return bool(r.ok and r.data.get("state") == "running")

    try:
        wait_until(check, timeout, what)
    except AssertionError as exc:
        raise AssertionError(f"{exc}; last rig status reply: {last[0] if last else None}") from exc


def contiguous(ks: list[int]) -> bool:
    return bool(ks) and all(b == a + 1 for a, b in itertools.pairwise(ks))


def independent_session(port: int) -> zenoh.Session:
    """A session configured from docs/PROTOCOL.md alone (no vcmrig code)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(conf)


# ----------------------------------------------------------------------------- real time
def test_realtime_moves_metrics_counters_and_independent_logger(
    stack: Stack, client_of: Any
) -> None:
    stack.services()
    keys = Keys(stack.rig_id)
    c = client_of()
    wait_running(c, what="rig armed by the controller")
    status = Collector(c.session, keys.controller_status, m.ControllerStatus)
    rig_status = Collector(c.session, keys.rig_status, m.RigStatus)
    params = Collector(c.session, keys.params_all, m.EstimatorParams)
    rig_trace = Collector(c.session, keys.rig_trace, m.RigTrace)
    ctl_trace = Collector(c.session, keys.controller_trace, m.ControllerTrace)

    # an independent logger that follows the protocol document only
    raw: list[dict[str, Any]] = []
    encs: set[str] = set()
    with independent_session(stack.port) as ind:

        def on_state(s: zenoh.Sample) -> None:
            encs.add(str(s.encoding))
            raw.append(msgspec.msgpack.decode(s.payload.to_bytes()))

        sub = ind.declare_subscriber(f"vcmrig/{stack.rig_id}/rig/state", on_state)
        wait_until(lambda: len(raw) > 10, 5, "first states at the independent logger")
        n0, t0 = len(raw), time.monotonic()

        c.watch_events()
        first = c.move(0.005, profile="quintic", duration=0.05)
        assert first.ok, first.reason
        second = c.move(-0.002, profile="trapezoid", v_max=0.2, a_max=20.0)
        assert second.ok and second.reason == "queued", second
        done: dict[str, dict[str, Any]] = {}
        for reply, travel in ((first, 0.005), (second, 0.007)):
            ev = c.wait_move(reply.data["move_id"], 10)
            assert isinstance(ev, m.MoveDone), ev
            assert ev.settled, ev
            assert ev.rms_error_moving > 0
            assert ev.loop_samples > 0
            if ev.late_samples == 0:
                # every command on time: it tracks (well under 1 mm on an idle box). With held
                # commands (a host stall, counted in the event) a 50 ms move saturating the
                # actuator can run off by millimetres: then the event must say so (below)
                assert ev.max_abs_error < travel, ev
            done[reply.data["move_id"]] = m.event_fields(ev)
        wait_until(lambda: time.monotonic() - t0 > 1.5, 5, "1.5 s of states")
        sub.undeclare()
        got = raw[n0:]
    elapsed = time.monotonic() - t0

    ks = [d["k"] for d in got]
    gaps = [(a, b) for a, b in itertools.pairwise(ks) if b != a + 1]
    assert not gaps, f"the independent logger missed samples: {gaps[:10]} of {len(ks)}"
    assert 0.8 * elapsed * 1000 < len(ks) < 1.2 * elapsed * 1000 + 50
    assert encs == {"application/msgpack;vcmrig=rig-state/v1"}
    assert set(got[0]) >= {"v", "k", "t", "y", "u", "flags"}

    moving = [s for s in status.items if s.move_id == first.data["move_id"]]
    assert moving and all(np.isfinite(s.error) for s in moving)
    assert max(abs(s.error) for s in moving) > 0
    # the lossless streams: every sample, in order, in blocks of runtime.trace_block
    for coll in (rig_trace, ctl_trace):
        rows = [r.k for tr in list(coll.items) for r in tr.rows]
        assert len(rows) > 1000, f"{coll}: {len(rows)} rows"
        assert rows == list(range(rows[0], rows[0] + len(rows))), "trace rows not consecutive"
    traced = [r for tr in list(ctl_trace.items) for r in tr.rows]
    moving_rows = [r for r in traced if r.move_id == first.data["move_id"]]
    assert len(moving_rows) >= 50  # a 50 ms move: every sample of it
    for mid, metrics in done.items():
        rows = [r for r in traced if r.move_id == mid]
        # the move's loop figures are those of its trace rows (and the rig counted the holds)
        assert metrics["loop_samples"] == len(rows), (mid, metrics)
        assert metrics["late_samples"] == sum(r.command_age > 0 for r in rows), (mid, metrics)
        assert metrics["max_command_age"] == max(r.command_age for r in rows), (mid, metrics)
    assert rig_status.items, "rig/status not published"
    last = rig_status.last()
    assert last.ticks > 1000 and last.rtt_n > 1000 and last.held >= last.missing >= 0
    assert last.held >= sum(d["late_samples"] for d in done.values())
    assert last.state == "running" and last.controller_alive
    assert {p.name for p in params.items} == {"default", "rls", "rive_paper"}
    for coll in (status, rig_status, params, rig_trace, ctl_trace):
        coll.close()


# ----------------------------------------------------------------------------- lock-step
SCENARIO = """
[scenario]
description = "short lock-step check"
duration = 0.6
start_delay = 0.02

[[moves]]
target = 0.008
profile = "cubic"
duration = 0.05
dwell = 0.15

[[moves]]
target = -0.004
profile = "scurve"
duration = 0.08
dwell = 0.1
"""


def test_lockstep_reproduces_simulate_bit_for_bit(stack: Stack, tmp_path: Path) -> None:
    from vcmrig.scenario import load_scenario
    from vcmrig.settings import load_settings
    from vcmrig.simulate import run_scenario

    scen_path = tmp_path / "short.toml"
    scen_path.write_text(SCENARIO)
    settings = load_settings(environ={})
    assert settings.compensation.adaptive  # adaptation on: params are applied at fixed samples
    ref = run_scenario(settings, load_scenario(scen_path)).result

    stack.start("controller", "--scenario", str(scen_path))
    stack.start("estimator")
    record = tmp_path / "rig.csv"
    rig = stack.start("rig", "--lockstep", "--scenario", str(scen_path), "--record", str(record))
    wait_until(lambda: not rig.alive(), 60, "the lock-step run to finish")
    assert rig.popen.returncode == 0
    got = np.genfromtxt(record, delimiter=",", names=True)
    assert len(got) == ref.n == 600
    np.testing.assert_array_equal(got["k"], ref.k)
    np.testing.assert_array_equal(got["y"], ref.y)
    np.testing.assert_array_equal(got["u"], ref.u)
    assert np.all(got["flags"].astype(int) & m.FLAG_LOCKSTEP)
    assert np.max(np.abs(ref.u)) > 0.1  # the moves really ran


# ----------------------------------------------------------------------------- safety
def test_controller_killed_mid_move_rig_goes_safe_then_rejoins(
    stack: Stack, client_of: Any
) -> None:
    stack.env["VCMRIG_RUNTIME__WATCHDOG_MS"] = "20"  # the default window
    procs = stack.services(estimator=False)
    keys = Keys(stack.rig_id)
    c = client_of()
    arm(c)
    states = Collector(c.session, keys.state, m.RigState)
    c.watch_events()
    reply = c.move(0.01, duration=1.0)
    assert reply.ok, reply.reason
    wait_until(lambda: c.status().data.get("state") == "moving", 5, "move running")
    t_kill = time.time()
    procs["controller"].signal(signal.SIGKILL)
    ev = c.wait_event(lambda e: e.source == "rig" and e.severity == "fault", 3.0)
    assert ev is not None, "no fault event from the rig"
    wait_until(lambda: states.last() and states.last().flags & m.FLAG_WATCHDOG, 3, "safe flag")
    st = list(states.items)
    i_safe = next(i for i, s in enumerate(st) if s.flags & m.FLAG_WATCHDOG)
    assert max(s.ck for s in st[:i_safe]) > 0, "no command applied before the fault"
    # safe within the watchdog window (20 ms) of the kill; the bound allows for a loaded machine
    # (liveliness loss normally latches the fault within a few ms)
    assert st[i_safe].tw - t_kill < 0.020 + 0.080, st[i_safe].tw - t_kill
    assert all(s.u == 0.0 for s in st[i_safe:])
    assert c.status("rig").data["state"] == "fault"

    # a restarted controller rejoins; the fault stays latched until reset
    stack.start("controller", name="controller-2")
    # until the restarted controller has heard the rig it answers "unavailable": wait for that
    refused = wait_until(
        lambda: (r := c.move(0.002)).code != "unavailable" and r, 10, "the controller hears the rig"
    )
    assert not refused.ok and refused.code == "state" and "reset" in refused.reason, refused
    reset = c.reset()
    assert reset.ok, reset.reason
    wait_running(c, 10, what="rig running again after reset")
    again = c.move(0.002, duration=0.05)
    assert again.ok, again.reason
    done = c.wait_move(again.data["move_id"], 10, again.data["k"])
    assert done is not None and done.kind == "move_done"
    states.close()


def test_estimator_killed_loop_continues_degraded(stack: Stack, client_of: Any) -> None:
    procs = stack.services()
    keys = Keys(stack.rig_id)
    c = client_of()
    wait_running(c, what="rig armed")
    wait_until(lambda: c.status().data.get("estimator_alive"), 10, "estimator seen by controller")
    c.watch_events()
    status = Collector(c.session, keys.controller_status, m.ControllerStatus)
    procs["estimator"].signal(signal.SIGKILL)
    ev = c.wait_event(lambda e: e.kind == "degraded", 5)
    assert ev is not None and "estimator lost" in ev.message
    wait_until(lambda: status.last() and status.last().degraded, 3, "degraded in controller/status")
    k0 = status.last().k
    reply = c.move(0.003, duration=0.05)
    assert reply.ok, reply.reason
    done = c.wait_move(reply.data["move_id"], 10)
    assert done is not None and done.kind == "move_done"
    # controller/status comes every 20 samples: wait for one 50 samples on
    wait_until(lambda: status.last().k > k0 + 50, 5, "controller/status 50 samples later")
    assert status.last().degraded
    assert rig_running(c)
    status.close()


# ----------------------------------------------------------------------------- topology
COMPOSE_ROUTER = "tcp/router:7447"
COMPOSE_API = "127.0.0.1:8000"


def compose_services() -> dict[str, Any]:
    yaml = pytest.importorskip("yaml")
    return dict(yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"])


def test_router_client_mode_with_the_docker_compose_commands(
    stack: Stack, client_of: Any, tmp_path: Path
) -> None:
    """Docker cannot run here: run docker-compose.yml's very commands, environments and health
    checks against `vcmrig router`, with only what the containers provide substituted: the router
    endpoint, the API's published port, the mounted paths (the checkout's config file, a directory
    per named volume, the checkout's built dashboard for the image's copy) and the rig id."""
    import httpx

    compose = compose_services()
    ep = f"tcp/127.0.0.1:{free_port_block(1)}"
    api_port = free_port_block(1)
    volume = tmp_path / "recordings"
    volume.mkdir()
    subst = {
        COMPOSE_ROUTER: ep,
        COMPOSE_API: f"127.0.0.1:{api_port}",
        "/etc/vcmrig/vcmrig.toml": str(ROOT / "config" / "vcmrig.toml"),
        "/var/lib/vcmrig": str(volume),
        "/opt/vcmrig/web/dist": str(ROOT / "web" / "dist"),
    }

    def sub(text: str) -> str:
        for old, new in subst.items():
            text = text.replace(old, new)
        return text

    token = "compose-test-token"
    local = {  # container-only values: bind address, published port, a token instead of ${...}
        "VCMRIG_RIG__ID": stack.rig_id,
        "VCMRIG_API__HOST": "127.0.0.1",
        "VCMRIG_API__PORT": str(api_port),
        "VCMRIG_API_TOKEN": token,
        # compose sets spin for the loop pair (checked in tests/test_compose.py); on this shared
        # development machine auto spins only when no other rig spins on the loop CPU
        "VCMRIG_RUNTIME__WAIT": "auto",
    }

    def env_of(role: str) -> dict[str, str]:
        env = {k: sub(str(v)) for k, v in (compose[role].get("environment") or {}).items()}
        return {**env, **{k: v for k, v in local.items() if k in env or k == "VCMRIG_RIG__ID"}}

    stack.start("router", "--listen", ep, net=False)
    roles = ("rig", "controller", "estimator", "recorder", "api", "rerun-logger")
    for role in roles:
        cmd = compose[role]["command"]
        assert cmd[:2] == ["vcmrig", role], (role, cmd)
        stack.start(role, *[sub(a) for a in cmd[2:]], net=False, env=env_of(role))
    c = client_of(zenoh_mode="client", connect=[ep])
    wait_running(c, what="rig armed through the router")
    for role in roles:  # the compose health checks pass
        check = [sub(a) for a in compose[role]["healthcheck"]["test"]]
        assert check[0] == "CMD", check
        exe = [sys.executable, "-m", "vcmrig"] if check[1] == "vcmrig" else [sys.executable]
        env = {**stack.env, **env_of(role)}
        ok = wait_until(
            lambda check=check, exe=exe, env=env: subprocess.run(
                [*exe, *check[2:]], cwd=ROOT, env=env, capture_output=True, timeout=60,
                check=False,
            ).returncode == 0,
            20, f"the {role} health check {check}",
        )  # fmt: skip
        assert ok
    absent = subprocess.run(  # the liveliness check fails for a process that is not there
        [sys.executable, "-m", "vcmrig", "alive", "--role", "recorder", "--rig-id", "nosuchrig",
         "--mode", "client", "--connect", ep, "--timeout", "1"],
        cwd=ROOT, env=stack.env, capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert absent.returncode == 1 and '"missing": ["recorder"]' in absent.stdout, absent
    cli = compose["cli"]  # the operator container's command reaches the stack too
    res = subprocess.run(
        [sys.executable, "-m", *cli["command"]], cwd=ROOT, env={**stack.env, **env_of("cli")},
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert res.returncode == 0 and '"state"' in res.stdout, (res.stdout, res.stderr)

    states = Collector(c.session, Keys(stack.rig_id).state, m.RigState)
    params = Collector(c.session, Keys(stack.rig_id).params_all, m.EstimatorParams)
    c.watch_events()
    reply = c.move(0.004, profile="quintic", duration=0.05)
    assert reply.ok, reply.reason
    done = c.wait_move(reply.data["move_id"], 10, reply.data["k"])
    assert done is not None and done.kind == "move_done"
    wait_until(lambda: len(params.items) > 5, 5, "estimator params through the router")
    wait_until(lambda: len(states.items) > 300, 10, "states through the router")
    assert contiguous([s.k for s in states.items])
    states.close()
    params.close()

    # the API serves the dashboard and finds the move the recorder stored on the shared volume
    api = f"http://127.0.0.1:{api_port}"
    auth = {"Authorization": f"Bearer {token}"}
    page = httpx.get(f"{api}/", timeout=10)
    assert page.status_code == 200 and "<html" in page.text.lower()

    def recorded() -> bool:
        r = httpx.get(f"{api}/api/moves", headers=auth, timeout=10)
        items = r.json()["items"] if r.status_code == 200 else []
        return any(str(i["id"]) == str(reply.data["move_id"]) and i["state"] == "done"
                   for i in items)  # fmt: skip

    wait_until(recorded, 20, "the move recorded and listed by the API")
    assert list(volume.glob("*.sqlite")), "the recorder's database is not on the volume"


def test_malformed_payloads_on_every_key_are_dropped(stack: Stack, client_of: Any) -> None:
    procs = stack.services()
    keys = Keys(stack.rig_id)
    c = client_of()
    wait_running(c, what="rig armed")
    bad = [
        b"",
        b"\xc1",  # never-used msgpack byte
        b"not msgpack at all",
        msgspec.msgpack.encode({"v": 2, "k": 1, "u": 0.0}),  # wrong version
        msgspec.msgpack.encode({"v": 1, "k": "x", "u": "y"}),  # wrong types
        msgspec.msgpack.encode({"v": 1, "k": 10**9, "u": float("nan"), "epoch": 0}),  # nan
        msgspec.msgpack.encode([1, 2, 3]),
    ]
    subscribed = [
        keys.state,
        keys.command,
        keys.controller_status,
        keys.rig_trace,
        keys.controller_trace,
        keys.params("default"),
        keys.events,
    ]
    for key in subscribed:
        for payload in bad:
            c.session.put(key, payload, encoding=zenoh.Encoding("application/msgpack"))
    # requests with a malformed body are refused with a reason, not crashed on
    for role, op in (("controller", "move"), ("controller", "gains"), ("rig", "scenario")):
        replies = list(c.session.get(keys.request(role, op), payload=b"\xc1", timeout=2.0))
        reply = m.CODEC.decode(replies[0].ok.payload.to_bytes(), m.Reply)
        assert not reply.ok and "malformed request" in reply.reason
    # degenerate numbers (m = 5e-324 kg killed the rig loop), only unknown fields, or nothing to
    # change: refused with the reason, and nothing changes (no "scenario changed" event)
    forged = [
        ("rig", "scenario", {"v": 1, "m": 5e-324}, "moving mass"),
        ("rig", "scenario", {"v": 1, "m": 1e-12}, "moving mass"),
        ("rig", "scenario", {"v": 1, "mass": 0.8}, "unknown field"),
        ("rig", "scenario", {"v": 1}, "changes nothing"),
        ("controller", "gains", {"v": 1, "kpp": 1.0}, "unknown field"),
        ("controller", "gains", {"v": 1, "kp": 1e300}, "proportional gain"),
        ("controller", "profile", {"v": 1, "duration": 5e-324}, "move time"),
        ("controller", "compensation", {"v": 1}, "changes nothing"),
        ("estimator", "config", {"v": 1, "fields": {"lam": 1e-300}}, "forgetting factor"),
    ]
    c.watch_events()
    for role, op, body, why in forged:
        payload = msgspec.msgpack.encode(body)
        replies = list(c.session.get(keys.request(role, op), payload=payload, timeout=2.0))
        reply = m.CODEC.decode(replies[0].ok.payload.to_bytes(), m.Reply)
        assert not reply.ok and why in reply.reason, (role, op, reply)
    assert not c.move(float("nan")).ok
    assert not c.move(0.5).ok  # outside the soft limits: refused with a reason
    assert "soft limit" in c.move(0.5).reason

    def counted() -> bool:
        return (
            c.status("rig").data["malformed"] >= len(bad)
            and c.status("controller").data["malformed"] >= 2 * len(bad)
            and c.status("estimator").data["malformed"] >= 2 * len(bad)
        )

    wait_until(counted, 5, "malformed payloads counted by every process")
    assert all(p.alive() for p in procs.values())
    assert rig_running(c)
    reply = c.move(0.002, duration=0.05)
    assert reply.ok, reply.reason
    assert c.wait_move(reply.data["move_id"], 10) is not None
    assert "malformed payload" in procs["controller"].output()
    changed = c.wait_event(lambda e: e.kind == "config", 0.0)  # buffered since watch_events()
    assert changed is None, f"a refused request changed something: {changed}"


# ----------------------------------------------------------------------------- operator CLI
def vcmrig(stack: Stack, *args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "vcmrig", *args, *stack.args()],
        cwd=ROOT,
        env=stack.env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_operator_cli_move_estop_reset_and_tap(stack: Stack, tmp_path: Path) -> None:
    stack.services(estimator=False)
    out = tmp_path / "tap.jsonl"
    tap = stack.start("tap", "--out", str(out), ready=r"READY tap")
    res = vcmrig(stack, "move", "--target", "0.004", "--profile", "scurve", "--duration", "0.06",
                 "--units", "mm")  # fmt: skip
    assert "done: " in res.stdout and "max_abs_error=" in res.stdout, res.stderr
    assert "(target 4 mm)" in res.stdout and re.search(r"max_abs_error=\S+ um", res.stdout)
    assert res.returncode == (0 if "done: settled" in res.stdout else 1)
    res = vcmrig(stack, "move", "--target", "0.1")
    assert res.returncode == 1 and "soft limit" in res.stderr
    # the open-loop breakaway ramp: ends once the axis moved, just above the breakaway command
    # (emulator default: 0.36 N / (Ka Kf = 10 N/V) = 0.036 V)
    res = vcmrig(stack, "ramp", "--direction", "-", "--json")
    assert res.returncode == 0, res.stdout + res.stderr
    ramp = json.loads(res.stdout)["data"]
    assert ramp["moved"] and ramp["reason"] == "moved"
    assert -0.06 < ramp["u_end"] < -0.036 and ramp["y_end"] < ramp["y0"]
    res = vcmrig(stack, "ramp", "--rate", "0")
    assert res.returncode == 1 and "rate" in res.stderr
    assert vcmrig(stack, "estop").returncode == 0
    res = vcmrig(stack, "move", "--target", "0.001")
    assert res.returncode == 1 and "vcmrig reset" in res.stderr
    res = vcmrig(stack, "reset")
    assert res.returncode == 0, res.stderr
    res = vcmrig(stack, "move", "--target", "0.001", "--no-wait", "--json")
    assert res.returncode == 0 and json.loads(res.stdout)["ok"]
    tap.stop()
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    kinds = {ln["data"]["kind"] for ln in lines if ln["key"].endswith("/events")}
    assert {
        "move_started",
        "move_done",
        "openloop_started",
        "openloop_done",
        "estop",
        "reset",
    } <= kinds
    states = [ln["data"] for ln in lines if ln["key"].endswith("/rig/state")]
    assert len(states) > 500 and contiguous([s["k"] for s in states])


def test_operator_cli_without_stack_fails_clearly(stack: Stack) -> None:
    res = vcmrig(stack, "move", "--target", "0.001", "--timeout", "0.5")
    assert res.returncode == 1
    assert "no controller is running" in res.stderr


# ----------------------------------------------------------------------------- supervisor
def test_two_up_stacks_side_by_side_and_clean_shutdown(stack: Stack, client_of: Any) -> None:
    other = Stack(stack.tmp)
    # Known open defect (session 3 note): with the first stack's rig spinning on the loop CPU,
    # the second stack's rig started from this harness hangs before its session opens (not
    # reproduced from a shell); this test is about two stacks side by side and clean shutdown,
    # so both rigs sleep between ticks here.
    for st in (stack, other):
        st.env["VCMRIG_RUNTIME__WAIT"] = "sleep"
    try:
        ups = []
        for st in (stack, other):
            p = st.start("up", "--no-api", ready=r"stop with Ctrl-C", timeout=120)
            ups.append(p)
        clients = [client_of(st.settings()) for st in (stack, other)]
        for cl in clients:
            wait_running(cl, what="rig armed")
        a_events = Collector(clients[0].session, "vcmrig/**", m.Event)
        for i, cl in enumerate(clients):
            cl.watch_events()
            reply = cl.move(0.002 * (i + 1), duration=0.05)
            assert reply.ok, reply.reason
            done = cl.wait_move(reply.data["move_id"], 10)
            assert done is not None and done.kind == "move_done"
        assert {ev.target for ev in a_events.items if ev.kind == "move_done"} == {0.002}
        a_events.close()
        children = [int(x) for x in _child_pids(ups[0].pid)]
        assert len(children) == 3
        text = ups[0].output()
        assert f"tcp/127.0.0.1:{stack.port}" in text and "controller" in text
        # a dying child is reported and the stack keeps running
        import os

        os.kill(children[2], signal.SIGKILL)
        ups[0].wait_line(r"estimator .* exited", 10)
        ups[0].signal(signal.SIGTERM)
        wait_until(lambda: not ups[0].alive(), 15, "up to stop")
        assert ups[0].popen.returncode == 0
        wait_until(lambda: not any(_alive(pid) for pid in children), 5, "children gone")
        out = ups[0].output()
        assert "[up] stopped in" in out and "did not stop" not in out, out[-2000:]
    except BaseException:
        print("\n===== the other stack =====\n" + other.dump())
        raise
    finally:
        other.close()


def _child_pids(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


# ----------------------------------------------------------------------------- loop invariants
def test_host_stall_pauses_emulated_time_and_a_parked_axis_does_not_trip(
    stack: Stack, client_of: Any
) -> None:
    """Rig and controller both frozen for 0.3 s (a host stall): the rig re-bases its clock
    (``stall`` event, ``stalls`` counter) instead of bursting 300 ticks the controller could not
    answer, so neither the shipped 20 ms watchdog nor the 1 mm following-error limit trips."""
    stack.env["VCMRIG_RUNTIME__WATCHDOG_MS"] = "20"
    stack.env["VCMRIG_CONTROLLER__FOLLOWING_ERROR_LIMIT"] = "0.001"
    procs = stack.services(estimator=False)
    c = client_of()
    arm(c)
    c.watch_events()
    stalls0 = c.status("rig").data["stalls"]
    for role in ("rig", "controller"):
        procs[role].signal(signal.SIGSTOP)
    time.sleep(0.3)  # the stall being emulated, not a synchronisation
    for role in ("controller", "rig"):
        procs[role].signal(signal.SIGCONT)
    ev = c.wait_event(lambda e: e.kind == "stall" and e.source == "rig", 5)
    assert isinstance(ev, m.Stall) and ev.lag_ms >= 250, ev
    st = c.status("rig").data
    assert st["stalls"] > stalls0
    assert st["state"] == "running" and not st["fault"], st
    assert c.status().data.get("state") not in ("fault", "estop")
    reply = c.move(0.002, duration=0.1)  # and it still moves
    assert reply.ok, reply.reason
    done = c.wait_move(reply.data["move_id"], 10, reply.data["k"])
    assert done is not None and done.kind == "move_done", done


def test_watchdog_counts_the_age_of_the_applied_command(stack: Stack, client_of: Any) -> None:
    """The controller alone frozen (SIGSTOP: its liveliness token stays): the rig goes safe when
    the command it would apply is more than the watchdog (20 samples at 1 kHz) old -- counted
    in rig/state samples, whatever the host's timing -- and outputs zero from that tick on."""
    stack.env["VCMRIG_RUNTIME__WATCHDOG_MS"] = "20"
    procs = stack.services(estimator=False)
    keys = Keys(stack.rig_id)
    c = client_of()
    arm(c)
    states = Collector(c.session, keys.state, m.RigState)
    wait_until(lambda: len(states.items) > 50, 5, "states")
    procs["controller"].signal(signal.SIGSTOP)
    try:
        wait_until(lambda: states.last().flags & m.FLAG_WATCHDOG, 5, "watchdog flag")
    finally:
        procs["controller"].signal(signal.SIGCONT)
    st = list(states.items)
    i = next(i for i, s in enumerate(st) if s.flags & m.FLAG_WATCHDOG)
    age = st[i].k - 1 - st[i].ck
    assert 20 < age <= 21, (age, st[i])  # the first tick whose command is too old, not later
    assert all(s.u == 0.0 for s in st[i:]) and all(s.flags & m.FLAG_WATCHDOG for s in st[i:])
    assert all(s.k - 1 - s.ck <= 20 for s in st[:i] if s.ck >= 0), "applied a too-old command"
    states.close()
    assert c.status("rig").data["state"] == "fault"


def test_estop_over_zenoh_forces_zero_output_at_the_next_tick(stack: Stack, client_of: Any) -> None:
    """``rig/request/estop`` mid-move: the rig latches in the request handler, so the very next
    ``rig/state`` (k + 1 of the reply's k) already carries u = 0 and the e-stop flag, and every
    later one until the reset; the reply comes back with the sample it took effect after."""
    procs = stack.services(estimator=False)
    keys = Keys(stack.rig_id)
    c = client_of()
    wait_running(c, what="rig armed")
    states = Collector(c.session, keys.state, m.RigState)
    reply = c.move(0.01, duration=0.5)
    assert reply.ok, reply.reason
    wait_until(lambda: states.last() is not None and abs(states.last().u) > 0.05, 5, "u != 0")
    t0 = time.monotonic()
    er = c.request("rig", "estop")
    t_reply = time.monotonic() - t0
    assert er.ok, er.reason
    k_latch = int(er.data["k"])
    wait_until(lambda: states.last().k > k_latch + 5, 5, "states after the e-stop")
    by_k = {s.k: s for s in states.items}
    after = [s for k, s in sorted(by_k.items()) if k > k_latch]
    assert after[0].k == k_latch + 1, "the sample after the e-stop is missing"
    assert all(s.u == 0.0 and s.flags & m.FLAG_ESTOP for s in after), after[:3]
    assert abs(by_k[k_latch].u) > 0.0 or by_k[k_latch].flags & m.FLAG_SAFE  # output before it
    assert t_reply < 2.0, t_reply  # a request round trip, generous for a loaded host
    states.close()
    assert c.status("rig").data["state"] == "fault"
    assert c.reset().ok
    assert procs["rig"].alive()


def test_abort_with_a_move_id_leaves_the_next_move_alone(stack: Stack, client_of: Any) -> None:
    """An abort naming a move that has ended is refused and the move running after it goes on;
    naming the running move aborts it (and only then)."""
    stack.services(estimator=False)
    c = client_of()
    wait_running(c, what="rig armed")
    c.watch_events()
    first = c.move(0.002, duration=0.05)
    assert first.ok, first.reason
    ev = c.wait_move(first.data["move_id"], 10, first.data["k"])
    assert ev is not None and ev.kind == "move_done", ev
    second = c.move(0.0, duration=2.0)
    assert second.ok, second.reason
    late = c.abort(first.data["move_id"])
    assert not late.ok and "not running or queued" in late.reason, late
    assert c.status().data.get("state") in ("moving", "idle"), "the late abort stopped it"
    now = c.abort(second.data["move_id"])
    assert now.ok and now.data["aborted"], now
    ev = c.wait_move(second.data["move_id"], 10, second.data["k"])
    assert ev is not None and ev.kind == "move_aborted", ev
    assert not c.abort("no-such-move").ok
