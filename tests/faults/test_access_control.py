"""No foreign session can drive the coil: Zenoh user/password authentication and the router's
access control (``[zenoh.auth]``, vcmrig.runtime.access), against real processes on 127.0.0.1.

One ``vcmrig router`` with a generated dictionary and policy per module; rigs, controllers and
the operator stack as separate ``python -m vcmrig`` processes in client mode through it; the
foreign sessions are real Zenoh sessions (vcmrig's own and raw zenoh-python ones, client and
peer mode). Every wait is a condition with a deadline; every negative check is paired with the
same action by an identity that is allowed, so that the test can fail.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh
from vcmrig.runtime import access
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC, MalformedPayloadError
from vcmrig.runtime.node import encoding_of
from vcmrig.runtime.ops import RigClient
from vcmrig.runtime.session import open_session, plan_session
from vcmrig.settings import Settings, load_settings

from tests.api.apistack import TOKEN
from tests.support.procs import Proc, dump_logs, free_port, wait_until

pytestmark = pytest.mark.integration

PY = [sys.executable, "-m", "vcmrig"]
FOREIGN_U = 0.01  # [V]: below the breakaway force, so an applied foreign command moves nothing
CONNECT_TIMEOUT_MS = 3000  # how long a refused session keeps retrying before it gives up


class Router:
    """A secured ``vcmrig router`` and the environment of the processes that use it."""

    def __init__(self, tmp: Path) -> None:
        self.creds = tmp / "credentials"
        access.init_credentials(self.creds)
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("VCMRIG_")}
        self.env.update(
            {
                "PYTHONUNBUFFERED": "1",
                "VCMRIG_ZENOH__MODE": "client",
                "VCMRIG_ZENOH__ROUTER": self.ep,
                "VCMRIG_ZENOH__CONNECT_TIMEOUT_MS": str(CONNECT_TIMEOUT_MS),
                "VCMRIG_ZENOH__AUTH__ENABLED": "true",
                "VCMRIG_ZENOH__AUTH__CREDENTIALS_DIR": str(self.creds),
                "VCMRIG_RUNTIME__WAIT": "sleep",  # a shared 2-core machine: no spinning rig
                "VCMRIG_RUNTIME__WATCHDOG_MS": "250",
                "VCMRIG_CONTROLLER__FOLLOWING_ERROR_LIMIT": "0",
                "VCMRIG_RECORDER__DATA_DIR": str(tmp / "data"),
            }
        )
        self.procs: list[Proc] = []
        self.router = self.start("router", "--listen", self.ep, ready="READY router")

    def start(self, role: str, *args: str, ready: str = "", **env: str) -> Proc:
        p = Proc(role, [*PY, role, *args], {**self.env, **env}, ready or f"READY {role}")
        self.procs.append(p)
        p.wait_ready()
        return p

    def settings(self, rig_id: str, **auth: Any) -> Settings:
        return load_settings(
            environ={},
            rig={"id": rig_id},
            zenoh={
                "mode": "client",
                "router": self.ep,
                "connect_timeout_ms": CONNECT_TIMEOUT_MS,
                "auth": {"enabled": True, "credentials_dir": str(self.creds), **auth},
            },
        )

    def password(self, who: str) -> str:
        return (self.creds / f"{who}.password").read_text().strip()

    def raw_session(self, mode: str, user: str | None, password: str | None) -> zenoh.Session:
        """A zenoh-python session written without vcmrig (a foreign program)."""
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("connect/endpoints", json.dumps([self.ep]))
        conf.insert_json5(
            "listen/endpoints", json.dumps(["tcp/127.0.0.1:0"] if mode == "peer" else [])
        )
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
        conf.insert_json5("connect/exit_on_failure", "true")
        if user is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
        return zenoh.open(conf)

    def dump(self) -> str:
        return dump_logs(self.procs, tail=4000)

    def close(self) -> None:
        for p in reversed(self.procs):
            p.stop()


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Router]:
    r = Router(tmp_path_factory.mktemp("acl"))
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def logs(router: Router) -> Iterator[None]:
    """The processes' output, printed when the test fails."""
    try:
        yield
    except BaseException:
        print("\n===== process logs =====\n" + router.dump())
        raise


