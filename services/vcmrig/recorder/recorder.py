"""The recorder process: subscribes at full rate and stores every move losslessly in SQLite.

What is recorded
    For each move, every sample of every stream from ``pre_trigger`` seconds before the move starts
    to ``post_settle`` seconds after it ends (settled, aborted or failed):

    ===================  ==========================================  ============================
    stream               key (under ``vcmrig/<rig>/``)               rate
    ===================  ==========================================  ============================
    ``state``            ``rig/state``                               every sample (dense)
    ``command``          ``controller/command``                      every sample (dense)
    ``status``           ``controller/status``                       every ``status_decimation``
    ``truth``            ``rig/truth`` (emulator only)               ``runtime.truth_rate_hz``
    ``params/<name>``    ``estimator/params/<name>``                 ``runtime.params_rate_hz``
    ===================  ==========================================  ============================

    Samples are stored as received (the wire format is a self-describing MessagePack map), so the
    recording is bit-exact. Move metadata, life-cycle events and metrics go to the ``moves`` and
    ``events`` tables.

Recovery (``recorder.recovery``)
    Trace blocks, truth and parameters are published with congestion control DROP, so a stalled
    recorder (or host) loses messages. Each stream passes a gate (:mod:`vcmrig.recorder.streams`)
    that sees the hole in ``k``, asks the publisher's history for it on a worker thread
    (:mod:`vcmrig.recorder.fetch`), and holds the samples after the hole until the answer is in
    (bounded by ``recorder.recovery_deadline_s``): the recorder gets every stream in order, and
    only what no cache still held is left to be stored as a gap. ``recorder/request/status``
    reports the recovered and unrecoverable samples per stream.

Layout
    This module is the process: the subscriptions, the inbox the Zenoh callbacks fill, one
    :class:`~vcmrig.recorder.machine.MoveRecorder` per rig (:class:`FleetRecorder`), the
    recorder thread's loop and the decoding of each wire message (:func:`_handle`). The
    recording state machine (a move's window, its life cycle, gaps) is
    :mod:`vcmrig.recorder.machine`; the stored move metrics are :mod:`vcmrig.recorder.metrics`.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, Final

from vcmrig.recorder.configwatch import (
    SNAPSHOT_DECODER,
    STREAM_CONFIG,
    STREAM_CONFIG_DIRTY,
    ConfigWatcher,
)
from vcmrig.recorder.machine import MoveRecorder, RecorderConfig
from vcmrig.recorder.metrics import default_metrics
from vcmrig.recorder.recovery import FetchJob, FetchResult, GateStats, Hole
from vcmrig.recorder.store import StoreWriter
from vcmrig.recorder.streams import (
    PARAMS_PREFIX,
    STREAM_COMMAND,
    STREAM_STATE,
    STREAM_STATUS,
    STREAM_TRUTH,
    TRACE_CONTROLLER,
    TRACE_RIG,
    RigStreams,
    gated,
)
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import ANY_RIG, Keys, rig_of
from vcmrig.runtime.messages import CODEC, MalformedPayloadError

log = logging.getLogger("vcmrig.recorder")

STREAM_CONTROLLER_ALIVE: Final = "alive/controller"  # inbox item: the controller's liveliness


class _Inbox:
    """Zenoh callback threads put, the recorder thread gets (unbounded: lossless); the history
    fetcher's workers put their results."""

    def __init__(self) -> None:
        self.q: queue.SimpleQueue[tuple[str, str, bytes | FetchResult]] = queue.SimpleQueue()

    def put(self, rig: str, stream: str, payload: bytes | FetchResult) -> None:
        self.q.put((rig, stream, payload))


def history_job(rig: str, stream: str, hole: Hole) -> FetchJob:
    """The history request of a hole in ``stream`` (a gate's name) of ``rig``."""
    k = Keys(rig)
    if stream == TRACE_RIG:
        key = k.rig_trace
    elif stream == TRACE_CONTROLLER:
        key = k.controller_trace
    elif stream == STREAM_TRUTH:
        key = k.truth
    else:
        key = k.params(stream[len(PARAMS_PREFIX) :])
    return FetchJob(rig, stream, k.history(key), hole.id, hole.epoch, hole.k_from, hole.k_to)


