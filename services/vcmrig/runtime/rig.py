"""``vcmrig rig``: the rig emulator process (VoiceCoilPlant behind the rig/state + command keys).

Real-time mode: the rig owns the sample clock (absolute deadlines ``t0 + k T``). At tick k it
measures y(k), applies the controller command for sample k-1 if it has arrived (else holds the last
one and counts it), publishes ``rig/state`` for k, then advances the plant over [t_k, t_k+1).
Missed ticks (VM stalls) are caught up so that k stays tied to the wall clock.

Lock-step mode: tick k+1 runs (in the command callback) as soon as the command for sample k
arrives, so the run is as fast as the loop allows and deterministic.

Safety: once armed by the first command, no command for ``runtime.watchdog_ms`` or the loss of the
controller's liveliness token latches a fault: output zero until a ``reset`` request.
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

from vcmrig import build
from vcmrig.core.plant import VoiceCoilPlant
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC
from vcmrig.runtime.node import Node, ready_line, setup_logging
from vcmrig.runtime.session import open_session, plan_session
from vcmrig.runtime.stats import LatencyHistogram
from vcmrig.runtime.timing import DeadlineClock, setup_process
from vcmrig.scenario import Scenario
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.runtime.rig")
RING = 4096  # publish times kept for round-trip measurement (power of 2)
LOCKSTEP_WATCHDOG_NS = 2_000_000_000
MAX_CATCHUP_NS = 100_000_000  # longer stalls re-base the sample clock instead of catching up


@dataclass(frozen=True)
class RigOptions:
    mode: str = "realtime"  # realtime | lockstep
    steps: int | None = None  # stop after this many samples (None = run until stopped)
    record: Path | None = None  # write every published sample as CSV at exit
    affinity: str = ""  # what timing.setup_process applied


class Rig:
    """The rig loop and its request handlers (one instance per process)."""

    def __init__(
        self, node: Node, settings: Settings, plant: VoiceCoilPlant, opts: RigOptions
    ) -> None:
        self.node = node
        self.s = settings
        self.plant = plant
        self.opts = opts
        self.lockstep = opts.mode == "lockstep"
        self.T = settings.rig.T
        self.u_max = settings.plant.u_max
        self.hardware = settings.rig.hardware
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
        # command slot: written by the zenoh callback, read by the loop (tuple assignment is atomic)
        self._slot: tuple[int, float] | None = None
        self._last_rx_ns = 0
        self._rx_count = self._rx_seen = self._silent = 0
        self.watchdog_ticks = max(1, round(rt.watchdog_ms * 1e-3 / self.T))
        self._published_k = -1
        self._pub_ns = [0] * RING
        self._ops: deque[Callable[[], None]] = deque()
        self._lock = threading.Lock()  # lock-step: serialises ticks run from callbacks
        self.fault = ""  # latched fault reason ("" = none)
        self.fault_flag = 0
        self.armed = False
        self.controller_alive = False
        self.hist = LatencyHistogram()
        # counters
        self.ticks = self.on_time = self.held = self.late = self.stale = self.overruns = 0
        self.max_lag_ns = 0
        self._last_state = b""
        self._record: list[tuple[int, float, float, float, int]] = []
        self.done = threading.Event()
        self.t_first = self.t_last = 0.0  # wall time of the first / last tick (steps/s)
        keys = node.keys
        self._state_pub = node.publisher(keys.state, m.RigState, realtime=True)
        self._status_pub = node.publisher(keys.rig_status, m.RigStatus)
        self._truth_pub = node.publisher(keys.truth, m.RigTruth)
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
    def _latch(self, flag: int, reason: str, kind: str) -> None:
        if self.fault:
            return
        self.fault = reason
        self.fault_flag = flag
        k = self._published_k
        self.node.event(kind, f"rig safe state: {reason}", severity="fault", k=k, reason=reason)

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
        t = time.monotonic_ns()
        if msg.epoch != self.epoch:
            self.stale += 1
            return
        pk = self._published_k
        slot = self._slot
        if msg.k > pk or (slot is not None and msg.k <= slot[0]):
            self.stale += 1  # a command for a sample not published yet, or a duplicate
            return
        if pk - msg.k < RING:
            self.hist.add(t - self._pub_ns[msg.k & (RING - 1)])
        if msg.k < pk:
            self.late += 1
        self._slot = (msg.k, msg.u)
        self._last_rx_ns = t
        self._rx_count += 1
        if not self.armed and not self.fault:
            self.armed = True
        if self.lockstep and msg.k == pk:
            with self._lock:
                if self._published_k == msg.k and not self.done.is_set():
                    self._advance_and_tick()

    # ------------------------------------------------------------------ the tick
    def _tick(self, k: int, catching_up: bool = False) -> None:
        """Measure y(k), choose u(k), publish rig/state k (the plant advances afterwards).

        Watchdog (real time): the ticks without any new command are counted, except catch-up
        ticks after a stall of the rig itself (the controller had no chance to answer those).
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
            rx = self._rx_count
            if rx != self._rx_seen:
                self._rx_seen = rx
                self._silent = 0
            elif not catching_up:
                self._silent += 1
            if self._silent > self.watchdog_ticks and self.armed and not self.lockstep:
                self._latch(
                    m.FLAG_WATCHDOG, f"no command for {self.s.runtime.watchdog_ms:g} ms", "watchdog"
                )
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
        data = CODEC.encode(
            m.RigState(k=k, t=t, y=y, u=u, flags=flags, ck=ck, epoch=self.epoch, tw=time.time())
        )
        self._pub_ns[k & (RING - 1)] = time.monotonic_ns()
        self._state_pub.put(data)
        self._published_k = k
        self._last_state = data
        self._u = u
        self.ticks += 1
        if k == 0:
            self.t_first = time.perf_counter()
        self.t_last = time.perf_counter()
        if self.opts.record is not None:
            self._record.append((k, t, y, u, flags))
        if not self.hardware and k % self.truth_every == 0:
            self._publish_truth(k)
        if k % self.status_every == 0:
            self._publish_status()

    def _advance_and_tick(self) -> None:
        """Lock-step: advance over the last sample, then run the next tick (lock held)."""
        self.plant.advance(self._u)
        k = self._published_k + 1
        if self.opts.steps is not None and k >= self.opts.steps:
            self._publish_status()
            self.done.set()
            return
        if self.lockstep_period_s:  # optional throttle (runtime.lockstep_max_rate_hz)
            wait = self.t_first + k * self.lockstep_period_s - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        self._tick(k)

    # ------------------------------------------------------------------ telemetry
    def _publish_truth(self, k: int) -> None:
        tr = self.plant.truth()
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
        self._truth_pub.put(CODEC.encode(msg))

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
            affinity=self.opts.affinity,
        )

    def _publish_status(self) -> None:
        self._status_pub.put(CODEC.encode(self.status()))
        self.max_lag_ns = 0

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
        if not done.wait(max(1.0, 50 * self.T)):
            return "rig loop did not pick the request up (is it running?)"
        return result[0]

    def _req_scenario(self, req: m.ScenarioRequest) -> m.Reply:
        if self.hardware:
            return m.refuse(
                "scenario", "refused: rig.hardware is true (scenario controls are emulator-only)"
            )
        for name in ("m", "b", "coulomb", "coulomb_neg", "noise_sigma", "disturbance"):
            value = getattr(req, name)
            if value is not None and not math.isfinite(value):
                return m.refuse("scenario", f"{name} must be finite")
        if req.noise_kind not in (None, "none", "white", "ar1"):
            return m.refuse(
                "scenario", f"noise_kind must be none, white or ar1, got {req.noise_kind!r}"
            )
        plant = self.plant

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
            return m.refuse("scenario", err)
        changed = {k: v for k, v in msgspec_fields(req).items() if v is not None}
        self.node.event("config", "scenario changed", k=self._published_k, data=changed)
        return m.ok("scenario", "applied", k=self._published_k, **changed)

    def _req_estop(self, _req: m.Empty) -> m.Reply:
        self._latch(m.FLAG_ESTOP, "e-stop request", "estop")
        return m.ok("estop", "rig output forced to zero until reset", k=self._published_k)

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
        clock = DeadlineClock(self.T, self.s.runtime.spin_us * 1e-6)
        period = clock.period_ns
        clock.start()
        k = 0
        steps = self.opts.steps
        stop = self.node.stop
        plant = self.plant
        max_catchup = max(MAX_CATCHUP_NS, 50 * period)
        while not stop.is_set() and (steps is None or k < steps):
            lag = clock.wait_until(clock.deadline(k))
            self.max_lag_ns = max(self.max_lag_ns, lag)
            if lag > period:
                self.overruns += 1
                if lag > max_catchup:  # a long host stall: do not burst thousands of samples
                    skipped = lag // period
                    clock.t0_ns += skipped * period
                    self.node.event(
                        "stall",
                        f"rig loop stalled {lag / 1e6:.1f} ms: sample clock re-based",
                        severity="warning",
                        k=k,
                        lag_ms=lag / 1e6,
                    )
                    lag -= skipped * period
            self._tick(k, lag > period)
            plant.advance(self._u)
            k += 1
        self._publish_status()

    def run_lockstep(self) -> None:
        """Wait for the controller (and, with adaptation, up to 10 s for the estimator so that it
        sees sample 0), publish sample 0, then let command callbacks drive the ticks."""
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
        with self._lock:
            self._tick(0)
        last_k, last_change = -1, time.monotonic_ns()
        period_s = self.s.runtime.watchdog_ms / 4e3
        while not stop.is_set() and not self.done.is_set():
            self.done.wait(period_s)
            with self._lock:
                self._drain_ops()
                k, now = self._published_k, time.monotonic_ns()
                if k != last_k:
                    last_k, last_change = k, now
                elif now - last_change > self.watchdog_ns and self._last_state:
                    if self.armed:
                        wd_ms = self.watchdog_ns / 1e6
                        self._latch(m.FLAG_WATCHDOG, f"no command for {wd_ms:g} ms", "watchdog")
                    self._state_pub.put(self._last_state)  # re-offer the pending sample
                    last_change = now
        self._publish_status()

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
    """Number of samples ``vcmrig simulate`` runs for ``scenario`` (same rule)."""
    from vcmrig.simulate import plan_moves

    s = build.scenario_settings(settings, scenario)
    T = s.rig.T
    if scenario.scenario.duration:
        return round(scenario.scenario.duration / T)
    plan = plan_moves(s, scenario)
    return plan[-1].k_end + round(0.1 / T) if plan else round(0.5 / T)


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
    plant = build.build_plant(settings, scenario=scenario)
    keys = Keys(settings.rig.id)
    with open_session(settings, plan) as session:
        node = Node(session, keys, "rig", settings.runtime.malformed_log_interval_s)
        node.install_signal_handlers()
        opts = RigOptions(mode=mode, steps=steps, record=record, affinity=report.describe())
        rig = Rig(node, settings, plant, opts)
        node.announce()
        report.repin()
        log.info("rig %s: %s, %g Hz, %s", keys.rig_id, mode, settings.rig.rate_hz, plan.describe())
        log.info("timing: %s", report.describe())
        ready_line("rig", rig=keys.rig_id, mode=mode, rate_hz=settings.rig.rate_hz, pid=os.getpid())
        try:
            if mode == "lockstep":
                rig.run_lockstep()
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