def _rig_id() -> str:
    return "a" + uuid.uuid4().hex[:8]


class States:
    """``rig/state`` as one session receives it."""

    def __init__(self, session: Any, keys: Keys) -> None:
        self.items: list[m.RigState] = []
        self._lock = threading.Lock()

        def cb(sample: Any) -> None:
            try:
                st = CODEC.decode(sample.payload.to_bytes(), m.RigState)
            except MalformedPayloadError:
                return
            with self._lock:
                self.items.append(st)

        self.sub = session.declare_subscriber(keys.state, cb)

    def since(self, k: int) -> list[m.RigState]:
        with self._lock:
            return [s for s in self.items if s.k > k]

    def last(self) -> m.RigState | None:
        with self._lock:
            return self.items[-1] if self.items else None


class ForeignController:
    """Answers every ``rig/state`` it receives with a command for that very sample (the right
    k and epoch: what a controller sends) on each of ``keys`` from each of ``sessions``, until
    ``n`` samples are answered. The puts go from a thread of their own, to remote sessions only
    (a wildcard put would also reach the listening session's own subscriber)."""

    def __init__(
        self, rig: Keys, listen: Any, sessions: list[Any], keys: list[str], n: int
    ) -> None:
        self.sent = 0
        self.answered: list[int] = []
        self.done = threading.Event()
        self._todo: queue.Queue[m.RigState] = queue.Queue()
        self._enc = zenoh.Encoding("application/msgpack;vcmrig=command/v1")
        self._sessions, self._keys, self._n = sessions, keys, n
        self.sub = listen.declare_subscriber(rig.state, self._on_state)
        self._worker = threading.Thread(target=self._run, daemon=True)
        self._worker.start()

    def _on_state(self, sample: Any) -> None:
        with contextlib.suppress(MalformedPayloadError):
            self._todo.put(CODEC.decode(sample.payload.to_bytes(), m.RigState))

    def _run(self) -> None:
        while not self.done.is_set():
            try:
                st = self._todo.get(timeout=0.1)
            except queue.Empty:
                continue
            cmd = CODEC.encode(m.Command(k=st.k, u=FOREIGN_U, epoch=st.epoch))
            for s in self._sessions:
                for key in self._keys:  # put returns normally also when the router drops it
                    s.put(key, cmd, encoding=self._enc, allowed_destination=zenoh.Locality.REMOTE)
                    self.sent += 1
            self.answered.append(st.k)
            if len(self.answered) >= self._n:
                self.done.set()

    def close(self) -> None:
        self.done.set()
        self._worker.join(10)
        self.sub.undeclare()


def _rig_status(operator: RigClient) -> dict[str, Any]:
    reply = operator.status("rig")
    assert reply.ok, reply.reason
    return dict(reply.data)


def test_a_logger_identity_reads_the_rig_but_its_commands_never_reach_it(
    router: Router, logs: None
) -> None:
    """The read-only logger identity (client and peer mode, exact and wildcard keys) answers
    400 samples the way a controller would: the rig applies none of them (still waiting, u = 0,
    no command counted at all). The very same answers from the controller identity are applied
    (the check can fail)."""
    rid = _rig_id()
    keys = Keys(rid)
    router.start("rig", "--rig-id", rid)  # no controller: a command can only come from the test
    s = router.settings(rid)
    logger = open_session(s, plan_session(s, "tap"))  # identity "logger"
    peer = router.raw_session("peer", "logger", router.password("logger"))
    operator = RigClient.connect(s, timeout=5.0)
    try:
        states = States(logger, keys)
        wait_until(lambda: len(states.items) > 50, 30, "the logger receiving rig/state")
        assert _rig_status(operator)["state"] == "waiting"
        wildcard = ["vcmrig/**", f"vcmrig/{rid}/controller/*", "vcmrig/*/controller/command", "**"]
        foreign = ForeignController(keys, logger, [logger, peer], [keys.command, *wildcard], n=400)
        assert foreign.done.wait(60), f"answered only {len(foreign.answered)} samples"
        foreign.close()
        last = foreign.answered[-1]
        wait_until(lambda: states.since(last + 200), 30, "200 samples after the last answer")
        seen = states.since(foreign.answered[0] - 1)
        assert foreign.sent == 400 * 2 * 5
        assert all(st.ck == -1 and st.u == 0.0 and st.flags & m.FLAG_WAITING for st in seen), [
            (st.k, st.ck, st.u, st.flags) for st in seen if st.ck != -1 or st.u != 0.0
        ][:5]
        status = _rig_status(operator)
        assert status["state"] == "waiting", status
        assert (status["stale"], status["late"], status["on_time"]) == (0, 0, 0), status

        # the same answers from the controller identity, on the exact key: applied
        ctl = open_session(s, plan_session(s, "tool", identity="controller"))
        try:
            mark = states.last().k  # type: ignore[union-attr]
            control = ForeignController(keys, logger, [ctl], [keys.command], n=100)

            def applied() -> list[m.RigState]:
                return [st for st in states.since(mark) if st.ck >= 0 and st.u == FOREIGN_U]

            wait_until(applied, 30, "the controller identity's command applied by the rig")
            control.close()
        finally:
            ctl.close()
        assert _rig_status(operator)["on_time"] + _rig_status(operator)["late"] > 0
    finally:
        operator.close()
        peer.close()
        logger.close()


