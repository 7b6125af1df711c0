"""``vcmrig controller``: the real-time controller process (ServoController behind Zenoh).

Each ``rig/state`` k is answered at once with ``controller/command`` {k, u} by one loop thread that
blocks in a FIFO channel of ``rig/state`` (no Zenoh callback has to win the GIL per sample; the
process shares the loop CPU with the rig, which yields it while it spins). The command goes out
before anything else is done for the sample: then its status row joins the ``controller/trace``
block (every ``runtime.trace_block`` samples), ``controller/status`` follows every
``runtime.status_decimation`` samples and servo events go to ``events``. Requests (move, abort,
estop, reset, gains, compensation, profile, status) are queryables; everything touching the servo
holds one lock.

Estimator parameters reach the feedforward only through the servo's plausibility guard, and the
controller never waits for the estimator -- except in lock-step mode with adaptation on, where, to
stay deterministic, the parameters computed from samples up to j (``(j+1) % N == 0``,
``N = rate_hz / params_rate_hz``) are applied before step ``j + 1 + runtime.lockstep_params_delay``
exactly as ``vcmrig simulate`` does (waiting at most 0.5 s for them while the estimator is alive).
Estimator lost or stale -> the last valid parameters stay in use and the status says degraded.
"""

from __future__ import annotations

import logging
import math
import os
import secrets
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import zenoh

from vcmrig import build
from vcmrig.core.control import PIDGains
from vcmrig.core.lifecycle import MoveIds
from vcmrig.core.openloop import OpenLoopRamp
from vcmrig.core.servo import (
    ESTOP,
    FAULT,
    MoveDecision,
    PlannedMove,
    ServoController,
    ServoOutput,
)
from vcmrig.core.sim import offerable
from vcmrig.runtime import messages as m
from vcmrig.runtime.history import History, capacity, serve_history
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC
from vcmrig.runtime.node import HANDLER_ERRORS, Node, ready_line, setup_logging
from vcmrig.runtime.session import open_session, plan_session
from vcmrig.runtime.timing import FifoSwitch, setup_process
from vcmrig.scenario import Scenario
from vcmrig.schedule import scheduled_moves
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.runtime.controller")
PROFILES = ("cubic", "quintic", "trapezoid", "scurve")
MOVE_PROFILES = (*PROFILES, "excitation")  # "excitation": vcmrig.core.excitation via MoveRequest
PARAMS_WAIT_S = 0.5
RIG_SILENT_S = 0.5


def move_id_prefix(rig_id: str, boot: str) -> str:
    """``<rig>-<boot>-``: what every move id of this controller process starts with."""
    return f"{rig_id}-{boot}-"


@dataclass(frozen=True)
class PlannedRequest:
    k: int
    request: Any  # core MoveRequest


_NOYIELD = os.environ.get("X_NOYIELD") == "1"


