"""``vcmrig rig``: the rig emulator process (VoiceCoilPlant behind the rig/state + command keys).

Real-time mode: the rig owns the sample clock (absolute deadlines ``t0 + k T``), spinning the whole
period with ``os.sched_yield()`` on the loop CPU it shares with the controller (``runtime.wait``;
see timing.DeadlineClock). At tick k it measures y(k), applies the controller command for sample
k-1 if it has arrived (else holds the last one and counts it), publishes ``rig/state`` for k, then
advances the plant over [t_k, t_k+1). Commands arrive in a tiny Zenoh callback that only fills a
slot. Stalls shorter than half the watchdog are caught up so that k stays tied to the wall clock;
longer ones pause the emulated time (the clock is re-based, an event and ``stalls`` say so).

Lock-step mode: the main thread publishes sample k, blocks in a FIFO channel until the command for
k arrives, advances the plant and publishes k+1: as fast as the loop allows, and deterministic.

Safety (a rig-side invariant): once armed by the first command, the rig goes to its safe state
(output zero, fault latched until ``reset``) as soon as the command it would apply is older than
``runtime.watchdog_ms`` -- counted in samples, catch-up ticks included, and in wall time on a real
rig -- or the controller's liveliness token goes. An e-stop request zeroes the output at the next
tick.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import zenoh

from vcmrig import build
from vcmrig.core.plant import VoiceCoilPlant
from vcmrig.runtime import messages as m
from vcmrig.runtime.backend import EMULATOR, RigBackend, load_backend
from vcmrig.runtime.history import History, capacity, serve_history
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC
from vcmrig.runtime.node import Node, ready_line, setup_logging
from vcmrig.runtime.session import open_session, plan_session
from vcmrig.runtime.stats import LatencyHistogram
from vcmrig.runtime.timing import DeadlineClock, FifoSwitch, setup_process
from vcmrig.scenario import Scenario
from vcmrig.schedule import run_length
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.runtime.rig")
RING = 4096  # publish times kept for round-trip measurement (power of 2)
LOCKSTEP_WATCHDOG_NS = 2_000_000_000
SELFTEST_TICKS = 500  # real-time self-test: the first ticks' wake-up lag
WINDOW_S = 10.0  # late share window of rig/status
REALTIME_BAD = 0.01  # > 1 % held ticks over the window: the host does not hold the rate


@dataclass(frozen=True)
class RigOptions:
    mode: str = "realtime"  # realtime | lockstep
    steps: int | None = None  # stop after this many samples (None = run until stopped)
    record: Path | None = None  # write every published sample as CSV at exit
    affinity: str = ""  # what timing.setup_process applied
    wait: str = "sleep"  # spin | sleep (runtime.wait resolved by timing.setup_process)
    fifo: bool = False  # the loop threads run SCHED_FIFO (spin then leaves a window each period)


class Rig:
    """The rig loop and its request handlers (one instance per process)."""

    def __init__(self, node: Node, settings: Settings, plant: RigBackend, opts: RigOptions) -> None:
        self.node = node
        self.s = settings
        self.plant = plant
        # the emulator's own controls (truth, scenario requests) exist only on the emulator
        self.emulator: VoiceCoilPlant | None = plant if isinstance(plant, VoiceCoilPlant) else None
        self.opts = opts
        self.lockstep = opts.mode == "lockstep"
        self.T = settings.rig.T
        self.u_max = settings.plant.u_max
        self.hardware = settings.rig.hardware or self.emulator is None
        self.epoch = int.from_bytes(os.urandom(4), "little") & 0x7FFFFFFF
        self.base_flags = (m.FLAG_LOCKSTEP if self.lockstep else 0) | (
            m.FLAG_HARDWARE if self.hardware else 0
        )
        rt = settings.runtime
        self.watchdog_ns = int(rt.watchdog_ms * 1e6)
        if self.lockstep:  # the plant is frozen while the rig waits: only a long silence is a fault
            self.watchdog_ns = max(self.watchdog_ns, LOCKSTEP_WATCHDOG_NS)
        self.truth_every = max(1, round(settings.rig.rate_hz / rt.truth_rate_hz))
        mx = rt.lockstep_max_rate_hz
        self.lockstep_period_s = 1.0 / mx if mx > 0 else 0.0
        self.status_every = max(1, round(settings.rig.rate_hz / rt.rig_status_rate_hz))
        # phases: the trace block goes out at k = block - 1 (mod block)
        self.truth_phase = self.truth_every // 2
        self.status_phase = 1 if self.status_every > 1 else 0
        # command slot: written by the zenoh callback, read by the loop (tuple assignment is atomic)
        self._slot: tuple[int, float] | None = None
        self._last_rx_ns = 0
        self.watchdog_ticks = max(1, round(rt.watchdog_ms * 1e-3 / self.T))
        # stalls longer than this pause the emulated time instead of being caught up (a catch-up
        # burst gives the controller no chance to answer, so it must stay below the watchdog)
        self.max_catchup_ns = max(int(self.T * 2e9), self.watchdog_ns // 2)
        self.stalls = 0
        self._reoffer = False  # lock-step: the guard asks the loop to offer the sample again
        self.selftest = ""
        self.affinity = opts.affinity  # what timing applied (updated when FifoSwitch switches)
        self.fifo_switch: FifoSwitch | None = None  # runtime.fifo_when = "late"
        self._fifo_asking = False  # a thread asks the controller whether it runs FIFO
        self._fifo_go = ""  # set (the late window's reason) once it does: the loop switches
        self._fifo_due = ""  # a window was late (its reason): keep asking until it does
        self.realtime_ok = True
        self._window: deque[tuple[int, int]] = deque(
            maxlen=max(2, round(WINDOW_S * rt.rig_status_rate_hz) + 1)
        )
        self._published_k = -1
        self._pub_ns = [0] * RING
        self._ops: deque[Callable[[], None]] = deque()
        self._latch_lock = threading.RLock()  # fault latch vs the tick's choice of u
        self.fault = ""  # latched fault reason ("" = none)
        self.fault_flag = 0
        self.armed = False
        self.controller_alive = False
        self.hist = LatencyHistogram()
        # counters
        self.ticks = self.on_time = self.held = self.late = self.stale = self.overruns = 0
        self.max_lag_ns = 0
        self._last_state = b""
        self._pending: m.RigState | None = None  # the last tick's sample, not yet housekept
        self._record: list[tuple[int, float, float, float, int]] = []
        self.done = threading.Event()
        self.t_first = self.t_last = 0.0  # wall time of the first / last tick (steps/s)
        keys = node.keys
        self._state_pub = node.publisher(keys.state, m.RigState, realtime=True)
        self._trace_pub = node.publisher(keys.rig_trace, m.RigTrace)
        self._trace: list[m.RigState] = []
        self.trace_block = rt.trace_block
        self._status_pub = node.publisher(keys.rig_status, m.RigStatus)
        self._truth_pub = node.publisher(keys.truth, m.RigTruth)
        # what the trace and truth subscribers missed is asked again here (runtime.history_s)
        self._trace_hist: History | None = None
        self._truth_hist: History | None = None
        n = capacity(rt.history_s, settings.rig.rate_hz / rt.trace_block)
        if n:
            self._trace_hist = History(n)
            serve_history(node, keys.rig_trace, self._trace_hist)
        n = capacity(rt.history_s, settings.rig.rate_hz / self.truth_every)
        if n and not self.hardware:
            self._truth_hist = History(n)
            serve_history(node, keys.truth, self._truth_hist)
        if self.lockstep:  # the loop thread blocks in the channel (see run_lockstep)
            self._cmd_sub = node.channel(keys.command)
        else:
            node.subscribe(keys.command, m.Command, self._on_command)
        node.watch_alive("controller", self._on_controller_alive)
        self.estimator_alive = False
        node.watch_alive("estimator", self._on_estimator_alive)
        node.serve(keys.request("rig", "scenario"), m.ScenarioRequest, self._req_scenario)
        node.serve(keys.request("rig", "estop"), m.Empty, self._req_estop)
        node.serve(keys.request("rig", "reset"), m.Empty, self._req_reset)
        node.serve(keys.request("rig", "status"), m.Empty, self._req_status)
        node.serve(keys.request("rig", "stats"), m.Empty, self._req_stats)

    # ------------------------------------------------------------------ safety
    def _latch(self, flag: int, reason: str, kind: str) -> int:
        """Latch the safe state (u = 0 until reset); return the last sample published without
        it: every later one has u = 0 (the tick decides u and publishes under the same lock)."""
        with self._latch_lock:
            if self.fault:
                return self._published_k
            self.fault = reason
            self.fault_flag = flag
            k = self._published_k
        self.node.event(kind, f"rig safe state: {reason}", severity="fault", k=k, reason=reason)
        return k

    def _on_controller_alive(self, alive: bool) -> None:
        self.controller_alive = alive
        if not alive and self.armed:
            self._latch(m.FLAG_WATCHDOG, "controller lost (liveliness)", "fault")
        if alive and self.lockstep and self._last_state:
            # a (re)joining controller needs the pending sample to answer
            self._state_pub.put(self._last_state)

    def _on_estimator_alive(self, alive: bool) -> None:
        self.estimator_alive = alive

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg: m.Command) -> None:
        """Real time: the Zenoh callback only fills the slot the next tick reads."""
        self._accept(msg, time.monotonic_ns())

    def _accept(self, msg: m.Command, t: int) -> bool:
        """Take a command into the slot; True if it answers the sample published last."""
        if msg.epoch != self.epoch:
            self.stale += 1
            return False
        pk = self._published_k
        slot = self._slot
        if msg.k > pk or (slot is not None and msg.k <= slot[0]):
            self.stale += 1  # a command for a sample not published yet, or a duplicate
            return False
        if pk - msg.k < RING:
            self.hist.add(t - self._pub_ns[msg.k & (RING - 1)])
        if msg.k < pk:
            self.late += 1
        self._slot = (msg.k, msg.u)
        self._last_rx_ns = t
        if not self.armed and not self.fault:
            self.armed = True
        return msg.k == pk

    # ------------------------------------------------------------------ the tick
    def _tick(self, k: int) -> None:
        """Measure y(k), choose u(k), publish rig/state k (the plant advances afterwards).

        Watchdog: the command applied at tick k answers sample ck; it is too old once
        ``k - 1 - ck`` exceeds the watchdog in samples (every tick counts, catch-up ones too) or,
        on a real rig, once the last command arrived longer ago than the watchdog.
        """
        ops = self._ops
        while ops:
            ops.popleft()()
        plant = self.plant
        y = plant.measure()
        flags = self.base_flags
        slot = self._slot
        if slot is None:
            u = 0.0
            flags |= m.FLAG_WAITING
            ck = -1
        else:
            ck, u = slot
            if ck == k - 1:
                self.on_time += 1
            else:
                self.held += 1
                flags |= m.FLAG_HOLD
                if self.armed and not self.lockstep and not self.fault:
                    self._check_watchdog(k, ck)
        # a latch lands wholly before this sample or after it (see _latch)
        with self._latch_lock:
            if self.fault:
                u = 0.0
                flags |= self.fault_flag
            if u > self.u_max:
                u = self.u_max
                flags |= m.FLAG_SATURATED
            elif u < -self.u_max:
                u = -self.u_max
                flags |= m.FLAG_SATURATED
            if plant.at_end_stop:
                flags |= m.FLAG_END_STOP
            t = k * self.T
            state = m.RigState(
                k=k, t=t, y=y, u=u, flags=flags, ck=ck, epoch=self.epoch, tw=time.time()
            )
            data = CODEC.encode(state)
            # the answer may come back before put() returns (the controller shares this CPU): the
            # sample must count as published before it is
            self._published_k = k
        self._pub_ns[k & (RING - 1)] = time.monotonic_ns()
        self._state_pub.put(data)
        self._last_state = data
        self._u = u
        self._pending = state
        self.ticks += 1
        if k == 0:
            self.t_first = time.perf_counter()
        self.t_last = time.perf_counter()

    def _housekeep(self) -> None:
        """Everything of a tick that is not the sample itself: trace, record, truth, status.

        Run once the sample's answer is in (or half a period has gone), never between the
        ``put()`` and the answer: on the loop CPU, Python work here would hold the CPU the
        controller needs to answer (the scheduler lets the running thread finish its slice)."""
        state = self._pending
        if state is None:
            return
        self._pending = None
        k = state.k
        trace = self._trace
        trace.append(state)
        if len(trace) >= self.trace_block:
            self._flush_trace()
        if self.opts.record is not None:
            self._record.append((k, state.t, state.y, state.u, state.flags))
        # at most one telemetry put per tick: truth, trace blocks and status on different ticks
        if not self.hardware and k % self.truth_every == self.truth_phase:
            self._publish_truth(k)
        if k % self.status_every == self.status_phase:
            self._publish_status()

    def _answered(self) -> bool:
        """True once the command answering the last published sample is in the slot."""
        slot = self._slot
        return slot is not None and slot[0] == self._published_k

    def _flush_trace(self) -> None:
        """Publish the trace block (from the housekeeping: the sample's answer is in) and keep
        it for the history queryable."""
        rows = self._trace
        if rows:
            data = CODEC.encode(m.RigTrace(rows=rows))
            self._trace_pub.put(data)
            self._trace = []
            if self._trace_hist is not None:
                self._trace_hist.add(self.epoch, rows[0].k, rows[-1].k, data)

    def _check_watchdog(self, k: int, ck: int) -> None:
        age = k - 1 - ck
        if age > self.watchdog_ticks:
            why = f"command {age} samples old > watchdog {self.s.runtime.watchdog_ms:g} ms"
        elif self.hardware and time.monotonic_ns() - self._last_rx_ns > self.watchdog_ns:
            why = f"no command for {self.s.runtime.watchdog_ms:g} ms (wall clock)"
        else:
            return
        self._latch(m.FLAG_WATCHDOG, why, "watchdog")

    def _advance_and_tick(self) -> None:
        """Lock-step: advance over the last sample, then run the next tick."""
        self.plant.advance(self._u)
        k = self._published_k + 1
        if self.opts.steps is not None and k >= self.opts.steps:
            self._housekeep()
            self._flush_trace()
            self._publish_status()
            self.done.set()
            return
        if self.lockstep_period_s:  # optional throttle (runtime.lockstep_max_rate_hz)
            wait = self.t_first + k * self.lockstep_period_s - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        self._tick(k)
        self._housekeep()

    # ------------------------------------------------------------------ telemetry
    def _publish_truth(self, k: int) -> None:
        if self.emulator is None:
            return
        tr = self.emulator.truth()
        msg = m.RigTruth(
            k=k,
            t=k * self.T,
            m=tr.m,
            b=tr.b,
            coulomb=tr.coulomb,
            coulomb_pos=tr.coulomb_pos,
            coulomb_neg=tr.coulomb_neg,
            K=tr.K,
            Tm=tr.Tm,
            position=tr.position,
            velocity=tr.velocity,
            disturbance=tr.disturbance,
            breakaway_pos=tr.breakaway_pos,
            breakaway_neg=tr.breakaway_neg,
        )
        data = CODEC.encode(msg)
        self._truth_pub.put(data)
        if self._truth_hist is not None:
            self._truth_hist.add(self.epoch, k, k, data)

    def status(self) -> m.RigStatus:
        k = self._published_k
        p50, p99, p999, mx, n = self.hist.summary_us()
        held = self.held
        return m.RigStatus(
            k=k,
            t=max(k, 0) * self.T,
            mode=self.opts.mode,
            rate_hz=self.s.rig.rate_hz,
            hardware=self.hardware,
            state="fault" if self.fault else ("running" if self.armed else "waiting"),
            fault=self.fault,
            epoch=self.epoch,
            ticks=self.ticks,
            on_time=self.on_time,
            held=held,
            late=self.late,
            missing=max(0, held - self.late),
            stale=self.stale,
            overruns=self.overruns,
            max_lag_us=self.max_lag_ns / 1e3,
            rtt_p50_us=p50,
            rtt_p99_us=p99,
            rtt_p999_us=p999,
            rtt_max_us=mx,
            rtt_n=n,
            controller_alive=self.controller_alive,
            malformed=self.node.malformed.total,
            affinity=self.affinity,
            ticks_10s=self.ticks - self._window[0][0] if self._window else 0,
            held_10s=held - self._window[0][1] if self._window else 0,
            stalls=self.stalls,
            selftest=self.selftest,
            realtime_ok=self.realtime_ok,
        )

    def _publish_status(self) -> None:
        self._window.append((self.ticks, self.held))
        if not self.lockstep and self.armed and len(self._window) == self._window.maxlen:
            self._judge_realtime()
        self._status_pub.put(CODEC.encode(self.status()))
        self.max_lag_ns = 0

    def _judge_realtime(self) -> None:
        """Say (once per change) when the host stops or starts holding the rate again."""
        t0, h0 = self._window[0]
        ticks, held = self.ticks - t0, self.held - h0
        ok = ticks <= 0 or held <= REALTIME_BAD * ticks
        if ok != self.realtime_ok:
            self.realtime_ok = ok
            share = 100.0 * held / max(1, ticks)
            if ok:
                self.node.event("realtime", f"real time held again ({share:.2f} % late over 10 s)")
            else:
                self.node.event(
                    "realtime",
                    f"host does not hold {self.s.rig.rate_hz:g} Hz: {share:.1f} % late commands "
                    "over 10 s (pin the loop, stop other work, or use lock-step; see README)",
                    severity="warning",
                    late_pct=share,
                )

    # ------------------------------------------------------------------ requests
    def _run_in_loop(self, fn: Callable[[], str]) -> str:
        """Run ``fn`` on the loop thread between two ticks; return its error ("" = ok)."""
        result: list[str] = []
        done = threading.Event()

        def job() -> None:
            try:
                result.append(fn())
            except ValueError as exc:
                result.append(str(exc))
            done.set()

        self._ops.append(job)
        if self.lockstep:
            self.node.wake(self.node.keys.command)  # the loop may be blocked waiting for a command
        if not done.wait(max(1.0, 50 * self.T)):
            return "rig loop did not pick the request up (is it running?)"
        return result[0]

    def _req_scenario(self, req: m.ScenarioRequest) -> m.Reply:
        plant = self.emulator
        if self.hardware or plant is None:
            return m.refuse(
                "scenario",
                "refused: rig.hardware is true (scenario controls are emulator-only)",
                code="state",
            )
        for name in ("m", "b", "coulomb", "coulomb_neg", "noise_sigma", "disturbance"):
            value = getattr(req, name)
            if value is not None and not math.isfinite(value):
                return m.refuse("scenario", f"{name} must be finite", code="invalid")
        if req.noise_kind not in (None, "none", "white", "ar1"):
            return m.refuse(
                "scenario",
                f"noise_kind must be none, white or ar1, got {req.noise_kind!r}",
                code="invalid",
            )

        def apply() -> str:
            if req.m is not None:
                plant.set_mass(req.m)
            if req.b is not None:
                plant.set_viscous(req.b)
            if req.coulomb is not None:
                plant.set_coulomb(req.coulomb, req.coulomb_neg)
            if req.noise_sigma is not None or req.noise_kind is not None:
                sigma = req.noise_sigma
                if sigma is None:
                    sigma = plant.current_params().noise_sigma
                plant.set_noise(sigma, req.noise_kind)  # type: ignore[arg-type]
            if req.disturbance is not None:
                plant.set_disturbance(req.disturbance)
            return ""

        err = self._run_in_loop(apply)
        if err:
            return m.refuse("scenario", err, code="invalid")
        changed = {k: v for k, v in msgspec_fields(req).items() if v is not None}
        self.node.event("config", "scenario changed", k=self._published_k, changes=changed)
        return m.ok("scenario", "applied", k=self._published_k, **changed)

    def _req_estop(self, _req: m.Empty) -> m.Reply:
        k = self._latch(m.FLAG_ESTOP, "e-stop request", "estop")
        return m.ok("estop", f"rig output forced to zero from sample {k + 1} until reset", k=k)

    def _req_reset(self, _req: m.Empty) -> m.Reply:
        prev = self.fault
        self.fault = ""
        self.fault_flag = 0
        self.armed = False
        self._slot = None  # never re-apply a command from before the fault
        if prev:
            self.node.event(
                "reset", f"rig fault cleared ({prev})", k=self._published_k, previous=prev
            )
        return m.ok("reset", f"cleared: {prev}" if prev else "no fault latched", previous=prev)

    def _req_status(self, _req: m.Empty) -> m.Reply:
        return m.ok("status", **CODEC.to_builtins(self.status()))

    def _req_stats(self, _req: m.Empty) -> m.Reply:
        """Return the status and restart the counters and the round-trip histogram."""
        st = self.status()
        self.hist = LatencyHistogram()
        self.ticks = self.on_time = self.held = self.late = self.stale = self.overruns = 0
        self.max_lag_ns = 0
        return m.ok("stats", "counters restarted", **CODEC.to_builtins(st))

    # ------------------------------------------------------------------ drivers
    def run_realtime(self) -> None:
        rt = self.s.runtime
        window = rt.fifo_window_us * 1e-6 if self.opts.fifo and self.opts.wait == "spin" else 0.0
        clock = DeadlineClock(self.T, rt.spin_us * 1e-6, self.opts.wait, window)
        period = clock.period_ns
        clock.start()
        k = 0
        steps = self.opts.steps
        stop = self.node.stop
        plant = self.plant
        max_catchup = self.max_catchup_ns
        lags: list[int] = []
        housekeep = self._housekeep
        answered = self._answered
        switch = self.fifo_switch
        while not stop.is_set() and (steps is None or k < steps):
            lag = clock.wait_until(clock.deadline(k), housekeep, answered)
            self.max_lag_ns = max(self.max_lag_ns, lag)
            if lag > period:
                self.overruns += 1
                if lag > max_catchup:  # pause emulated time: no burst the controller can't answer
                    skipped = lag // period
                    clock.t0_ns += skipped * period
                    self.stalls += 1
                    self.node.event(
                        "stall",
                        f"rig loop stalled {lag / 1e6:.1f} ms: emulated time paused",
                        severity="warning",
                        k=k,
                        lag_ms=lag / 1e6,
                    )
                    lag -= skipped * period
            self._tick(k)
            plant.advance(self._u)
            k += 1
            if switch is not None and not k & 255:
                if self._fifo_go:  # the controller runs FIFO: the rig may spin under it too
                    self._fifo_switched(*switch.apply(self._fifo_go), clock, k)
                    switch = None
                else:
                    # once a window was late, ask every 256 ticks (one question at a time)
                    # until the controller has switched: it decides on its own window
                    due = switch.late(self.ticks, self.held) or self._fifo_due
                    if due and not self._fifo_asking:
                        self._fifo_due = due
                        self._fifo_asking = True
                        threading.Thread(
                            target=self._ask_controller_fifo, args=(due,), daemon=True
                        ).start()
            if k <= SELFTEST_TICKS:
                lags.append(lag)
                if k == SELFTEST_TICKS:
                    self._report_selftest(lags, period)
        self._housekeep()
        self._flush_trace()
        self._publish_status()

    def _ask_controller_fifo(self, why: str) -> None:
        """Off the loop: ask the controller (``controller/request/status``) whether it already
        runs SCHED_FIFO; only then may the rig spin under FIFO (see timing.FifoSwitch). A
        controller that does not (yet) will switch on its own when late: the next late window
        asks again."""
        try:
            key = self.node.keys.request("controller", "status")
            timeout = self.s.runtime.request_timeout_s
            for r in self.node.session.get(key, timeout=timeout):
                if r.ok is None:
                    continue
                reply = CODEC.decode(r.ok.payload.to_bytes(), m.Reply)
                if reply.ok and reply.data.get("fifo") is True:
                    self._fifo_go = why
        except (zenoh.ZError, m.MalformedPayloadError) as exc:
            log.debug("cannot ask the controller about SCHED_FIFO: %s", exc)
        finally:
            self._fifo_asking = False

    def _fifo_switched(self, ok: bool, msg: str, clock: DeadlineClock, k: int) -> None:
        """FifoSwitch decided (runtime.fifo_when = "late"): spinning under FIFO leaves normal
        tasks their window from now on; the event and rig/status say what happened."""
        if ok and self.opts.wait == "spin":
            clock.window_ns = round(self.s.runtime.fifo_window_us * 1e3)
        if self.fifo_switch is not None:
            self.affinity = self.fifo_switch.report.describe()
        self.node.event("realtime", f"rig loop: {msg}", severity="warning", k=k)

    def _report_selftest(self, lags: list[int], period: int) -> None:
        """Judge the host from the first ticks' wake-up lag (before or while the loop arms)."""
        lags.sort()
        p99 = lags[int(0.99 * (len(lags) - 1))]
        over = sum(1 for lag in lags if lag > period // 2) / len(lags)
        verdict = "ok" if over <= REALTIME_BAD and p99 <= period // 2 else "poor"
        self.selftest = (
            f"{verdict}: wake-up lag p99 {p99 / 1e3:.0f} us, {100 * over:.1f} % of "
            f"{len(lags)} ticks more than half a period late ({self.opts.wait} wait)"
        )
        if verdict == "ok":
            log.info("real-time self-test %s", self.selftest)
        else:
            self.node.event(
                "realtime",
                f"real-time self-test {self.selftest}: this host may not hold "
                f"{self.s.rig.rate_hz:g} Hz (see README: Real time)",
                severity="warning",
            )

    def run_lockstep(self) -> None:
        """Wait for the controller (and, with adaptation, up to 10 s for the estimator so that it
        sees sample 0), publish sample 0, then run each step as soon as its command arrives.

        The loop blocks in the command channel; a helper thread wakes it when the controller has
        been silent for the lock-step watchdog (the pending sample is then offered again and, once
        armed, the fault latched)."""
        stop = self.node.stop
        # only with adaptation does the estimator take part in the deterministic loop
        want_est = bool(self.s.estimators) and self.s.compensation.adaptive
        est_deadline = time.monotonic() + 10.0
        while not stop.is_set():
            est_ok = not want_est or self.estimator_alive or time.monotonic() > est_deadline
            if self.controller_alive and est_ok:
                break
            stop.wait(0.01)
            self._drain_ops()
        if stop.is_set():
            return
        guard = threading.Thread(target=self._lockstep_guard, name="lockstep-guard", daemon=True)
        guard.start()
        recv = self._cmd_sub.handler.recv
        decode = self.node.decode_sample
        self._tick(0)
        self._housekeep()
        while not stop.is_set() and not self.done.is_set():
            try:
                sample = recv()
            except zenoh.ZError:  # channel closed: shutting down
                break
            msg = decode(sample, m.Command)
            if msg is None:  # a wake-up: requests to run, stop, or the guard's re-offer
                self._drain_ops()
                if self._reoffer:
                    self._reoffer = False
                    if self.armed:
                        wd_ms = self.watchdog_ns / 1e6
                        self._latch(m.FLAG_WATCHDOG, f"no command for {wd_ms:g} ms", "watchdog")
                    self._state_pub.put(self._last_state)
                continue
            if self._accept(msg, time.monotonic_ns()) and not self.done.is_set():
                self._advance_and_tick()
        self._housekeep()
        self._flush_trace()
        self._publish_status()

    def _lockstep_guard(self) -> None:
        stop, key = self.node.stop, self.node.keys.command
        last_k, last_change = -1, time.monotonic_ns()
        period_s = self.s.runtime.watchdog_ms / 4e3
        while not stop.wait(period_s) and not self.done.is_set():
            k, now = self._published_k, time.monotonic_ns()
            if k != last_k:
                last_k, last_change = k, now
            elif now - last_change > self.watchdog_ns:
                self._reoffer = True
                self.node.wake(key)
                last_change = now
        self.node.wake(key)  # let the loop see stop / done

    def _drain_ops(self) -> None:
        while self._ops:
            self._ops.popleft()()

    def write_record(self) -> None:
        if self.opts.record is None:
            return
        path = self.opts.record
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w") as fh:
            fh.write("k,t,y,u,flags\n")
            for k, t, y, u, flags in self._record:
                fh.write(f"{k},{t!r},{y!r},{u!r},{flags}\n")


def msgspec_fields(msg: m.Msg) -> dict[str, object]:
    return {k: v for k, v in CODEC.to_builtins(msg).items() if k != "v"}


def scenario_steps(settings: Settings, scenario: Scenario) -> int:
    """Number of samples a run of ``scenario`` lasts (the rule ``vcmrig simulate`` uses)."""
    return run_length(build.scenario_settings(settings, scenario), scenario)


def main(
    settings: Settings,
    *,
    zenoh_mode: Literal["peer", "client"] | None = None,
    connect: Sequence[str] = (),
    scenario: Scenario | None = None,
    steps: int | None = None,
    record: Path | None = None,
) -> int:
    """Run the rig emulator until SIGINT/SIGTERM (or ``steps`` samples)."""
    setup_logging("rig")
    if scenario is not None:
        settings = build.scenario_settings(settings, scenario)
        if steps is None:
            steps = scenario_steps(settings, scenario)
    mode = settings.rig.mode
    report = setup_process("rig", settings.runtime, realtime=mode == "realtime")
    plan = plan_session(settings, "rig", mode=zenoh_mode, connect=connect)
    if settings.rig.backend == EMULATOR:
        plant: RigBackend = build.build_plant(settings, scenario=scenario)
    else:
        plant = load_backend(settings.rig.backend, settings)
    keys = Keys(settings.rig.id)
    with open_session(settings, plan) as session:
        node = Node(session, keys, "rig", settings.runtime.malformed_log_interval_s)
        node.install_signal_handlers()
        opts = RigOptions(
            mode=mode,
            steps=steps,
            record=record,
            affinity=report.describe(),
            wait=report.wait,
            fifo=report.fifo,
        )
        rig = Rig(node, settings, plant, opts)
        rt = settings.runtime
        if mode == "realtime" and rt.realtime_priority > 0 and rt.fifo_when == "late":
            rig.fifo_switch = FifoSwitch(report, rt.realtime_priority)
        node.announce()
        report.repin()
        log.info("rig %s: %s, %g Hz, %s", keys.rig_id, mode, settings.rig.rate_hz, plan.describe())
        log.info("timing: %s", report.describe())
        ready_line("rig", rig=keys.rig_id, mode=mode, rate_hz=settings.rig.rate_hz, pid=os.getpid())
        try:
            if mode == "lockstep":
                # the loop blocks in a channel: keep the main thread free for signal handlers
                loop = threading.Thread(target=rig.run_lockstep, name="lockstep", daemon=True)
                loop.start()
                while loop.is_alive() and not node.stop.wait(0.05):
                    pass
                node.wake(keys.command)
                loop.join(5.0)
            else:
                rig.run_realtime()
        finally:
            rig.write_record()
            st = rig.status()
            span = rig.t_last - rig.t_first
            stats = CODEC.to_builtins(st)
            stats["steps_per_s"] = (st.k / span) if span > 0 else 0.0
            print("STATS " + json.dumps(stats), flush=True)
            log.info(
                "rig stopped at k=%d: on_time=%d held=%d late=%d missing=%d rtt p50=%.0fus "
                "p99=%.0fus max=%.0fus",
                st.k, st.on_time, st.held, st.late, st.missing, st.rtt_p50_us, st.rtt_p99_us,
                st.rtt_max_us,
            )  # fmt: skip
            node.close()
    return 0