def recorder_config_from_settings(settings: Any, rig_id: str | None = None) -> RecorderConfig:
    T = settings.rig.T
    rs = settings.recorder
    params_every = 0
    if rs.params_history_rate_hz > 0:
        params_every = max(1, round(settings.runtime.params_rate_hz / rs.params_history_rate_hz))
    return RecorderConfig(
        rig_id=rig_id or settings.rig.id,
        T=T,
        pre_n=round(rs.pre_trigger / T),
        post_n=round(rs.post_settle / T),
        status_step=1,  # controller/trace carries every sample
        truth_step=max(1, round(settings.rig.rate_hz / settings.runtime.truth_rate_hz)),
        params_step=max(1, round(settings.rig.rate_hz / settings.runtime.params_rate_hz)),
        flush_interval=rs.flush_interval,
        max_move_samples=round(rs.max_move_duration / T),
        params_history_every=params_every,
        settle_band=settings.controller.settle_band,
    )


OWN_STALL_S: Final = 0.5  # the recorder thread did not run this long: it stalled itself


class FleetRecorder:
    """One :class:`MoveRecorder` per rig id, created when the rig is first seen; all write
    through one :class:`StoreWriter` from the recorder thread (so moves of different rigs are
    recorded side by side and never mixed: every row names its rig). Each rig's trace, truth
    and parameter messages pass its :class:`RigStreams` (in-order, holes recovered through
    ``ask``: None or ``recorder.recovery = false`` only counts them)."""

    def __init__(
        self,
        writer: StoreWriter,
        settings: Any,
        *,
        on_new: Callable[[MoveRecorder], None] | None = None,
        ask: Callable[[str, str, Hole], None] | None = None,
    ) -> None:
        self.writer = writer
        self.settings = settings
        self.on_new = on_new
        self.rigs: dict[str, MoveRecorder] = {}
        self.streams: dict[str, RigStreams] = {}
        self.status: dict[str, dict[str, Any]] = {}  # per rig, refreshed every tick
        rs = settings.recorder
        self.ask = ask if rs.recovery else None
        # the fetcher answers within its deadline; this is the gates' backstop
        self.gate_deadline = rs.recovery_deadline_s + settings.runtime.request_timeout_s + 1.0
        self._last_tick = time.monotonic()

    def get(self, rig: str) -> MoveRecorder:
        rec = self.rigs.get(rig)
        if rec is None:
            cfg = recorder_config_from_settings(self.settings, rig)
            rec = self.rigs[rig] = MoveRecorder(self.writer, cfg, metrics_fn=default_metrics)
            self.streams[rig] = self._streams(rig, rec)
            log.info("recording rig %s", rig)
            if self.on_new is not None:
                self.on_new(rec)
        return rec

    def _streams(self, rig: str, rec: MoveRecorder) -> RigStreams:
        ask = self.ask
        streams = RigStreams(
            lambda stream, payload: _handle(rec, stream, payload),
            None if ask is None else (lambda stream, hole: ask(rig, stream, hole)),
            truth_step=rec.cfg.truth_step,
            params_step=rec.cfg.params_step,
            deadline_s=self.gate_deadline,
            clock=time.monotonic,
            epoch=lambda: rec.epoch,
            touch=rec.touch,
        )
        rec.held = lambda: streams.pending
        return streams

    def dispatch(self, rig: str, stream: str, payload: bytes | FetchResult) -> None:
        """One inbox item, on the recorder thread."""
        rec = self.get(rig)
        if isinstance(payload, FetchResult):
            self._recovered(rig, payload)
        elif gated(stream):
            try:
                self.streams[rig].offer(stream, payload)
            except MalformedPayloadError as exc:
                rec.counters["malformed"] += 1
                log.debug("malformed %s block: %s", stream, exc)
        else:
            _handle(rec, stream, payload)

    def _recovered(self, rig: str, result: FetchResult) -> None:
        job = result.job
        gate = self.streams[rig].gates.get(job.stream)
        if gate is None:
            return
        before = gate.stats.recovered, gate.stats.unrecoverable
        self.streams[rig].recovered(job.stream, job.hole_id, result.items)
        got = gate.stats.recovered - before[0]
        lost = gate.stats.unrecoverable - before[1]
        if got or lost:
            log.info(
                "rig %s %s: hole k %d..%d: %d sample(s) recovered, %d unrecoverable "
                "(%d request(s)%s)",
                rig, job.stream, job.k_from, job.k_to, got, lost, result.attempts,
                f"; {result.note}" if result.note else "",
            )  # fmt: skip

    def tick(self) -> None:
        now = time.monotonic()
        stalled = now - self._last_tick
        self._last_tick = now
        for rig, rec in self.rigs.items():
            if stalled > OWN_STALL_S:
                rec.shift(stalled)
            self.streams[rig].expire()
            rec.tick()
            self.status[rig] = self._status(rig, rec)

    def _status(self, rig: str, rec: MoveRecorder) -> dict[str, Any]:
        """``recorder/request/status`` data (built on the recorder thread, read by the
        queryable's thread as one reference)."""
        per = self.streams[rig].stats()
        total = GateStats()
        for st in per.values():
            total.holes += st.holes
            total.recovered += st.recovered
            total.unrecoverable += st.unrecoverable
            total.pending += st.pending
        return {
            "rig_id": rig,
            "recovery": self.ask is not None,
            "recording": sorted(rec.active),
            "counters": dict(rec.counters),
            "holes": total.holes,
            "samples_recovered": total.recovered,
            "samples_unrecoverable": total.unrecoverable,
            "samples_pending": total.pending,
            "streams": {name: st.as_dict() for name, st in sorted(per.items())},
        }

    def shutdown(self) -> None:
        for rig, rec in self.rigs.items():
            self.streams[rig].give_up()  # what is held goes in; pending holes become gaps
            rec.shutdown()