class Controller:
    """State callback, params handling and request handlers of the controller process."""

    def __init__(
        self, node: Node, settings: Settings, planned: Sequence[PlannedRequest] = ()
    ) -> None:
        self.node = node
        self.s = settings
        self.T = settings.rig.T
        rt = settings.runtime
        self.decimation = rt.status_decimation
        self.params_every = max(1, round(settings.rig.rate_hz / rt.params_rate_hz))
        self.params_delay = rt.lockstep_params_delay
        self.kakf = settings.plant.ka * settings.plant.kf
        self.source = settings.compensation_source()
        self.stale_s = max(0.5, 10.0 / rt.params_rate_hz)
        self.profile_kind: str = settings.profile.kind
        self.profile_duration = settings.profile.duration
        self.adaptive = settings.compensation.adaptive
        self.min_updates = settings.compensation.min_updates
        self._lock = threading.RLock()
        self._params_cv = threading.Condition()
        # the one move-id allocator, for every servo of this process (rig runs restart the servo,
        # not the numbering): <rig>-<boot>-m<n>. The boot id (40 random bits) differs per
        # process, so a restarted controller, or another rig's, never hands out an id already
        # stored (the recorder and the API take ids as they come)
        self.boot = secrets.token_hex(5)
        self.ids = MoveIds(move_id_prefix(node.keys.rig_id, self.boot))
        # lock-step: every estimator's sets by (name, k), so that a switch of the compensation
        # source finds the new source's sets already received (none is waited for in vain)
        self._params_by_k: dict[tuple[str, int], m.EstimatorParams] = {}
        self._params_new: m.EstimatorParams | None = None
        self.params_in_use_from = ""
        self.params_k = -1
        self.params_accepted = self.params_rejected = 0
        self._last_params_t = 0.0
        self.servo: ServoController | None = None
        self.epoch: int | None = None
        self.last_k = -1
        self._last_cmd = b""
        self._last_state_t = 0.0
        self.rig_flags = 0
        self.answered = self.held_seen = 0  # samples answered, of which the rig flagged held
        self.fifo = False  # its threads run SCHED_FIFO (status: the rig switches only after it)
        self.rig_alive = False
        self.estimator_alive = False
        self.degraded = bool(self.source)
        self.fault = ""
        self.rig_safe_reason = ""
        self.lockstep = False
        self._planned = sorted(planned, key=lambda p: p.k)
        self._gains: PIDGains | None = None
        self._comp: dict[str, bool] = {}
        keys = node.keys
        self._cmd_pub = node.publisher(keys.command, m.Command, realtime=True)
        self._status_pub = node.publisher(keys.controller_status, m.ControllerStatus)
        self._trace_pub = node.publisher(keys.controller_trace, m.ControllerTrace)
        self._trace: list[m.ControllerStatus] = []
        self.trace_block = rt.trace_block
        # what the trace subscribers missed is asked again here (runtime.history_s)
        self._trace_hist: History | None = None
        n = capacity(rt.history_s, settings.rig.rate_hz / rt.trace_block)
        if n:
            self._trace_hist = History(n)
            serve_history(node, keys.controller_trace, self._trace_hist)
        self._outbox: deque[tuple[str, str, m.Severity, int, dict[str, Any]]] = deque()
        self._outbox_ready = threading.Event()
        # per move: [samples, samples with a held command, largest command age]
        self._move_loop: dict[str, list[int]] = {}
        self._state_sub = node.channel(keys.state)
        # every estimator's stream; only the current source is used (switchable at run time)
        self.sources_seen: set[str] = {e.name for e in settings.estimators}
        node.subscribe(keys.params_all, m.EstimatorParams, self._on_params)
        node.watch_alive("estimator", self._on_estimator_alive)
        node.watch_alive("rig", self._on_rig_alive)
        req = keys.request
        node.serve(req("controller", "move"), m.MoveRequest, self._req_move)
        node.serve(req("controller", "openloop"), m.OpenLoopRequest, self._req_openloop)
        node.serve(req("controller", "abort"), m.AbortRequest, self._req_abort)
        node.serve(req("controller", "estop"), m.Empty, self._req_estop)
        node.serve(req("controller", "reset"), m.Empty, self._req_reset)
        node.serve(req("controller", "gains"), m.GainsRequest, self._req_gains)
        node.serve(req("controller", "compensation"), m.CompensationRequest, self._req_comp)
        node.serve(req("controller", "profile"), m.ProfileRequest, self._req_profile)
        node.serve(req("controller", "status"), m.Empty, self._req_status)

    # ------------------------------------------------------------------ servo lifecycle
    def _new_servo(self, k: int, y: float) -> ServoController:
        """A fresh servo for a (new) rig run: exactly simulate's at k = 0, else bumpless at y."""
        if k == 0:
            servo = build.build_servo(self.s, ids=self.ids)
        else:
            servo = ServoController(
                build.servo_config(self.s), self.T, initial_position=y, ids=self.ids
            )
        if self._gains is not None:
            servo.set_gains(self._gains)
        if self._comp:
            servo.set_compensation(**self._comp)
        self.fault = ""
        self.rig_safe_reason = ""
        return servo

    # ------------------------------------------------------------------ the loop
    def run(self) -> None:
        """The loop thread: answer every rig/state until the node stops (see :meth:`stop`)."""
        recv = self._state_sub.handler.recv
        decode = self.node.decode_sample
        stop = self.node.stop
        on_state = self._on_state
        while not stop.is_set():
            try:
                sample = recv()
            except zenoh.ZError:  # channel closed: shutting down
                return
            st = decode(sample, m.RigState)
            if st is not None:
                try:
                    on_state(st)
                except HANDLER_ERRORS as exc:  # a sample the servo cannot use: count, go on
                    self.node.malformed.count(self.node.keys.state, exc)

    def run_noop(self) -> None:
        """The transport and timing floor: answer every rig/state with u = 0, nothing else."""
        recv = self._state_sub.handler.recv
        decode = self.node.decode_sample
        stop = self.node.stop
        put = self._cmd_pub.put
        encode = CODEC.encode
        while not stop.is_set():
            try:
                sample = recv()
            except zenoh.ZError:
                return
            st = decode(sample, m.RigState)
            if st is not None:
                put(encode(m.Command(k=st.k, u=0.0, epoch=st.epoch)))
                self.last_k = st.k

    def wake(self) -> None:
        """Let the loop thread see the stop flag."""
        self.node.wake(self.node.keys.state)

    def _on_state(self, st: m.RigState) -> None:
        with self._lock:
            servo = self.servo
            if servo is None or st.epoch != self.epoch:
                if self.epoch is not None:
                    self._flush_trace(self.epoch)  # the old run's rows, with the old epoch
                    self.node.event("rig_restart", "new rig run: controller state reset", k=st.k)
                servo = self.servo = self._new_servo(st.k, st.y)
                self.epoch = st.epoch
                self.last_k = -1
            k = st.k
            if k <= self.last_k:
                if k == self.last_k and self._last_cmd:
                    self._cmd_pub.put(self._last_cmd)  # the rig re-offered the sample
                return
            self._last_state_t = time.monotonic()
            self.rig_flags = st.flags
            self.answered += 1
            if st.flags & m.FLAG_HOLD:
                self.held_seen += 1
            self.lockstep = bool(st.flags & m.FLAG_LOCKSTEP)
            self._apply_params(servo, k)  # before the planned moves, as vcmrig simulate does
            planned = self._planned
            while planned and planned[0].k <= k:
                dec = servo.request_move(planned.pop(0).request, k)
                if not dec.accepted:
                    log.warning("planned move refused at k=%d: %s", k, dec.reason)
            if st.flags & m.FLAG_SAFE and servo.state not in (FAULT, ESTOP):
                why = m.flag_names(st.flags & m.FLAG_SAFE)
                self.rig_safe_reason = "rig in safe state (" + ",".join(why) + ")"
                servo.estop(k, reason=self.rig_safe_reason)
            out = servo.step(k, st.y)
            cmd = CODEC.encode(m.Command(k=k, u=out.u, epoch=st.epoch))
            self._cmd_pub.put(cmd)  # first: everything below is off the loop's critical path
            # hand the CPU to Zenoh's tx thread now: on the loop CPU it would otherwise wait for
            # the rest of this step (EEVDF lets the running thread finish its slice)
            if not _NOYIELD:
                os.sched_yield()
            self.last_k = k
            self._last_cmd = cmd
            self._record_status(servo, k, st, out)
            if out.events:
                self._publish_events(out)

    def _record_status(
        self, servo: ServoController, k: int, st: m.RigState, out: ServoOutput
    ) -> None:
        """After the command went out: this sample's status row into the trace block (published
        every ``runtime.trace_block`` samples), and ``controller/status`` every
        ``runtime.status_decimation`` samples."""
        age = max(0, k - 1 - st.ck) if st.ck >= 0 else 0
        msg = self._status_row(servo, k, st.y, out, age)
        if out.move_id:
            q = self._move_loop.get(out.move_id)
            if q is None:
                q = self._move_loop[out.move_id] = [0, 0, 0]
            q[0] += 1
            if age:
                q[1] += 1
                q[2] = max(q[2], age)
        self._trace.append(msg)
        if len(self._trace) >= self.trace_block:
            self._flush_trace(st.epoch)
        if k % self.decimation == 0:
            self._status_pub.put(CODEC.encode(msg))

    def _flush_trace(self, epoch: int) -> None:
        """Publish the trace block (after the command put) and keep it for the history
        queryable."""
        rows = self._trace
        if rows:
            data = CODEC.encode(m.ControllerTrace(epoch=epoch, rows=rows))
            self._trace_pub.put(data)
            self._trace = []
            if self._trace_hist is not None:
                self._trace_hist.add(epoch, rows[0].k, rows[-1].k, data)

    def _status_row(
        self, servo: ServoController, k: int, y: float, out: ServoOutput, command_age: int
    ) -> m.ControllerStatus:
        p = servo.params_in_use
        ff = out.u_ff_inertia + out.u_ff_viscous + out.u_ff_coulomb
        msg = m.ControllerStatus(
            k=k,
            t=k * self.T,
            y=y,
            r=out.r,
            v_ref=out.v_ref,
            a_ref=out.a_ref,
            error=out.error,
            u=out.u,
            u_pid=out.u_pid,
            u_p=out.u_p,
            u_i=out.u_i,
            u_d=out.u_d,
            u_ff=ff,
            u_ff_inertia=out.u_ff_inertia,
            u_ff_viscous=out.u_ff_viscous,
            u_ff_coulomb=out.u_ff_coulomb,
            saturated=out.saturated,
            move_id=out.move_id or "",
            state=out.state,
            fault=self.rig_safe_reason or self.fault,
            degraded=self.degraded,
            K=p.K,
            Tm=p.Tm,
            coulomb_volts=p.coulomb_volts,
            params_source=self.params_in_use_from,
            command_age=command_age,
        )
        return msg

    def _publish_events(self, out: ServoOutput) -> None:
        self._publish_event_list(out.events)

    def _publish_event_list(self, events: Sequence[Mapping[str, Any]]) -> None:
        """Queue the servo's events (dicts with ``type`` and ``k``) as wire events (their
        structs in :data:`messages.Event`), for the main thread to publish."""
        for ev in events:
            kind = str(ev.get("type", "event"))
            kv = ev.get("k")
            k = -1 if kv is None else int(kv)
            data = {key: val for key, val in ev.items() if key not in ("type", "k")}
            if kind == "reset":  # the servo names the state it left "from"
                data["previous"] = str(data.pop("from", ""))
            severity: m.Severity = "info"
            message = str(ev.get("reason", "")) or kind
            if kind in ("fault", "estop"):
                severity = "fault"
                if kind == "estop" and self.rig_safe_reason:
                    message = self.rig_safe_reason
                self.fault = message
            elif kind == "reset":
                self.fault = ""
                self.rig_safe_reason = ""
            if kind == "move_done":
                message = "settled" if ev.get("settled") else "not settled (timeout)"
            if kind in ("move_done", "move_aborted"):
                data.update(self._loop_quality(str(ev.get("move_id") or "")))
            # published (and logged) by the main thread: off the loop thread's path
            self._outbox.append((kind, message, severity, k, data))
        self._outbox_ready.set()

    def _loop_quality(self, move_id: str) -> dict[str, int]:
        """How well the loop was served during a move that just ended: ``loop_samples`` (its
        samples), ``late_samples`` (samples after which the rig applied a held command: this
        controller's answer came late or not at all) and ``max_command_age`` (the oldest
        command applied, in samples; 0 = every command on time). Metrics of a move with late
        samples describe the host as much as the servo."""
        q = self._move_loop.pop(move_id, None) or [0, 0, 0]
        if len(self._move_loop) > 8:  # ids that never ended (a new rig run): keep it bounded
            self._move_loop.clear()
        return {"loop_samples": q[0], "late_samples": q[1], "max_command_age": q[2]}

    def flush_events(self, timeout: float) -> None:
        """Main thread: publish the servo's events queued by the loop thread, in order."""
        if self._outbox_ready.wait(timeout):
            self._outbox_ready.clear()
        box = self._outbox
        while box:
            kind, message, severity, k, data = box.popleft()
            try:
                self.node.event(kind, message, severity=severity, k=k, **data)
            except m.MalformedPayloadError as exc:  # a servo event the schema does not know
                log.error("event %s not published: %s", kind, exc)

    # ------------------------------------------------------------------ estimator params
    def _on_params(self, msg: m.EstimatorParams) -> None:
        with self._params_cv:
            if self.lockstep:
                self._params_by_k[(msg.name, msg.k)] = msg
                if len(self._params_by_k) > 64 * max(1, len(self.sources_seen)):
                    for old in sorted(self._params_by_k, key=lambda nk: nk[1])[:-32]:
                        del self._params_by_k[old]
            if msg.name != self.source:
                self.sources_seen.add(msg.name)
                return
            # "stale" means the source stopped publishing, not that its estimates are not yet
            # offered (no excitation at rest keeps them invalid without anything being wrong)
            self._last_params_t = time.monotonic()
            self._params_new = msg
            self._params_cv.notify_all()

    def _offer(self, servo: ServoController, msg: m.EstimatorParams, k: int) -> None:
        # the same rule as vcmrig simulate: valid, finite, enough updates, Coulomb if finite
        args = offerable(msg.valid, msg.K, msg.Tm, msg.updates, self.min_updates, msg.coulomb_volts)
        if args is None:
            return
        if servo.offer_params(*args, k):
            self.params_accepted += 1
            self.params_in_use_from = msg.name
            self.params_k = msg.k
            self._last_params_t = time.monotonic()
        else:
            self.params_rejected += 1

    def _apply_params(self, servo: ServoController, k: int) -> None:
        if self.lockstep and self.adaptive and self.source:
            j = k - 1 - self.params_delay
            if j < 0 or (j + 1) % self.params_every:
                return
            with self._params_cv:
                deadline = time.monotonic() + PARAMS_WAIT_S
                while (self.source, j) not in self._params_by_k and self.estimator_alive:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        log.warning("lock-step: params for k=%d not received, continuing", j)
                        break
                    self._params_cv.wait(left)
                msg = self._params_by_k.pop((self.source, j), None)
            if msg is not None:
                self._offer(servo, msg, k)
        else:
            msg = self._params_new
            if msg is not None:
                self._params_new = None
                self._offer(servo, msg, k)
        self._update_degraded(k)

    def _update_degraded(self, k: int) -> None:
        if not self.source:
            return
        stale = self.adaptive and time.monotonic() - self._last_params_t > self.stale_s
        degraded = not self.estimator_alive or (stale and not self.lockstep)
        if degraded != self.degraded:
            self.degraded = degraded
            why = "estimator lost" if not self.estimator_alive else "estimator params stale"
            self.node.event(
                "degraded" if degraded else "recovered",
                f"{why}: feedforward keeps the last valid parameters"
                if degraded
                else "estimator back",
                severity="warning" if degraded else "info",
                k=k,
            )

    def _on_estimator_alive(self, alive: bool) -> None:
        was = self.estimator_alive
        self.estimator_alive = alive
        if was and not alive and self.source:
            self.degraded = True
            self.node.event(
                "degraded",
                "estimator lost: feedforward keeps the last valid parameters",
                severity="warning",
                k=self.last_k,
            )
        with self._params_cv:
            self._params_cv.notify_all()

    def _on_rig_alive(self, alive: bool) -> None:
        if self.rig_alive and not alive:
            self.node.event("rig_lost", "rig liveliness lost", severity="warning", k=self.last_k)
            # no measurement, no steps: e-stop now, so that the running move and the queue end
            # with the cause (published here: no step will flush them)
            with self._lock:
                servo = self.servo
                if servo is not None and servo.state not in (FAULT, ESTOP):
                    self.rig_safe_reason = "rig lost (liveliness)"
                    servo.estop(self.last_k + 1, reason=self.rig_safe_reason)
                    self._publish_event_list(servo.take_events(self.last_k + 1))
        self.rig_alive = alive

    # ------------------------------------------------------------------ requests
    def _servo_or_refuse(self, op: str) -> tuple[ServoController | None, m.Reply | None]:
        servo = self.servo
        # in lock-step the rig waits for this controller, which may itself wait up to
        # PARAMS_WAIT_S for an estimator's set: only a longer silence is the rig's
        silent = RIG_SILENT_S + (PARAMS_WAIT_S if self.lockstep else 0.0)
        if servo is None or time.monotonic() - self._last_state_t > silent:
            return None, m.refuse(
                op, "no rig/state received recently: is the rig running?", code="unavailable"
            )
        return servo, None

    def _motion_servo(self, op: str) -> tuple[ServoController | None, m.Reply | None]:
        """The servo if a new motion may start (call with the lock held), else the refusal:
        no rig, rig in its safe state, or controller faulted / e-stopped."""
        servo, refusal = self._servo_or_refuse(op)
        if servo is None:
            return None, refusal or m.refuse(op, "no servo", code="unavailable")
        if self.rig_flags & m.FLAG_SAFE or self.rig_safe_reason:
            why = self.rig_safe_reason or "rig in safe state"
            return None, m.refuse(op, f"{why}: run `vcmrig reset` first", code="state")
        if servo.state in (FAULT, ESTOP):
            return None, m.refuse(
                op, f"controller {servo.state} ({self.fault}): run `vcmrig reset`", code="state"
            )
        return servo, None

    def _req_move(self, req: m.MoveRequest) -> m.Reply:
        """Plan the move outside the loop's lock (sampling a profile takes 0.3-0.5 ms, which the
        loop thread used to wait for), then queue it under the lock."""
        kind = req.profile or self.profile_kind
        if kind not in MOVE_PROFILES:
            return m.refuse(
                "move",
                f"unknown profile {kind!r}; use one of {', '.join(MOVE_PROFILES)}",
                code="invalid",
            )
        duration = req.duration
        if duration is None and req.v_max is None:
            duration = self.profile_duration
        core_req = build.move_request(
            req.target,
            kind,
            duration,
            req.v_max,
            req.a_max,
            req.j_max,
            excitation=req.excitation,
        )
        servo, refusal = self._motion_servo("move")
        if servo is None:
            return refusal or m.refuse("move", "no servo", code="unavailable")
        try:
            planned: PlannedMove | MoveDecision | None = servo.plan_move(core_req, self.last_k + 1)
        except IndexError:  # the queue changed under the unlocked look: plan under the lock
            planned = None
        if isinstance(planned, MoveDecision):
            return m.refuse("move", planned.reason, code=planned.code or "invalid")
        with self._lock:
            servo, refusal = self._motion_servo("move")  # again: the state may have changed
            if servo is None:
                return refusal or m.refuse("move", "no servo", code="unavailable")
            k = self.last_k + 1
            if planned is None:
                dec = servo.request_move(core_req, k)
            else:
                dec = servo.commit_move(planned, k)  # re-plans if the queue end has moved
            if dec.accepted:
                plan = m.MovePlan(
                    move_id=str(dec.move_id),
                    k=k,
                    target=req.target,
                    profile=kind,
                    start=dec.start,
                    duration=dec.duration,
                    queued_position=dec.queued_position,
                )
                fields = {f: getattr(plan, f) for f in plan.__struct_fields__}
                limits = {"v_max": req.v_max, "a_max": req.a_max, "j_max": req.j_max}
                # in the outbox under the lock: published before the move's move_started
                queued = {key: v for key, v in fields.items() if key != "k"}
                self._outbox.append(("move_queued", dec.reason, "info", k, {**queued, **limits}))
                self._outbox_ready.set()
        if not dec.accepted:
            return m.refuse("move", dec.reason, code=dec.code or "invalid")
        return m.ok("move", dec.reason, **fields)

    def _req_openloop(self, req: m.OpenLoopRequest) -> m.Reply:
        with self._lock:
            servo, refusal = self._motion_servo("openloop")
            if servo is None:
                return refusal or m.refuse("openloop", "no servo", code="unavailable")
            ramp = OpenLoopRamp(
                req.direction, req.rate, req.u_max, req.travel, req.u_start, req.timeout
            )
            k = self.last_k + 1
            dec = servo.request_open_loop(ramp, k)
        if not dec.accepted:
            return m.refuse("openloop", dec.reason, code=dec.code or "invalid")
        return m.ok("openloop", dec.reason, move_id=dec.move_id, k=k, duration=ramp.duration)

    def _req_abort(self, req: m.AbortRequest) -> m.Reply:
        with self._lock:
            servo, refusal = self._servo_or_refuse("abort")
            if servo is None:
                return refusal or m.refuse("abort", "no servo", code="unavailable")
            if req.move_id is not None and not servo.holds(req.move_id):
                return m.refuse(
                    "abort",
                    f"move {req.move_id} is not running or queued",
                    code="unknown",
                    aborted=False,
                )
            done = servo.abort(self.last_k + 1)
        return m.ok("abort", "aborted" if done else "nothing to abort", aborted=done)

    def _req_estop(self, _req: m.Empty) -> m.Reply:
        with self._lock:
            if self.servo is None:
                return m.refuse("estop", "no rig/state received yet", code="unavailable")
            self.servo.estop(self.last_k + 1)
        return m.ok("estop", "controller output zero until reset")

    def _req_reset(self, _req: m.Empty) -> m.Reply:
        # a rig reset sent just before reaches us with the next rig/state: wait for it (bounded;
        # zenoh-python runs this callback on its own thread: samples keep arriving meanwhile)
        deadline = time.monotonic() + 0.5
        while self.rig_flags & m.FLAG_SAFE and time.monotonic() < deadline:
            time.sleep(0.001)
        with self._lock:
            if self.servo is None:
                return m.refuse("reset", "no rig/state received yet", code="unavailable")
            if self.rig_flags & m.FLAG_SAFE:
                return m.refuse(
                    "reset", "the rig is still in safe state: reset the rig first", code="state"
                )
            was = self.servo.reset_fault(self.last_k + 1)
            self.rig_safe_reason = ""
            if was:
                self.fault = ""
        return m.ok("reset", "fault cleared" if was else "no fault", was_faulted=was)

    def _req_gains(self, req: m.GainsRequest) -> m.Reply:
        changes = {k: v for k, v in CODEC.to_builtins(req).items() if k != "v" and v is not None}
        with self._lock:
            current = self.servo.gains if self.servo is not None else build.pid_gains(self.s)
            gains = replace(current, **changes)  # validated by PIDGains
            if self.servo is not None:
                self.servo.set_gains(gains)
            self._gains = gains
        self.node.event("config", "gains changed", k=self.last_k, changes=changes)
        return m.ok("gains", "applied", **{k: getattr(gains, k) for k in ("kp", "ki", "kd")})

    def _req_comp(self, req: m.CompensationRequest) -> m.Reply:
        source = req.source
        if source is not None and source not in self.sources_seen:
            known = ", ".join(sorted(self.sources_seen)) or "none"
            return m.refuse(
                "compensation", f"unknown estimator {source!r} (known: {known})", code="unknown"
            )
        changes = {
            k: bool(v)
            for k, v in CODEC.to_builtins(req).items()
            if k not in {"v", "source"} and v is not None
        }
        with self._lock:
            self._comp.update(changes)
            if "adaptive" in changes:
                self.adaptive = changes["adaptive"]
            if self.servo is not None:
                self.servo.set_compensation(**changes)
            if source is not None and source != self.source:
                self._switch_source(source)
        data: dict[str, Any] = dict(changes)
        if source is not None:
            data["source"] = source
        self.node.event("config", "compensation changed", k=self.last_k, changes=data)
        return m.ok("compensation", "applied", **self._comp, source=self.source or "")

    def _switch_source(self, source: str) -> None:
        """Feed the feedforward from another estimator from the next parameter set on.

        The servo keeps the parameters in use until the new source's first set passes the guard
        (a set jumping more than ``max_rel_jump`` is accepted once ``jump_persistence`` offers
        agree, as after a real payload change)."""
        with self._params_cv:
            self.source = source
            self._params_new = None
            self._last_params_t = time.monotonic()

    def _req_profile(self, req: m.ProfileRequest) -> m.Reply:
        if req.kind is not None and req.kind not in PROFILES:
            return m.refuse(
                "profile", f"unknown profile {req.kind!r}; use one of {PROFILES}", code="invalid"
            )
        if req.duration is not None and not (math.isfinite(req.duration) and req.duration > 0):
            return m.refuse("profile", "duration must be > 0", code="invalid")
        with self._lock:
            self.profile_kind = req.kind or self.profile_kind
            self.profile_duration = req.duration or self.profile_duration
        data = {"kind": self.profile_kind, "duration": self.profile_duration}
        self.node.event("config", "default profile changed", k=self.last_k, changes=data)
        return m.ok("profile", "applied", **data)

    def _req_status(self, _req: m.Empty) -> m.Reply:
        with self._lock:
            servo = self.servo
            data: dict[str, Any] = servo.status() if servo is not None else {"state": "no rig"}
            data.update(
                k=self.last_k,
                mode="lockstep" if self.lockstep else "realtime",
                boot=self.boot,
                move_id_prefix=self.ids.prefix,
                rig_alive=self.rig_alive,
                estimator_alive=self.estimator_alive,
                degraded=self.degraded,
                fault=self.rig_safe_reason or self.fault,
                adaptive_source=self.source or "",
                params_in_use_from=self.params_in_use_from,
                params_k=self.params_k,
                params_accepted=self.params_accepted,
                params_rejected=self.params_rejected,
                default_profile={"kind": self.profile_kind, "duration": self.profile_duration},
                malformed=self.node.malformed.total,
                fifo=self.fifo,
            )
        return m.ok("status", **data)