def _run(router: Router, *argv: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*PY, *argv], env={**router.env, **env}, capture_output=True, text=True, timeout=120,
        check=False,
    )  # fmt: skip


def test_no_or_wrong_credentials_cannot_open_a_session(router: Router, logs: None) -> None:
    """A wrong password, another identity's password, no credentials at all (vcmrig or a raw
    zenoh client) or peer mode: no session, a clear message, a non-zero exit."""
    t0 = time.monotonic()
    res = _run(router, "rig", "--rig-id", _rig_id(), VCMRIG_ZENOH_PASSWORD="not-the-password")
    assert res.returncode == 1, (res.returncode, res.stdout, res.stderr)
    assert "refused the Zenoh session of user 'rig'" in res.stderr, res.stderr
    assert "not-the-password" not in res.stdout + res.stderr  # never printed
    assert time.monotonic() - t0 < 60
    assert "READY" not in res.stdout

    # the logger's own password does not make it the controller
    s = router.settings(
        _rig_id(), user="controller", password_file=str(router.creds / "logger.password")
    )
    with pytest.raises(ConnectionError, match="refused the Zenoh session of user 'controller'"):
        open_session(s, plan_session(s, "controller"))

    # no credentials: vcmrig's client without [zenoh.auth], and a raw zenoh-python client
    res = _run(router, "status", "--timeout", "2", VCMRIG_ZENOH__AUTH__ENABLED="false")
    assert res.returncode == 1 and "may require authentication" in res.stderr, res.stderr
    for mode in ("client", "peer"):
        with pytest.raises(zenoh.ZError):
            router.raw_session(mode, None, None).close()
        with pytest.raises(zenoh.ZError):
            router.raw_session(mode, "logger", "guess").close()

    # secured peer mode is refused before anything opens (its links would bypass the router)
    res = _run(router, "rig", "--rig-id", _rig_id(), "--mode", "peer")
    assert res.returncode == 2 and "zenoh.auth.enabled needs zenoh.mode" in res.stderr, res.stderr


def _history(session: Any, epoch: int, k: int) -> list[m.HistoryReply]:
    """Ask rig1's ``rig/trace`` history for the 50 samples up to ``k`` (decoded replies)."""
    keys = Keys("rig1")
    req = m.HistoryRequest(epoch=epoch, k_from=max(0, k - 50), k_to=k)
    replies = session.get(
        keys.history(keys.rig_trace),
        payload=CODEC.encode(req),
        encoding=encoding_of(m.HistoryRequest),
        timeout=5.0,
    )
    return [CODEC.decode(r.ok.payload.to_bytes(), m.HistoryReply) for r in replies if r.ok]


