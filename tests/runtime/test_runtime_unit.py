"""Runtime building blocks without processes: keys, schemas/codec, session plans, stats, tap."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import msgspec
import numpy as np
import pytest
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import CONTROLLER_OPS, ESTIMATOR_OPS, RECORDER_OPS, RIG_OPS, Keys
from vcmrig.runtime.messages import CODEC, MalformedPayloadError
from vcmrig.runtime.node import MalformedCounter
from vcmrig.runtime.session import build_config, plan_session, router_plan
from vcmrig.runtime.stats import LatencyHistogram
from vcmrig.runtime.tap import decode_sample
from vcmrig.runtime.timing import plan_cpus
from vcmrig.settings import load_settings

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = (ROOT / "docs" / "PROTOCOL.md").read_text()

SAMPLES: list[m.Msg] = [
    m.RigState(k=3, t=0.003, y=1e-6, u=0.25, flags=m.FLAG_HOLD, ck=1, epoch=7, tw=1.7e9),
    m.Command(k=3, u=-0.5, epoch=7),
    m.ControllerStatus(
        k=3,
        t=0.003,
        y=0.0,
        r=1e-6,
        v_ref=0.1,
        a_ref=2.0,
        error=1e-6,
        u=0.3,
        u_pid=0.2,
        u_p=0.1,
        u_i=0.05,
        u_d=0.05,
        u_ff=0.1,
        u_ff_inertia=0.05,
        u_ff_viscous=0.04,
        u_ff_coulomb=0.01,
        saturated=False,
        move_id="m1",
        state="moving",
    ),
]
SAMPLES += [
    m.RigTrace(rows=[SAMPLES[0], m.RigState(k=4, t=0.004, y=2e-6, u=0.25, flags=0, ck=3)]),
    m.ControllerTrace(epoch=7, rows=[SAMPLES[2]]),
]
SAMPLES += [
    m.EstimatorParams(
        name="default",
        k=19,
        t=0.019,
        theta=[-1.8, 0.8, 1e-6, 1e-6],
        Ts=1e-3,
        K=0.095,
        Tm=0.0047,
        m=0.5,
        b=5.0,
        coulomb=0.3,
        coulomb_volts=0.03,
        cov_diag=[1.0, 2.0, 3.0, 4.0],
        valid=True,
        excited=False,
        excitation="at rest since k = 3",
        idle_k=3,
        sigma_K=1e-4,
        sigma_Tm=1e-5,
        sigma_m=1e-3,
        sigma_b=0.05,
        sigma_coulomb=0.01,
    ),
    m.RigTruth(
        k=0,
        t=0.0,
        m=0.5,
        b=5.0,
        coulomb=0.3,
        coulomb_pos=0.3,
        coulomb_neg=0.3,
        K=0.095,
        Tm=0.0047,
        position=0.0,
        velocity=0.0,
        breakaway_pos=0.36,
        breakaway_neg=0.35,
    ),
    m.RigStatus(
        k=1,
        t=0.001,
        mode="realtime",
        rate_hz=1000.0,
        hardware=False,
        state="running",
        fault="",
        epoch=7,
        ticks=2,
        on_time=1,
        held=1,
        late=1,
        missing=0,
        stale=0,
        overruns=0,
        max_lag_us=3.0,
        rtt_p50_us=70.0,
        rtt_p99_us=120.0,
        rtt_p999_us=200.0,
        rtt_max_us=300.0,
        rtt_n=1,
        controller_alive=True,
        malformed=0,
    ),
    m.MoveQueued(
        source="controller",
        k=4,
        move_id="m1",
        target=0.01,
        profile="cubic",
        start=0.0,
        duration=0.05,
        queued_position=0,
        v_max=0.2,
    ),
    m.MoveStarted(
        source="controller",
        k=5,
        move_id="m1",
        profile="cubic",
        start=0.0,
        target=0.01,
        duration=0.05,
        latency=1,
    ),
    m.MoveDone(
        source="controller",
        k=5,
        move_id="m1",
        settled=True,
        settle_time=0.01,
        profile_duration=0.05,
        max_abs_error=1e-6,
        rms_error_moving=5e-7,
        target=0.01,
        loop_samples=60,
        late_samples=1,
        max_command_age=1,
    ),
    m.MoveAborted(source="controller", k=6, move_id=None, cleared=["m2"], reason="abort"),
    m.OpenloopStarted(
        source="controller", k=7, move_id="ol1", direction=1, rate=0.5, u_max=0.2, travel=2e-5
    ),
    m.OpenloopDone(
        source="controller",
        k=8,
        move_id="ol1",
        moved=True,
        reason="moved",
        u_end=0.1,
        y0=0.0,
        y_end=2e-5,
        samples=3,
    ),
    m.Fault(source="controller", k=9, severity="fault", reason="following error", move_id="m3"),
    m.Estop(source="controller", k=9, severity="fault", reason="e-stop", cleared=["m4"]),
    m.Watchdog(source="rig", k=10, severity="fault", reason="no command for 20 ms"),
    m.Reset(source="controller", k=11, previous="fault", position=0.001),
    m.ConfigChanged(source="controller", changes={"kp": 2.0, "names": ["rls"]}),
    m.Degraded(source="controller", severity="warning"),
    m.Recovered(source="controller"),
    m.RigRestart(source="controller", k=0),
    m.RigLost(source="controller", severity="warning"),
    m.Realtime(source="rig", severity="warning", late_pct=2.5),
    m.Stall(source="rig", severity="warning", lag_ms=300.0),
    m.Empty(),
    m.MoveRequest(target=0.01, profile="quintic", duration=0.05),
    m.GainsRequest(kp=1.0),
    m.OpenLoopRequest(direction=-1, rate=0.5, u_max=0.2, travel=2e-5),
    m.AbortRequest(move_id="m7"),
    m.CompensationRequest(adaptive=False, source="rls"),
    m.ProfileRequest(kind="scurve", duration=0.1),
    m.EstimatorConfigRequest(name="rls", fields={"lam": 0.99}),
    m.ScenarioRequest(m=0.8),
    m.Reply(ok=True, op="move", data={"move_id": "m1"}),
    m.HistoryRequest(epoch=7, k_from=100, k_to=139),
    m.HistoryReply(
        ok=True, epoch=7, k_from=100, k_to=139, oldest_k=0, newest_k=199, items=[b"\x81\xa1v\x01"]
    ),
]


def test_every_message_type_has_a_sample() -> None:
    assert {type(x) for x in SAMPLES} == set(m.ALL_MESSAGES)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda x: type(x).__name__)
def test_roundtrip_is_a_versioned_msgpack_map(msg: m.Msg) -> None:
    data = CODEC.encode(msg)
    assert CODEC.decode(data, type(msg)) == msg
    plain = msgspec.msgpack.decode(data)
    # events: schema v2 (one struct per kind); move requests: v2 (v_max spelling, no move_id)
    version = 2 if isinstance(msg, m.EventBase | m.MoveRequest) else 1
    assert isinstance(plain, dict) and plain["v"] == version
    assert CODEC.encoding(type(msg)) == f"application/msgpack;vcmrig={type(msg).TYPE}/v{version}"
    if isinstance(msg, m.EventBase):
        assert plain["kind"] == msg.kind and CODEC.decode_event(data) == msg


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",
        b"garbage",
        msgspec.msgpack.encode([1, 2]),
        msgspec.msgpack.encode({"v": 2, "k": 1, "u": 0.0}),
        msgspec.msgpack.encode({"v": 1, "k": -1, "u": 0.0}),
        msgspec.msgpack.encode({"v": 1, "k": 1, "u": float("inf")}),
        msgspec.msgpack.encode({"v": 1, "k": "1", "u": 0.0}),
    ],
)
def test_malformed_command_is_rejected(payload: bytes) -> None:
    with pytest.raises(MalformedPayloadError):
        CODEC.decode(payload, m.Command)


def test_unknown_fields_are_ignored_in_telemetry_refused_in_requests() -> None:
    data = msgspec.msgpack.encode({"v": 1, "k": 2, "u": 1, "future": [1, 2]})
    assert CODEC.decode(data, m.Command) == m.Command(k=2, u=1.0)
    assert m.decode_request(None, m.Empty) == m.Empty()
    with pytest.raises(MalformedPayloadError, match="changes nothing"):
        m.decode_request(b"", m.GainsRequest)
    with pytest.raises(MalformedPayloadError, match="unknown field `kpp`"):
        m.decode_request(msgspec.msgpack.encode({"v": 1, "kpp": 1.0}), m.GainsRequest)
    with pytest.raises(MalformedPayloadError, match="target"):
        m.decode_request(None, m.MoveRequest)
    with pytest.raises(ValueError, match="duration"):
        m.MoveRequest(target=0.0, duration=-1.0)


def test_numpy_values_in_event_data_encode() -> None:
    ev = m.make_event("config", source="rig", changes={"a": np.int64(3), "b": np.float64(0.5)})
    assert CODEC.decode_event(CODEC.encode(ev)).changes == {"a": 3, "b": 0.5}  # type: ignore[union-attr]
    done = m.make_event("move_done", source="controller", move_id="m1", settled=np.bool_(True),
                        max_abs_error=np.float64(1e-6), saturated_samples=np.int64(2))  # fmt: skip
    assert isinstance(done, m.MoveDone) and done.saturated_samples == 2 and done.settled


def test_unknown_event_kind_is_refused_naming_the_known_ones() -> None:
    """v2 events are a tagged union: a kind nobody defines, a field of the wrong type or a v1
    event (its fields in ``data``) is malformed, with the reason."""
    bad = msgspec.msgpack.encode({"v": 2, "kind": "move_failed", "source": "x", "move_id": "m1"})
    with pytest.raises(
        MalformedPayloadError, match=r"unknown kind 'move_failed' \(one of .*move_done"
    ):
        CODEC.decode_event(bad)
    with pytest.raises(MalformedPayloadError, match="unknown kind 'move_refused'"):
        m.make_event("move_refused", source="controller")
    wrong = {"v": 2, "kind": "move_aborted", "source": "x", "move_id": 7, "cleared": 3}
    with pytest.raises(MalformedPayloadError, match="move_id"):
        CODEC.decode_event(msgspec.msgpack.encode(wrong))
    v1 = {"v": 1, "kind": "move_done", "source": "controller", "data": {"move_id": "m1"}}
    with pytest.raises(MalformedPayloadError):
        CODEC.decode_event(msgspec.msgpack.encode(v1))


def test_move_transitions_of_the_events() -> None:
    q = m.MoveQueued(source="controller", k=3, move_id="m1", target=0.01)
    ab = m.MoveAborted(source="controller", k=9, move_id="m1", cleared=["m2"], reason="abort")
    f = m.Fault(source="controller", k=9, reason="travel", move_id="m1")
    assert m.move_transitions(q) == [("m1", "queued", None)]
    assert m.move_transitions(ab) == [
        ("m1", "aborted", "abort"),
        ("m2", "aborted", "cleared from the queue by move_aborted"),
    ]
    assert m.move_transitions(f) == [("m1", "failed", "travel")]
    assert m.move_transitions(m.Stall(source="rig", lag_ms=1.0)) == []


def test_flag_names() -> None:
    assert m.flag_names(m.FLAG_HOLD | m.FLAG_WATCHDOG) == ["hold", "watchdog"]


def test_keys() -> None:
    k = Keys("rig1")
    assert k.state == "vcmrig/rig1/rig/state"
    assert k.command == "vcmrig/rig1/controller/command"
    assert k.controller_status == "vcmrig/rig1/controller/status"
    assert k.params("default") == "vcmrig/rig1/estimator/params/default"
    assert k.truth == "vcmrig/rig1/rig/truth"
    assert k.events == "vcmrig/rig1/events"
    assert k.request("controller", "move") == "vcmrig/rig1/controller/request/move"
    assert k.alive("rig") == "vcmrig/rig1/alive/rig"
    with pytest.raises(ValueError):
        Keys("bad/id")
    with pytest.raises(ValueError, match="unknown controller request"):
        k.request("controller", "fly")


def test_protocol_document_covers_every_key_and_field() -> None:
    k = Keys("RIG")
    for key in (k.state, k.command, k.controller_status, k.rig_status, k.truth, k.events):
        assert f"`{key.replace('RIG', '<rig>')}`" in PROTOCOL, key
    assert "`vcmrig/<rig>/estimator/params/<name>`" in PROTOCOL
    for role, ops in (
        ("controller", CONTROLLER_OPS),
        ("rig", RIG_OPS),
        ("estimator", ESTIMATOR_OPS),
        ("recorder", RECORDER_OPS),
    ):
        for op in ops:
            assert f"`…/{role}/request/{op}`" in PROTOCOL, (role, op)
    for cls in m.ALL_MESSAGES:
        assert f"`{cls.TYPE}`" in PROTOCOL or cls.TYPE.endswith("request") or cls is m.Empty
        for f in msgspec.structs.fields(cls):
            assert re.search(rf"`{re.escape(f.name)}`", PROTOCOL), (cls.__name__, f.name)
    for bit in m.FLAG_NAMES:
        assert f"`{bit}`" in PROTOCOL


def test_session_plans_never_use_defaults() -> None:
    s = load_settings(environ={}, zenoh={"port": 9000})
    rig = plan_session(s, "rig")
    assert rig.listen == ["tcp/127.0.0.1:9000"]
    assert rig.connect == ["tcp/127.0.0.1:9001", "tcp/127.0.0.1:9002", "tcp/127.0.0.1:9003"]
    ctl = plan_session(s, "controller", connect=["tcp/10.0.0.2:7447"])
    assert ctl.listen == ["tcp/127.0.0.1:9001"] and "tcp/10.0.0.2:7447" in ctl.connect
    tool = plan_session(s, "tool")
    assert tool.listen == ["tcp/127.0.0.1:0"] and len(tool.connect) == 4
    cli = plan_session(s, "rig", mode="client", connect=["tcp/127.0.0.1:7446"])
    assert cli.mode == "client" and cli.listen == [] and cli.connect == ["tcp/127.0.0.1:7446"]
    for plan in (rig, tool, cli, router_plan(s)):
        conf = build_config(s, plan)
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
        assert json.loads(conf.get_json("mode")) == plan.mode
        assert json.loads(conf.get_json("listen/endpoints")) == plan.listen


def test_lowlatency_disables_qos() -> None:
    s = load_settings(environ={}, zenoh={"lowlatency": True})
    conf = build_config(s, plan_session(s, "rig"))
    assert json.loads(conf.get_json("transport/unicast/lowlatency")) is True
    assert json.loads(conf.get_json("transport/unicast/qos/enabled")) is False


def test_cpu_plan() -> None:
    rt = load_settings(environ={}).runtime
    assert plan_cpus(rt, "loop", [0, 1]) == [1]
    assert plan_cpus(rt, "aux", [0, 1]) == [0]
    assert plan_cpus(rt, "loop", [0]) == [0]
    rt2 = load_settings(environ={}, runtime={"loop_cpus": [0], "aux_cpus": [1, 2]}).runtime
    assert plan_cpus(rt2, "loop", [0, 1, 2, 3]) == [0]
    assert plan_cpus(rt2, "aux", [0, 1, 2, 3]) == [1, 2]


def test_latency_histogram_quantiles() -> None:
    rng = np.random.default_rng(1)
    xs = rng.exponential(80e3, 50000).astype(int)
    h = LatencyHistogram()
    for x in xs.tolist():
        h.add(x)
    p50, p99, p999, mx, n = h.summary_us()
    ref = np.percentile(xs, [50, 99, 99.9]) / 1e3
    assert n == 50000 and mx == pytest.approx(xs.max() / 1e3)
    assert p50 == pytest.approx(ref[0], abs=1.0)
    assert p99 == pytest.approx(ref[1], abs=1.0)
    assert p999 == pytest.approx(ref[2], abs=10.0)
    assert LatencyHistogram().summary_us() == (0.0, 0.0, 0.0, 0.0, 0)


def test_tap_decodes_by_encoding_only() -> None:
    data = CODEC.encode(SAMPLES[0])
    assert decode_sample(data, "application/msgpack;vcmrig=rig-state/v1")["k"] == 3
    assert decode_sample(b'{"a": 1}', "application/json") == {"a": 1}
    assert decode_sample(b"hello", "text/plain") == "hello"
    assert decode_sample(b"\xff\xfe", "zenoh/bytes") == "fffe"
    with pytest.raises(ValueError):
        decode_sample(b"\xc1", "application/msgpack")


def test_malformed_counter_logs_once_per_interval(caplog: pytest.LogCaptureFixture) -> None:
    c = MalformedCounter(interval_s=3600)
    with caplog.at_level(logging.WARNING, logger="vcmrig.runtime"):
        for _ in range(5):
            c.count("vcmrig/x/rig/state", ValueError("bad"))
        c.count("vcmrig/x/events", ValueError("bad"))
    assert c.total == 6 and c.per_key["vcmrig/x/rig/state"] == 5
    assert len([r for r in caplog.records if "malformed" in r.getMessage()]) == 2


def test_cpulist_parsing() -> None:
    from vcmrig.runtime.timing import _parse_cpulist, available_cpus

    assert _parse_cpulist("0-3,5") == [0, 1, 2, 3, 5]
    assert _parse_cpulist("1") == [1]
    assert _parse_cpulist("x") == []
    assert available_cpus()  # never empty


def test_auto_wait_spins_one_rig_per_loop_cpu() -> None:
    """runtime.wait = auto: the first rig on a loop CPU spins, a second one there sleeps (two
    spinning rigs on one CPU would halve each other); explicit choices are kept; a rig that may
    use every CPU (not pinned) sleeps."""
    import os

    from vcmrig.runtime import timing

    if len(timing.available_cpus()) < 2:
        pytest.skip("needs two CPUs")
    cpu = [4095]  # a CPU number no real rig pins to: the test owns its lock file
    held = len(timing._SPIN_LOCKS)
    try:
        first = timing._choose_wait("auto", cpu)
        second = timing._choose_wait("auto", cpu)
        assert first[0] == "spin" and "4095" in first[1]
        assert second[0] == "sleep" and "another rig" in second[1]
        assert timing._choose_wait("spin", cpu)[0] == "spin"
        assert timing._choose_wait("sleep", cpu)[0] == "sleep"
        assert timing._choose_wait("auto", timing.available_cpus())[0] == "sleep"
        assert timing._choose_wait("auto", [])[0] == "sleep"
    finally:
        while len(timing._SPIN_LOCKS) > held:
            os.close(timing._SPIN_LOCKS.pop())
    assert timing._choose_wait("auto", cpu)[0] == "spin"  # released with the process (fd closed)
    os.close(timing._SPIN_LOCKS.pop())


_THREADS_PROBE = r"""
import json, os, sys, threading
from vcmrig.runtime import timing

