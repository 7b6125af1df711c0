"""``vcmrig conformance``: check a running rig (any backend) against the protocol's promises.

The tool takes the controller's place (no controller may be running for the rig) and checks, on
the live ``rig/state`` stream and the rig's request queryables, what docs/PROTOCOL.md promises a
controller:

========== =========================================================================================
check      promise
========== =========================================================================================
alive      the rig's liveliness token and ``rig/request/status`` answer
stream     real-time mode; samples at ``rate_hz`` (within 20 %), k consecutive, one epoch, the
           declared encoding; before any command: flag ``waiting`` and u = 0
commands   every applied u is a command that was sent for sample ``ck`` (a late one is held, never
           invented), clipped to +-``plant.u_max`` (flag ``saturated`` exactly then)
watchdog   commands stop (the tool's liveliness stays): the rig goes safe at the first tick whose
           command is more than ``runtime.watchdog_ms`` old and then outputs 0
reset      ``rig/request/reset`` clears the latch; commands are applied again
estop      ``rig/request/estop``: the sample after the reply's ``k`` and every later one until the
           reset carries the e-stop flag and u = 0
liveliness the controller's liveliness token going away while armed puts the rig in its safe state
========== =========================================================================================

Timing on a loaded host makes commands late (held), never wrong: the checks are about what was
applied, not about how fast. The excitation is small (``--amplitude``, default 0.02 V, and a
+-2 u_max saturation burst of 3 + 3 applied samples with zero net impulse, its phases advanced
on what the rig reports applying); the rig is left in its safe state.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC
from vcmrig.runtime.ops import RigClient
from vcmrig.settings import Settings


@dataclass
class Check:
    name: str
    ok: bool
    detail: str


@dataclass
class _Answerer:
    """Answers every rig/state with a command from ``law`` (on the subscriber's thread) and
    keeps what was sent and what arrived."""

    pub: zenoh.Publisher
    law: Callable[[int], float] | None = None  # None: stay silent
    observer: Callable[[m.RigState], None] | None = None  # sees each state before its answer
    sent: dict[int, float] = field(default_factory=dict)
    states: list[m.RigState] = field(default_factory=list)
    encodings: set[str] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, sample: zenoh.Sample) -> None:
        try:
            st = CODEC.decode(sample.payload.to_bytes(), m.RigState)
        except m.MalformedPayloadError:
            return
        observer = self.observer
        if observer is not None:
            observer(st)
        law = self.law
        if law is not None:
            u = law(st.k)
            self.pub.put(CODEC.encode(m.Command(k=st.k, u=u, epoch=st.epoch)))
            self.sent[st.k] = u
        with self.lock:
            self.states.append(st)
            self.encodings.add(str(sample.encoding))

    def since(self, n: int) -> list[m.RigState]:
        with self.lock:
            return self.states[n:]

    def count(self) -> int:
        with self.lock:
            return len(self.states)


class _Burst:
    """The saturation stimulus: ``+2 u_max`` until the rig has applied it for ``n`` samples,
    then ``-2 u_max`` for as many applied samples, then 0 (zero net impulse, up to the commands
    in flight at each switch).

    The phases advance on what the rig reports applying (states whose ``ck`` was answered in
    the phase, a held command counting once per sample it is held), not on a count of answers:
    on a host that stalls, several answers arrive together and the rig applies only the newest,
    so a fixed 3 + 3 sample burst could be skipped entirely. A phase gives up after
    ``max_answers`` answers that the rig never applied (the check then fails: never saturated).
    """

    def __init__(self, u: float, n: int = 3, max_answers: int = 50) -> None:
        self.u = u
        self.n = n
        self.max_answers = max_answers
        self.phase = 0  # 0: +, 1: -, 2: done
        self.answered: tuple[set[int], set[int]] = (set(), set())
        self.applied = [0, 0]

    def observe(self, st: m.RigState) -> None:
        for p in (0, 1):
            if st.ck in self.answered[p]:
                self.applied[p] += 1
        if self.phase == 0 and self.applied[0] >= self.n:
            self.phase = 1
            return
        done = self.phase == 1 and self.applied[1] >= self.applied[0]
        if done or (self.phase < 2 and len(self.answered[self.phase]) >= self.max_answers):
            self.phase = 2

    def __call__(self, k: int) -> float:
        if self.phase >= 2:
            return 0.0
        self.answered[self.phase].add(k)
        return 2.0 * self.u if self.phase == 0 else -2.0 * self.u


class Conformance:
    def __init__(self, client: RigClient, settings: Settings, amplitude: float) -> None:
        self.c = client
        self.s = settings
        self.keys = Keys(settings.rig.id)
        self.rate = settings.rig.rate_hz
        self.u_max = settings.plant.u_max
        self.amplitude = min(abs(amplitude), self.u_max)
        self.watchdog = max(1, round(settings.runtime.watchdog_ms * 1e-3 * self.rate))
        pub = client.session.declare_publisher(
            self.keys.command,
            encoding=zenoh.Encoding(CODEC.encoding(m.Command)),
            priority=zenoh.Priority.REAL_TIME,
        )
        self.ans = _Answerer(pub)
        self.sub = client.session.declare_subscriber(self.keys.state, self.ans)
        self.token: Any = None
        self.results: list[Check] = []

    # -- helpers ---------------------------------------------------------------------------
    def _wait(self, pred: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            time.sleep(0.005)
        return pred()

    def _add(self, name: str, ok: bool, detail: str) -> bool:
        self.results.append(Check(name, ok, detail))
        return ok

    def _collect(self, seconds: float) -> list[m.RigState]:
        n0 = self.ans.count()
        time.sleep(seconds)  # the measurement window itself, not a synchronisation
        return self.ans.since(n0)

    def _sine(self, k: int) -> float:
        return self.amplitude * math.sin(2 * math.pi * 5.0 * k / self.rate)

    def _applied_ok(self, states: list[m.RigState]) -> tuple[int, list[str]]:
        """(states checked, violations): every applied u is the sent command for ck, clipped."""
        bad: list[str] = []
        n = 0
        for st in states:
            if st.ck < 0 or st.flags & m.FLAG_SAFE:
                continue
            sent = self.ans.sent.get(st.ck)
            if sent is None:
                bad.append(f"k={st.k}: u={st.u:g} for ck={st.ck}, which was never sent")
                continue
            want = max(-self.u_max, min(self.u_max, sent))
            clipped = abs(sent) > self.u_max
            n += 1
            if st.u != want:
                bad.append(f"k={st.k}: applied u={st.u!r}, sent {sent!r} for ck={st.ck}")
            elif bool(st.flags & m.FLAG_SATURATED) != clipped:
                bad.append(f"k={st.k}: saturated flag {bool(st.flags & m.FLAG_SATURATED)}")
        return n, bad

    def _reset(self) -> m.Reply:
        return self.c.request("rig", "reset")

    # -- checks ----------------------------------------------------------------------------
    def run(self) -> list[Check]:
        if not self.check_alive():
            return self.results
        self.token = self.c.session.liveliness().declare_token(self.keys.alive("controller"))
        try:
            ok = self.check_stream()
            ok = ok and self.check_commands()
            ok = ok and self.check_watchdog()
            ok = ok and self.check_reset()
            ok = ok and self.check_estop()
            if ok:
                self.check_liveliness()
        finally:
            self.ans.law = None
            if self.token is not None:
                self.token.undeclare()
        return self.results

    def check_alive(self) -> bool:
        missing = self.c.wait_alive(["rig"])
        if missing:
            return self._add("alive", False, f"no rig {self.keys.rig_id!r} liveliness token")
        if self._wait(lambda: "controller" in self.c.alive(), 0.5):
            return self._add("alive", False, "a controller is running for this rig: stop it first")
        st = self.c.request("rig", "status")
        if not st.ok:
            return self._add("alive", False, f"rig/request/status: {st.reason}")
        mode = st.data.get("mode")
        rate = float(st.data.get("rate_hz") or 0.0)
        if mode != "realtime":
            return self._add(
                "alive", False, f"the rig runs in {mode!r}: conformance needs realtime"
            )
        if not math.isclose(rate, self.rate, rel_tol=1e-9):
            return self._add("alive", False, f"rig rate {rate:g} Hz, this config {self.rate:g} Hz")
        if st.data.get("state") == "fault":
            self._reset()
        return self._add("alive", True, f"token and status ok ({mode}, {rate:g} Hz)")

    def check_stream(self) -> bool:
        if not self._wait(lambda: self.ans.count() > 10, 5.0):
            return self._add("stream", False, "no rig/state within 5 s")
        t0 = time.monotonic()
        got = self._collect(1.0)
        span = time.monotonic() - t0
        rate = len(got) / span
        ks = [s.k for s in got]
        gaps = sum(1 for a, b in itertools.pairwise(ks) if b != a + 1)
        epochs = {s.epoch for s in got}
        want_enc = f"application/msgpack;vcmrig={m.RigState.TYPE}/v1"
        waiting = [s for s in got if s.ck < 0]
        problems = []
        if not 0.8 * self.rate <= rate <= 1.2 * self.rate:
            problems.append(f"rate {rate:.0f}/s for {self.rate:g} Hz")
        if gaps:
            problems.append(f"{gaps} gap(s) in k")
        if len(epochs) != 1:
            problems.append(f"{len(epochs)} epochs")
        if self.ans.encodings != {want_enc}:
            problems.append(f"encodings {sorted(self.ans.encodings)}")
        if any(s.u != 0.0 or not s.flags & m.FLAG_WAITING for s in waiting):
            problems.append("u != 0 or no waiting flag before the first command")
        detail = f"{len(got)} samples in {span:.2f} s, k {ks[0]}..{ks[-1]}" if got else "none"
        return self._add("stream", not problems, "; ".join(problems) or detail)

    def check_commands(self) -> bool:
        self.ans.law = self._sine
        if not self._wait(lambda: any(s.ck >= 0 for s in self.ans.since(-50)), 5.0):
            return self._add("commands", False, "no command was ever applied (ck stays -1)")
        got = self._collect(1.0)
        burst = _Burst(self.u_max)
        self.ans.observer, self.ans.law = burst.observe, burst
        got += self._collect(0.3)
        self.ans.law = lambda k: 0.0
        self.ans.observer = None
        got += self._collect(0.1)
        n, bad = self._applied_ok(got)
        sat = [s for s in got if s.flags & m.FLAG_SATURATED]
        on_time = sum(1 for s in got if s.ck == s.k - 1)
        if not sat:
            bad.append("the +-2 u_max burst never showed the saturated flag")
        detail = (
            f"{n} applied commands checked, {len(sat)} saturated at +-{self.u_max:g} V, "
            f"{100.0 * on_time / max(1, len(got)):.1f} % on time"
        )
        return self._add("commands", not bad, "; ".join(bad[:3]) or detail)

    def check_watchdog(self) -> bool:
        n0 = self.ans.count()
        self.ans.law = None  # silence, with the controller's liveliness token still declared
        timeout = 5.0 + 3 * self.watchdog / self.rate
        if not self._wait(lambda: any(s.flags & m.FLAG_SAFE for s in self.ans.since(n0)), timeout):
            return self._add("watchdog", False, f"no safe state {timeout:g} s after commands stop")
        after = self.ans.since(n0)
        self._collect(0.05)
        after = self.ans.since(n0)
        i = next(i for i, s in enumerate(after) if s.flags & m.FLAG_SAFE)
        trip = after[i]
        last_ck = max((s.ck for s in after[: i + 1]), default=-1)
        age = trip.k - 1 - last_ck
        problems = []
        if not trip.flags & m.FLAG_WATCHDOG:
            problems.append(f"safe by {m.flag_names(trip.flags & m.FLAG_SAFE)}, not the watchdog")
        if age > self.watchdog + 1:
            problems.append(f"tripped at command age {age} > watchdog {self.watchdog} samples")
        if any(s.u != 0.0 for s in after[i:]):
            problems.append("u != 0 after the trip")
        detail = f"tripped at command age {age} samples (watchdog {self.watchdog}), then u = 0"
        return self._add("watchdog", not problems, "; ".join(problems) or detail)

    def _resume(self) -> bool:
        """Reset and answer again until commands are applied (the rig re-armed)."""
        reply = self._reset()
        if not reply.ok:
            return False
        n0 = self.ans.count()
        self.ans.law = self._sine
        return self._wait(
            lambda: any(s.ck >= 0 and not s.flags & m.FLAG_SAFE for s in self.ans.since(n0)), 5.0
        )

    def check_reset(self) -> bool:
        if not self._resume():
            return self._add("reset", False, "after rig/request/reset no command was applied")
        got = self._collect(0.3)
        n, bad = self._applied_ok(got)
        if any(s.flags & m.FLAG_SAFE for s in got):
            bad.append("a safe flag is still set after the reset")
        return self._add("reset", not bad, "; ".join(bad[:3]) or f"{n} commands applied again")

    def check_estop(self) -> bool:
        self._collect(0.1)
        reply = self.c.request("rig", "estop")
        if not reply.ok or "k" not in reply.data:
            return self._add("estop", False, f"rig/request/estop: {reply.reason or reply.data}")
        k = int(reply.data["k"])
        self._wait(lambda: any(s.k > k + 20 for s in self.ans.since(-5)), 5.0)
        after = sorted((s for s in self.ans.since(0) if s.k > k), key=lambda s: s.k)
        problems = []
        if not after or after[0].k != k + 1:
            problems.append(f"sample {k + 1} (after the reply's k) not seen")
        if any(s.u != 0.0 or not s.flags & m.FLAG_ESTOP for s in after):
            problems.append("a sample after the e-stop has u != 0 or no e-stop flag")
        ok = self._add(
            "estop", not problems, "; ".join(problems) or f"u = 0 with the flag from k = {k + 1}"
        )
        return self._resume() and ok

    def check_liveliness(self) -> bool:
        n0 = self.ans.count()
        self.token.undeclare()
        self.token = None
        got = self._wait(lambda: any(s.flags & m.FLAG_SAFE for s in self.ans.since(n0)), 5.0)
        return self._add(
            "liveliness",
            got,
            "safe state once the controller's token went" if got else "no safe state in 5 s",
        )


def run_conformance(settings: Settings, amplitude: float = 0.02) -> list[Check]:
    with RigClient.connect(settings) as client:
        return Conformance(client, settings, amplitude).run()


def report(checks: list[Check]) -> str:
    rows = [f"{'PASS' if c.ok else 'FAIL'}  {c.name:<10}  {c.detail}" for c in checks]
    ok = checks and all(c.ok for c in checks)
    rows.append("conformant" if ok else "NOT conformant (later checks are skipped after a failure)")
    return "\n".join(rows)