def test_the_secured_fleet_runs_a_move_end_to_end(router: Router, tmp_path: Path) -> None:
    """``vcmrig up --rigs 1 --secure`` (its own router, credentials generated into the data
    directory): controller armed, a move by the operator identity ends with move_done, the
    estimator's parameters and the recorder's recording get through, the API moves too; the
    logger identity's move request gets no answer."""
    data = tmp_path / "data"
    creds = data / "credentials"
    api_port = free_port()
    ep = f"tcp/127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("VCMRIG_")}
    env.update(
        {
            "PYTHONUNBUFFERED": "1",
            "VCMRIG_RECORDER__DATA_DIR": str(data),
            "VCMRIG_API__PORT": str(api_port),
            "VCMRIG_API_TOKEN": TOKEN,
            "VCMRIG_API__QUERY_TIMEOUT": "15",
            # the fault suite's rig (README "Which rig the suites run"): lock-step held to 1 kHz,
            # so a stalled host delays a sample instead of tripping the watchdog mid-move
            "VCMRIG_RIG__MODE": "lockstep",
            "VCMRIG_RUNTIME__LOCKSTEP_MAX_RATE_HZ": "1000",
            "VCMRIG_RUNTIME__WAIT": "sleep",
            "VCMRIG_COMPENSATION__ADAPTIVE": "false",
        }
    )
    argv = [*PY, "up", "--rigs", "1", "--secure", "--lockstep", "--api", "--router", ep]
    up = Proc("up", argv, env, "vcmrig up: 1 rigs")
    try:
        up.wait_ready()
        out = up.output()
        assert "(secured: user/password + access control)" in out
        assert "user=controller" in out and "(access control)" in out
        assert (creds / access.DICTIONARY).is_file()
        s = load_settings(
            environ={},
            rig={"id": "rig1"},
            zenoh={"mode": "client", "router": ep,
                   "auth": {"enabled": True, "credentials_dir": str(creds)}},
        )  # fmt: skip
        with RigClient.connect(s, timeout=5.0) as op:
            missing = op.wait_alive(["rig", "controller", "estimator", "recorder", "api"], 90)
            assert not missing, missing
            wait_until(lambda: _rig_status(op)["state"] == "running", 60, "the rig armed")
            logger = open_session(s, plan_session(s, "tap"))
            try:
                params: list[int] = []
                logger.declare_subscriber(Keys("rig1").params_all, lambda _s: params.append(1))
                op.watch_events()
                reply = op.move(0.003, duration=0.05)
                assert reply.ok, reply.reason
                done = op.wait_move(str(reply.data["move_id"]), 30, int(reply.data["k"]))
                assert done is not None and done.kind == "move_done", done
                wait_until(lambda: len(params) > 5, 30, "estimator params at the logger")
                # the publishers' history (the recorder's recovery): the recorder may ask, the
                # logger's query is dropped (no reply at all)
                states = States(logger, Keys("rig1"))
                st = wait_until(states.last, 10, "rig/state at the logger")
                recorder = open_session(s, plan_session(s, "tap", identity="recorder"))
                try:
                    got = _history(recorder, st.epoch, st.k)
                    assert got and got[0].ok and got[0].items, got
                finally:
                    recorder.close()
                assert _history(logger, st.epoch, st.k) == []
            finally:
                logger.close()
        with RigClient.connect(s, timeout=1.0, identity="logger") as lg:
            refused = lg.move(0.001, duration=0.05)
        assert not refused.ok and refused.code == "unavailable", refused

        with httpx.Client(base_url=f"http://127.0.0.1:{api_port}", timeout=30) as c:
            auth = {"Authorization": f"Bearer {TOKEN}"}
            r = c.post("/api/moves", json={"target": 0.0, "duration": 0.05}, headers=auth)
            assert r.status_code == 202, r.text
            mid = r.json()["id"]

            def finished() -> dict[str, Any] | None:
                mv = c.get(f"/api/moves/{mid}").json()
                rec = mv["recording"]["status"]
                return mv if mv["state"] == "done" and rec in ("complete", "incomplete") else None

            mv = wait_until(finished, 60, f"API move {mid} done and recorded", 0.1)
            assert mv["recording"]["status"] == "complete", mv
    except BaseException:
        print("\n===== vcmrig up =====\n" + up.output()[-8000:])
        raise
    finally:
        up.stop()
    for pw in creds.glob(f"*{access.PASSWORD_SUFFIX}"):  # no password in any process's output
        assert pw.read_text().strip() not in up.output(), pw.name