if os.environ.get("PROBE_DEMOTE"):  # root: become an unprivileged user (modules are loaded)
    os.setgid(65534)
    os.setuid(65534)

stop = threading.Event()
def idle():
    stop.wait()
before = [threading.Thread(target=idle) for _ in range(2)]
for t in before:
    t.start()
out = {}
try:
    out["reniced"] = timing.renice_all_threads(int(sys.argv[1]))
except PermissionError as exc:
    out["renice_error"] = str(exc)
late = threading.Thread(target=idle)
late.start()  # created after: inherits from its creator (the main thread)
tids = [int(t) for t in os.listdir("/proc/self/task")]
out["nices"] = sorted({os.getpriority(os.PRIO_PROCESS, t) for t in tids})
out["threads"] = len(tids)
if len(sys.argv) > 2:
    try:
        out["fifo"] = timing.fifo_all_threads(int(sys.argv[2]))
        out["policies"] = sorted({os.sched_getscheduler(t) for t in
                                  [int(t) for t in os.listdir("/proc/self/task")]})
    except PermissionError as exc:
        out["fifo_error"] = str(exc)
stop.set()
print(json.dumps(out))
"""


def _probe(*args: str, drop_root: bool = False) -> dict[str, object]:
    import os
    import subprocess
    import sys

    env = {**os.environ, **({"PROBE_DEMOTE": "1"} if drop_root else {})}
    r = subprocess.run(
        [sys.executable, "-c", _THREADS_PROBE, *args],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    return dict(json.loads(r.stdout))


def test_loop_threads_are_reniced_all_of_them_and_later_ones_inherit() -> None:
    """runtime.loop_nice: every thread of the process takes the nice value (Linux nice is per
    thread), and threads started afterwards inherit it (a child process: the test's own threads
    keep theirs). Raising it is always permitted."""
    import os

    nice = max(7, os.getpriority(os.PRIO_PROCESS, 0))  # a raise (the suite may run under nice)
    out = _probe(str(nice))
    assert out["reniced"] == 3 and out["nices"] == [nice], out  # main + 2 threads, then 1 more


def test_fifo_or_a_clear_refusal_that_changes_nothing() -> None:
    """runtime.realtime_priority: with CAP_SYS_NICE every thread goes SCHED_FIFO; without it the
    first (main) thread is refused and nothing changes."""
    import os

    if os.geteuid() == 0:
        out = _probe("0", "10")
        assert out["fifo"] == 4 and out["policies"] == [os.SCHED_FIFO], out
        refused = _probe("-5", "10", drop_root=True)
    else:
        refused = _probe("-5", "10")
    assert "renice_error" in refused and "fifo_error" in refused, refused
    assert refused["nices"] == [os.getpriority(os.PRIO_PROCESS, 0)], refused  # nothing changed


_SWITCH_PROBE = r"""
import json, os, sys, threading
from vcmrig.runtime import timing