def planned_moves(settings: Settings, scenario: Scenario) -> list[PlannedRequest]:
    """The scenario's moves at the sample indices ``vcmrig simulate`` issues them."""
    return [PlannedRequest(e.k, e.request) for e in scheduled_moves(settings, scenario)]


def main(
    settings: Settings,
    *,
    zenoh_mode: Literal["peer", "client"] | None = None,
    connect: Sequence[str] = (),
    scenario: Scenario | None = None,
    noop: bool = False,
) -> int:
    """Run the controller until SIGINT/SIGTERM (``noop``: the bench's transport floor)."""
    setup_logging("controller")
    planned: list[PlannedRequest] = []
    if scenario is not None:
        settings = build.scenario_settings(settings, scenario)
        planned = planned_moves(settings, scenario)
    report = setup_process("controller", settings.runtime)
    plan = plan_session(settings, "controller", mode=zenoh_mode, connect=connect)
    keys = Keys(settings.rig.id)
    with open_session(settings, plan) as session:
        node = Node(session, keys, "controller", settings.runtime.malformed_log_interval_s)
        node.install_signal_handlers()
        ctl = Controller(node, settings, planned)
        ctl.fifo = report.fifo
        target = ctl.run_noop if noop else ctl.run
        # the loop answers from now on: before the token and READY, as callbacks used to
        loop = threading.Thread(target=target, name="controller-loop", daemon=True)
        loop.start()
        node.announce()
        report.repin()
        log.info("controller %s: %s", keys.rig_id, plan.describe())
        log.info("timing: %s", report.describe())
        ready_line("controller", rig=keys.rig_id, pid=os.getpid())
        rt = settings.runtime
        switch = None
        if not noop and rt.realtime_priority > 0 and rt.fifo_when == "late":
            switch = FifoSwitch(report, rt.realtime_priority)
        try:
            while loop.is_alive() and not node.stop.is_set():
                ctl.flush_events(0.2)
                # off the loop's path: counts read every 0.2 s; in lock-step nothing is late
                if switch is not None and not ctl.lockstep:
                    done = switch.update(ctl.answered, ctl.held_seen)
                    if done is not None:
                        switch = None
                        ctl.fifo = done[0]
                        node.event(
                            "realtime", f"controller: {done[1]}", severity="warning", k=ctl.last_k
                        )
                        log.info("timing: %s", report.describe())
        finally:
            node.stop.set()
            ctl.wake()
            loop.join(2.0)
            ctl.flush_events(0.0)
            log.info("controller stopped at k=%d", ctl.last_k)
            node.close()
    return 0