def run_recorder(
    settings: Any, *, db_path: Any = None, ready: Callable[[], None] | None = None
) -> int:
    """Run the recorder until SIGINT/SIGTERM: every rig it sees (``vcmrig/*/...``), each move
    under its own rig. Returns the exit code."""
    import zenoh

    from vcmrig.recorder.fetch import HistoryFetcher
    from vcmrig.recorder.store import default_db_path
    from vcmrig.runtime import messages as m
    from vcmrig.runtime.node import Node, ready_line
    from vcmrig.runtime.session import open_session, plan_session
    from vcmrig.runtime.timing import setup_process

    report = setup_process("recorder", settings.runtime, realtime=False)  # aux CPUs
    log.info("timing: %s", report.describe())
    keys = Keys(settings.rig.id)
    every = Keys(ANY_RIG)  # every rig's keys
    path = db_path or default_db_path(settings.data_dir(), settings.recorder.db_file)
    writer = StoreWriter(path)
    plan = plan_session(settings, "tap", identity="recorder")
    session = open_session(settings, plan)
    timeout = settings.runtime.request_timeout_s

    tokens: list[Any] = []
    inbox = _Inbox()
    watcher = ConfigWatcher(session, inbox.put, timeout)

    def _reconcile(rec: MoveRecorder) -> None:
        rig = rec.cfg.rig_id
        watcher.dirty(rig)  # a rig first seen: read its configuration
        if rig != settings.rig.id:  # the default rig's token is the node's (announce)
            tokens.append(session.liveliness().declare_token(Keys(rig).alive("recorder")))

        def _status(_req: m.Empty) -> m.Reply:
            return m.ok("status", **fleet.status.get(rig, {"rig_id": rig}))

        node.serve(Keys(rig).request("recorder", "status"), m.Empty, _status)
        if rec.reconciled:
            _reconcile_from_controller(rec, session, Keys(rig), timeout)

    rs = settings.recorder
    fetcher = HistoryFetcher(
        session,
        lambda result: inbox.put(result.job.rig, "history", result),
        attempts=rs.recovery_attempts,
        deadline_s=rs.recovery_deadline_s,
        timeout_s=timeout,
    )
    fleet = FleetRecorder(
        writer,
        settings,
        on_new=_reconcile,
        ask=lambda rig, stream, hole: fetcher.submit(history_job(rig, stream, hole)),
    )
    node = Node(session, keys, "recorder", settings.runtime.malformed_log_interval_s)
    node.install_signal_handlers()
    subs: list[Any] = []

    def sub(key: str, stream: str | None) -> None:
        def _cb(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            rig = rig_of(key)
            if rig is None:
                return
            name = stream
            if name is None:  # params/<estimator>: the last key chunk
                name = PARAMS_PREFIX + key.rsplit("/", 1)[-1]
            inbox.put(rig, name, sample.payload.to_bytes())

        subs.append(session.declare_subscriber(key, _cb))

    def sub_traces() -> None:
        """Every sample arrives in rig/trace and controller/trace blocks: the blocks go to the
        recorder thread as they are (decoded there, in k order, holes recovered)."""
        sub(every.rig_trace, TRACE_RIG)
        sub(every.controller_trace, TRACE_CONTROLLER)

    sub_traces()
    sub(every.truth, STREAM_TRUTH)
    sub(every.params_all, None)

    def _event(sample: zenoh.Sample) -> None:
        rig = rig_of(str(sample.key_expr))
        if rig is None:
            return
        payload = sample.payload.to_bytes()
        inbox.put(rig, "events", payload)
        try:
            ev = m.CODEC.decode_event(payload)
        except m.MalformedPayloadError:
            return  # counted as malformed by the recorder thread
        if isinstance(ev, m.ConfigChanged):  # gains, compensation, profile or an estimator
            watcher.dirty(rig)

    subs.append(session.declare_subscriber(every.events, _event))

    def _alive(sample: zenoh.Sample) -> None:
        rig = rig_of(str(sample.key_expr))
        if rig is not None:
            put = sample.kind == zenoh.SampleKind.PUT
            inbox.put(rig, STREAM_CONTROLLER_ALIVE, b"1" if put else b"0")
            watcher.dirty(rig)  # a (re)started controller runs its configured defaults

    def _estimator_alive(sample: zenoh.Sample) -> None:
        rig = rig_of(str(sample.key_expr))
        if rig is not None:
            watcher.dirty(rig)

    subs.append(
        session.liveliness().declare_subscriber(every.alive("controller"), _alive, history=True)
    )
    subs.append(
        session.liveliness().declare_subscriber(
            every.alive("estimator"), _estimator_alive, history=True
        )
    )
    watcher.start()
    # the default rig: its open moves are settled before READY (samples arriving meanwhile wait
    # in the inbox: the subscriptions are declared)
    fleet.get(settings.rig.id)
    node.announce()
    ready_line("recorder", db=str(path), zenoh=plan.describe())
    if ready is not None:
        ready()
    try:
        _loop(fleet, inbox, node.stop)
    finally:
        watcher.stop()
        fetcher.close()
        fleet.shutdown()
        for s in [*subs, *tokens]:
            s.undeclare()
        node.close()
        session.close()
        writer.close()
    return 0


def _reconcile_from_controller(rec: MoveRecorder, session: Any, keys: Any, timeout: float) -> None:
    """Ask the controller which move it runs and queues; reopen those (before the loop runs)."""
    import zenoh

    from vcmrig.runtime.messages import CODEC, MalformedPayloadError, Reply

    try:
        replies = list(session.get(keys.request("controller", "status"), timeout=timeout))
    except zenoh.ZError as exc:
        log.warning("cannot ask the controller for its moves: %s", exc)
        return
    for r in replies:
        if r.ok is None:
            continue
        try:
            reply = CODEC.decode(r.ok.payload.to_bytes(), Reply)
        except MalformedPayloadError:
            continue
        active = reply.data.get("move_id") or None
        queued = [str(x) for x in reply.data.get("queued_ids", []) or []]
        reopened = rec.reconcile(str(active) if active else None, queued)
        if reopened:
            log.info("reopened %s: the controller still has them", ", ".join(reopened))
        return


def _loop(fleet: FleetRecorder, inbox: _Inbox, stop: threading.Event) -> None:
    q = inbox.q
    tick_every = min(0.05, fleet.settings.recorder.flush_interval)
    next_tick = time.monotonic() + tick_every
    dispatch = fleet.dispatch
    while not stop.is_set():
        timeout = max(0.0, next_tick - time.monotonic())
        try:
            rig, stream, payload = q.get(timeout=timeout)
        except queue.Empty:
            pass
        else:
            dispatch(rig, stream, payload)
            # drain what is there, looking at the clock every 256 items only: a backlog (after
            # a stall) does not hold back the tick (status snapshot, flushes, deadlines)
            for i in range(1, 10_001):
                try:
                    rig, stream, payload = q.get_nowait()
                except queue.Empty:
                    break
                dispatch(rig, stream, payload)
                if not i & 255 and time.monotonic() >= next_tick:
                    break
        if time.monotonic() >= next_tick:
            fleet.tick()
            next_tick = time.monotonic() + tick_every
    # drain the rest before shutting down
    while True:
        try:
            rig, stream, payload = q.get_nowait()
        except queue.Empty:
            break
        dispatch(rig, stream, payload)


#: The wire schema of each recorded stream (the shared structs of :mod:`vcmrig.runtime.messages`).
_Sample = m.RigState | m.Command | m.ControllerStatus | m.RigTruth | m.EstimatorParams
_SAMPLE_TYPES: Final[dict[str, type[_Sample]]] = {
    STREAM_STATE: m.RigState,
    STREAM_COMMAND: m.Command,
    STREAM_STATUS: m.ControllerStatus,
    STREAM_TRUTH: m.RigTruth,
}


def _handle(rec: MoveRecorder, stream: str, payload: bytes) -> None:
    if stream == STREAM_CONTROLLER_ALIVE:
        rec.on_controller_alive(payload == b"1")
        return
    if stream == STREAM_CONFIG_DIRTY:
        rec.on_config_dirty(int(payload))
        return
    if stream == STREAM_CONFIG:
        snap = SNAPSHOT_DECODER.decode(payload)
        rec.on_config(snap.gen, snap.hash, snap.contents)
        return
    if stream == "events":
        try:
            ev = CODEC.decode_event(payload)
        except MalformedPayloadError as exc:  # not msgpack, unknown kind, wrong field types
            rec.counters["malformed"] += 1
            log.debug("malformed event payload: %s", exc)
            return
        rec.on_event(ev)
        return
    # samples: decoded through the shared schema (k, epoch, move_id, state are used); the
    # payload is stored as received
    cls: type[_Sample] | None = _SAMPLE_TYPES.get(stream) or (
        m.EstimatorParams if stream.startswith(PARAMS_PREFIX) else None
    )
    if cls is None:
        rec.counters["malformed"] += 1
        log.debug("sample of an unknown stream %s dropped", stream)
        return
    try:
        msg: _Sample = CODEC.decode(payload, cls)
    except MalformedPayloadError as exc:
        rec.counters["malformed"] += 1
        log.debug("malformed %s payload: %s", stream, exc)
        return
    fields: dict[str, Any] = {}
    if isinstance(msg, m.RigState):
        fields["epoch"] = msg.epoch
    elif isinstance(msg, m.ControllerStatus):
        fields["move_id"] = msg.move_id
        fields["state"] = msg.state
    rec.on_sample(stream, int(msg.k), payload, fields)