if os.environ.get("PROBE_DEMOTE"):
    os.setgid(65534)
    os.setuid(65534)
stop = threading.Event()
t = threading.Thread(target=stop.wait)
t.start()
rep = timing.TimingReport()
sw = timing.FifoSwitch(rep, 10, window=1000, share=0.01)
def policies():
    return sorted({os.sched_getscheduler(int(x)) for x in os.listdir("/proc/self/task")})
out = {"steps": []}
# (samples, late) cumulative: a quiet window, a window cut short by a counter restart, a late one
for samples, late in [(999, 50), (1000, 10), (1500, 10), (400, 300), (1399, 314), (2400, 330),
                      (5000, 4000)]:
    out["steps"].append([samples, late, sw.update(samples, late), policies()])
out["fifo"], out["applied"], out["skipped"] = rep.fifo, rep.applied, rep.skipped
stop.set()
print(json.dumps(out))
"""


def test_fifo_switch_once_late_and_only_then() -> None:
    """runtime.fifo_when = "late" (timing.FifoSwitch): normal scheduling while each window of
    1000 samples has at most 1 % late; the first window over it puts every thread in SCHED_FIFO
    (once: later windows change nothing), a restart of the counters starts a new window;
    unprivileged, it says it was not permitted and nothing changes."""
    import os
    import subprocess
    import sys

    def run(demote: bool) -> dict[str, object]:
        env = {**os.environ, **({"PROBE_DEMOTE": "1"} if demote else {})}
        r = subprocess.run(
            [sys.executable, "-c", _SWITCH_PROBE], check=False, capture_output=True, text=True,
            timeout=60, env=env,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        return dict(json.loads(r.stdout))

    other, fifo = os.SCHED_OTHER, os.SCHED_FIFO
    runs = [(True, run(True))] + ([(False, run(False))] if os.geteuid() == 0 else [])
    for demoted, out in runs:
        steps = out["steps"]
        assert isinstance(steps, list)
        # 999 samples: no window yet; 1000 with 1.0 % late: not over; 500 more: window too short
        assert [s[2] for s in steps[:3]] == [None, None, None] and steps[2][3] == [other]
        assert steps[3][2] is None  # counters restarted (400 < 1500): a new window from there
        assert steps[4][2] is None  # 999 samples since the restart: still no window
        switched, msg = steps[5][2]  # 2000 samples since the restart, 30 late = 1.5 %
        assert "1.5 % of 2000 samples late" in msg, msg
        assert steps[6][2] is None  # once
        if demoted:
            assert not switched and "not permitted" in msg and steps[5][3] == [other], out
            assert not out["fifo"] and out["skipped"], out
        else:
            assert switched and "switched to SCHED_FIFO 10" in msg and steps[5][3] == [fifo]
            assert out["fifo"] and "SCHED_FIFO 10 since 1.5 %" in out["applied"][-1], out


def test_move_request_v2_spells_the_limits_as_everywhere_and_takes_no_id() -> None:
    """v2: ``v_max``/``a_max``/``j_max`` (as profiles, the REST API, scenarios and the
    ``move_queued`` event), and no caller-given ``move_id`` (the controller names moves); a v1
    request -- old spelling or an id -- is malformed, so it is refused and nothing moves."""
    req = m.MoveRequest(target=0.01, profile="scurve", v_max=0.2, a_max=20.0, j_max=2000.0)
    plain = msgspec.msgpack.decode(CODEC.encode(req))
    assert plain["v"] == 2 and {"v_max", "a_max", "j_max"} <= set(plain) and "move_id" not in plain
    assert m.REQUEST_BOUNDS["move-request"]["v_max"] == "v_max"
    v1 = {"v": 1, "target": 0.01, "profile": "trapezoid", "vmax": 0.2, "amax": 20.0}
    with pytest.raises(MalformedPayloadError):
        m.decode_request(msgspec.msgpack.encode(v1), m.MoveRequest)
    for bad in ({**v1, "v": 2}, {"v": 2, "target": 0.0, "move_id": "mine"}):
        with pytest.raises(MalformedPayloadError, match=r"vmax|move_id"):
            m.decode_request(msgspec.msgpack.encode(bad), m.MoveRequest)
    with pytest.raises(ValueError, match=r"v_max \(velocity limit\) must lie within"):
        m.MoveRequest(target=0.0, v_max=1e9, a_max=1.0)  # the bound of v_max applies


def test_a_fifo_spin_leaves_normal_tasks_a_window_each_period() -> None:
    """Spinning under SCHED_FIFO (runtime.fifo_window_us): after the housekeeping the rig sleeps
    the window once per period -- only when it ends WINDOW_GUARD_NS before the deadline -- and
    spins (yields) the rest; without a window it never sleeps."""
    import functools
    import time

    from vcmrig.runtime import timing

    class Clock(timing.DeadlineClock):
        slept: list[int]

        def sleep_until(self, deadline_ns: int) -> None:
            self.slept.append(deadline_ns - time.monotonic_ns())
            super().sleep_until(deadline_ns)

    for window in (0.0, 100e-6):
        clock = Clock(5e-3, 80e-6, "spin", window)
        clock.slept = []
        clock.start()
        done: list[int] = []
        work = functools.partial(done.append, 1)
        for k in range(1, 6):
            lag = clock.wait_until(clock.deadline(k), work, lambda: True)
            assert lag >= 0
        assert len(done) == 5
        if window:
            assert len(clock.slept) == 5 and all(40_000 < s <= 100_000 for s in clock.slept)
        else:
            assert clock.slept == []
    late = Clock(1e-3, 80e-6, "spin", 100e-6)
    late.slept = []
    late.start()
    late.wait_until(late.deadline(0) + timing.WINDOW_GUARD_NS, lambda: None, lambda: True)
    assert late.slept == []  # too close to the deadline: no window
